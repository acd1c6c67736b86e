"""The run log: an evaluation's finished trials, appended to a JSONL file as they finish.

A run log makes an evaluation incremental and resumable. Its first line is the run's header
(``{"kind": "run", "format", "command", "config", "library"}``: the command and the arguments
that decide its results); every further line is one finished chunk of one cell
(``{"kind": "chunk", "cell", "key", "positions", "result"}``): ``key`` says what the cell is
(scenario fingerprint, ego, opponent, shield, seed, distribution, a digest of the trials' indices
and starts), ``cell`` is the digest of ``key``, ``positions`` the chunk's places in the cell's
list of trials and ``result`` the chunk's per-trial outcomes (a ``games.simulate.SimulationResult``
without trajectories).

Since a trial depends only on (seed, trial index), a chunk can run on its own and the chunks of a
cell, put back in order (``games.simulate.concatenate_results``), give the result of the cell run
at once. Resuming (``RunLog.open(..., resume=True)``) reads the chunks, refuses a log whose header
differs from the run's configuration, and a cell then runs only the positions no chunk holds. A
last line cut short by a kill is ignored.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from games.simulate import SimulationResult, concatenate_results

__all__ = ["RunLog", "EvaluationInterrupted", "digest", "trials_digest", "add_log_arguments",
           "open_log", "run_cell", "result_record", "result_from_record", "FORMAT"]

FORMAT = "dgshield/run-log-v1"
# trajectories are not logged: a resumed cell's result has per-trial outcomes only
TRAJECTORIES = frozenset({"physical", "belief", "ego_controls", "opponent_controls", "intervened",
                          "intervention_code"})
# arguments that change how a run goes, not what it finds (never compared on --resume)
NOT_CONFIGURATION = frozenset({"log", "resume", "json", "plot", "workers", "chunk", "no_progress",
                               "command", "plugin", "_run", "backend", "ray_address"})


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during an evaluation: ``rows`` holds the rows finished so far (a cell cut short
    gives a row over its finished trials only), ``log`` the run log's path (or None)."""

    def __init__(self, rows: list, results: dict | None = None, log: Path | None = None):
        super().__init__("evaluation interrupted")
        self.rows, self.results, self.log = list(rows), dict(results or {}), log


def digest(data) -> str:
    """A short sha256 of the canonical JSON of ``data`` (sorted keys)."""
    text = json.dumps(_plain(data), sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def trials_digest(trial_ids, initial) -> str:
    """A digest of the trials' indices and start states (bytes, exact)."""
    h = hashlib.sha256()
    for a in (trial_ids, initial.physical, initial.belief):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _plain(value):
    """JSON-ready: tuples to lists, numpy scalars and arrays to Python, NaN to None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def result_record(result: SimulationResult) -> dict:
    """The per-trial fields of ``result`` (no trajectories), JSON-ready and exact."""
    out = {}
    for f in fields(SimulationResult):
        value = getattr(result, f.name)
        if f.name in TRAJECTORIES or value is None:
            continue
        if isinstance(value, np.ndarray):
            out[f.name] = {"dtype": value.dtype.str, "shape": list(value.shape),
                           "data": _plain(value.ravel())}
        else:
            out[f.name] = _plain(value)
    return out


def result_from_record(record: dict) -> SimulationResult:
    """The inverse of ``result_record`` (NaN restored)."""
    kwargs = {}
    for name, value in record.items():
        if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"}:
            dtype = np.dtype(value["dtype"])
            data = [math.nan if v is None else v for v in value["data"]]
            kwargs[name] = np.asarray(data, dtype=dtype).reshape(value["shape"])
        elif name in ("wall_time_s", "ego_time_s", "dt"):
            kwargs[name] = math.nan if value is None else float(value)
        else:
            kwargs[name] = value
    return SimulationResult(**kwargs)


class RunLog:
    """An open run log (see the module docstring); ``open`` creates or resumes one."""

    def __init__(self, path: Path, header: dict, chunks: dict[str, list[dict]]):
        self.path, self.header = Path(path), header
        self._chunks = chunks  # cell digest -> chunk records

    @classmethod
    def open(cls, path, *, command: str, config: dict, resume: bool = False) -> RunLog:
        """Start a new log at ``path`` (over any old one), or with ``resume`` read it, check that
        it was written by ``command`` with the same ``config`` (else ``ValueError``) and keep
        appending to it."""
        from .evaluation import library_info

        path = Path(path)
        header = {"kind": "run", "format": FORMAT, "command": command, "config": _plain(config),
                  "library": library_info()}
        if not resume:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(header) + "\n")
            return cls(path, header, {})
        if not path.is_file():
            raise ValueError(f"--resume: expected the run log {path} of an earlier run, got no "
                             f"such file")
        records = _read(path)
        first = records[0] if records else {}
        if first.get("kind") != "run" or first.get("format") != FORMAT:
            raise ValueError(f"--resume: expected a run log ({FORMAT}) in {path}, got "
                             f"{first.get('format', 'something else')!r}")
        if first.get("command") != command:
            raise ValueError(f"--resume: {path} was written by dgshield {first.get('command')}, "
                             f"not {command}")
        if first.get("config") != header["config"]:
            raise ValueError(f"--resume: {path} was written with different arguments ("
                             f"{_differences(first.get('config') or {}, header['config'])}); "
                             f"run without --resume to start over")
        chunks: dict[str, list[dict]] = {}
        for rec in records[1:]:
            if rec.get("kind") == "chunk":
                chunks.setdefault(rec["cell"], []).append(rec)
        _truncate_to(path, records)
        return cls(path, first, chunks)

    def finished(self, cell: str) -> list[tuple[np.ndarray, SimulationResult]]:
        """The logged chunks of the cell ``cell`` (its digest) as ``(positions, result)``."""
        return [(np.asarray(r["positions"], dtype=np.int64), result_from_record(r["result"]))
                for r in self._chunks.get(cell, [])]

    def append(self, key: dict, positions, result: SimulationResult) -> None:
        """Log one finished chunk of the cell ``key`` (flushed at once)."""
        rec = {"kind": "chunk", "cell": digest(key), "key": _plain(key),
               "positions": [int(p) for p in positions], "result": result_record(result)}
        with open(self.path, "a") as fh:
            fh.write(json.dumps(rec, allow_nan=True) + "\n")
            fh.flush()
        self._chunks.setdefault(rec["cell"], []).append(rec)


def _read(path: Path) -> list[dict]:
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line cut short by a kill: what follows it was never written
    return records


def _truncate_to(path: Path, records: list[dict]) -> None:
    """Rewrite ``path`` without a last line cut short (so that appends start on a new line)."""
    lines = path.read_text().splitlines()
    if len(lines) != len(records) or not path.read_text().endswith("\n"):
        path.write_text("".join(json.dumps(r, allow_nan=True) + "\n" for r in records))


def _differences(old: dict, new: dict) -> str:
    keys = sorted(set(old) | set(new))
    diff = [f"{k}: {old.get(k)!r} in the log, {new.get(k)!r} now" for k in keys
            if old.get(k) != new.get(k)]
    return "; ".join(diff) or "the same keys, different values"


def run_cell(key: dict, positions: int, run: Callable[[list[np.ndarray]], Iterable], *,
             log: RunLog | None = None, chunk: int | None = None, workers: int = 1,
             finished: list | None = None, on_resumed: Callable[[int], None] | None = None
             ) -> SimulationResult:
    """The result of one cell over its ``positions`` trials (places 0..positions-1 in its list
    of trials), run in chunks of ``chunk`` trials (None: all that remain at once) and logged.

    ``run(parts)`` runs the position arrays ``parts`` and yields ``(positions, result)`` as each
    finishes; ``chunk=None`` makes ``workers`` parts of what remains. Chunks already in ``log``
    are not run again (``on_resumed(count)`` is told how many trials they hold). ``finished`` (a
    list, if given) receives every ``(positions, result)`` as it is known, so that a caller
    interrupted midway keeps what finished. The cell's wall time is the sum of its chunks' with
    one worker, else the longest chunk's.
    """
    done = [] if finished is None else finished
    cell = digest(key)
    if log is not None:
        done.extend(log.finished(cell))
    have = np.zeros(positions, dtype=bool)
    for pos, _ in done:
        have[pos] = True
    if on_resumed is not None and have.any():
        on_resumed(int(have.sum()))
    todo = np.flatnonzero(~have)
    if todo.size:
        if chunk is None:
            parts = [p for p in np.array_split(todo, max(1, int(workers))) if p.size]
        else:
            parts = [todo[k:k + int(chunk)] for k in range(0, todo.size, int(chunk))]
        for pos, result in run(parts):
            if log is not None:
                log.append(key, pos, result)
            done.append((np.asarray(pos), result))
    return assemble(done, sequential=workers == 1)


def assemble(done: list[tuple[np.ndarray, SimulationResult]], *, sequential: bool = True
             ) -> SimulationResult:
    """The chunks ``(positions, result)`` joined in the order of their positions."""
    if not done:
        raise ValueError("expected at least one finished chunk, got none")
    ordered = sorted(done, key=lambda item: int(np.min(item[0])))
    parts = []
    for pos, result in ordered:
        order = np.argsort(pos, kind="stable")
        parts.append(result if np.all(order == np.arange(order.size)) else _take(result, order))
    joined = concatenate_results(parts)
    if sequential and len(parts) > 1:
        joined = replace(joined, wall_time_s=float(sum(r.wall_time_s for r in parts)))
    return joined


def _take(result: SimulationResult, order: np.ndarray) -> SimulationResult:
    changes = {}
    for f in fields(SimulationResult):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == order.size:
            changes[f.name] = value[order]
    return replace(result, **changes)


def add_log_arguments(parser) -> None:
    """``--log``, ``--resume`` and ``--chunk`` of the evaluation commands."""
    parser.add_argument("--log", metavar="PATH.jsonl", default=None,
                        help="append the finished trials to this JSONL run log as they finish "
                             "(default: next to --json, its name ending .log.jsonl; none "
                             "without --json)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted run of the run log: the same arguments, "
                             "only the trials it lacks are run (default: off, a new log)")
    parser.add_argument("--chunk", type=int, default=None, metavar="N",
                        help="log every N finished trials of a cell (default: a whole cell, or "
                             "one part per worker)")


def log_path(args) -> Path | None:
    """``--log``, or the default next to ``--json`` (None without either)."""
    if getattr(args, "log", None):
        return Path(args.log)
    json_path = getattr(args, "json", None)
    if json_path:
        p = Path(json_path)
        return p.with_name(p.stem + ".log.jsonl")
    return None


def open_log(args, command: str, extra: dict | None = None) -> RunLog | None:
    """The run log of a command's ``args`` (its configuration: every argument but those of
    ``NOT_CONFIGURATION``, plus ``extra``), or None when there is none to write."""
    chunk = getattr(args, "chunk", None)
    if chunk is not None and chunk < 1:
        raise ValueError(f"--chunk: expected >= 1, got {chunk}")
    path = log_path(args)
    if path is None:
        if getattr(args, "resume", False):
            raise ValueError("--resume: expected --log PATH (or --json PATH, whose run log is "
                             "next to it), got neither")
        return None
    config = {k: v for k, v in sorted(vars(args).items()) if k not in NOT_CONFIGURATION}
    config.update(extra or {})
    return RunLog.open(path, command=command, config=config,
                       resume=bool(getattr(args, "resume", False)))


def interrupted_message(exc: EvaluationInterrupted) -> str:
    where = (f"; the finished trials are in {exc.log}: rerun with the same arguments and "
             f"--resume to continue" if exc.log is not None else
             " (no run log: pass --log PATH or --json PATH to keep finished trials)")
    return f"interrupted: {len(exc.rows)} row(s) shown above{where}"


def iter_local(run_one: Callable[[np.ndarray], SimulationResult]) -> Callable:
    """``run`` for ``run_cell`` that runs the parts one after another in this process."""
    def run(parts: list[np.ndarray]) -> Iterator:
        for pos in parts:
            yield pos, run_one(pos)
    return run

"""The evaluation harness: ego policies x opponents x seeded trials -> a table of metrics.

Metrics per (ego, opponent) pair over N trials (the same trials, i.e. the same starts and hidden
opponent parameters, for every pair):

* ``failure_rate``: fraction of trials that entered the failure set (g < 0);
* ``completion_rate``: fraction that reached the target (l >= 0) without failing;
* ``timeout_rate``: neither within the time limit;
* ``incompletion_rate``: failures plus time-outs (the paper's Table 2 metric);
* ``completion_time_mean`` / ``completion_time_std``: over completed trials only (seconds; NaN,
  written as null in JSON, when fewer than one / two trials completed);
* ``intervention_rate``: fraction of simulated steps on which a safety layer intervened (zero for
  unshielded policies);
* ``ego_time_s``: wall time spent inside the ego policy, ``wall_time_s``: the whole simulation, so
  that planner time is reported apart from simulation time; for shielded egos also
  ``planner_time_s`` (the nominal) and ``shield_time_s`` (the shield), else null. In the JSON
  (``ComparisonRow.as_dict``) every ``*_time_s`` field sits in a nested ``timing`` dict, so that two
  runs' result files compare equal with a plain diff of the rest;
* ``*_ci95``: the Wilson 95 % interval of each rate over trials (failure, completion, time-out,
  incompletion, violation, recovery, false alarm) or over steps (intervention, violation steps).
* ``mean_squared_jerk``: the per-trial mean squared jerk of the applied longitudinal
  acceleration ((a_k - a_{k-1}) / dt, m^2/s^6), averaged over the trials of two or more steps;
* ``steering_sign_changes``: the per-trial number of sign changes of the steering rate (for a
  point-mass ego, of the rate of its lateral control), averaged over the trials; both defined in
  ``games.smoothness`` (null when the ego's controls have no such channels).

Each row also says what produced it: the scenario and a fingerprint of its parameters
(``scenario_digest``), the time limit, ego, shield configuration, opponent, distribution, trials,
seed, the trained files' hashes, the library's version and commit and the backend (``local``,
``workers=N``, or with ``backend="ray"`` ``ray`` / ``ray:ADDRESS``: chunks of trials as Ray tasks,
``dgshield.ray_runner``; the same rows whatever ran them). With a run log (``dgshield.runlog``)
finished chunks of trials are appended to a JSONL file as they finish and a resumed run runs only
what the log lacks; Ctrl-C raises ``EvaluationInterrupted`` with the rows finished so far.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.simulate import EgoPolicy, Opponent, SimulationResult, simulate

from . import registry
from .registry import make_ego, make_opponent

__all__ = ["ComparisonRow", "summarize", "compare", "format_table", "library_info",
           "wilson_interval", "format_ci", "scenario_digest", "provenance", "TIMING_FIELDS",
           "make_runner", "BACKENDS"]


@dataclass(frozen=True)
class ComparisonRow:
    scenario: str
    ego: str
    opponent: str
    trials: int
    seed: int
    distribution: str
    failure_rate: float
    completion_rate: float
    timeout_rate: float
    incompletion_rate: float
    completion_time_mean: float
    completion_time_std: float
    intervention_rate: float
    wall_time_s: float
    ego_time_s: float
    planner_time_s: float = math.nan
    shield_time_s: float = math.nan
    # what produced the row: the shield that ran (``Shield.describe()``: configuration, where it
    # came from, the value source's artefacts and calibration; None when unshielded), the trained
    # files the ego and the opponent loaded, and the library (version, git commit)
    failure_ci95: tuple[float, float] = (math.nan, math.nan)  # Wilson 95 % interval
    incompletion_ci95: tuple[float, float] = (math.nan, math.nan)
    shield_record: dict | None = None
    artifacts: dict = field(default_factory=dict)
    library: dict = field(default_factory=dict)
    # the inference hypothesis (games.violation): the fraction of trials in which the opponent
    # acted outside the inferred bound at least once, and of all steps on which it did
    violation_rate: float = math.nan
    violation_step_rate: float = math.nan
    # the reaction to it (an ego with a violation monitor, shield.recovery): the fraction of
    # trials in which it acted in recovery, of trials in which it did so without any
    # out-of-bound action (false alarms), and the mean steps from a trial's first out-of-bound
    # action to its first recovering step (1: the next step; over trials with both)
    violation_rate_by_family: dict = field(default_factory=dict)  # trials, per family
    recovery_rate: float = math.nan
    false_alarm_rate: float = math.nan
    detection_delay_steps: float = math.nan
    # the configuration that produced the row (beside ego, opponent, trials, seed, distribution,
    # shield_record, artifacts and library): the scenario's parameters' fingerprint
    # (``scenario_digest``), its time limit and where it ran (``local``, ``workers=N``, ``ray``)
    scenario_fingerprint: str | None = None
    time_limit_s: float = math.nan
    backend: str = "local"
    thresholds: dict = field(default_factory=dict)  # epsilon per hypothesis family
    # Wilson 95 % intervals of the other rates (over trials; intervention and violation steps
    # over the steps run)
    completion_ci95: tuple[float, float] = (math.nan, math.nan)
    timeout_ci95: tuple[float, float] = (math.nan, math.nan)
    intervention_ci95: tuple[float, float] = (math.nan, math.nan)
    violation_ci95: tuple[float, float] = (math.nan, math.nan)
    violation_step_ci95: tuple[float, float] = (math.nan, math.nan)
    recovery_ci95: tuple[float, float] = (math.nan, math.nan)
    false_alarm_ci95: tuple[float, float] = (math.nan, math.nan)
    # smoothness of the applied ego controls (games.smoothness), per trial, averaged
    mean_squared_jerk: float = math.nan
    steering_sign_changes: float = math.nan

    def as_dict(self) -> dict:
        """JSON-ready: NaN becomes None, tuples lists; the timing fields (``*_time_s``) go in a
        nested ``timing`` dict, apart from the results."""
        out = _json_ready(asdict(self))
        timing = {k: out.pop(k) for k in list(out) if k in TIMING_FIELDS}
        return {**out, "timing": timing}


# the fields that measure how long a run took rather than what it found (``as_dict``: ``timing``)
TIMING_FIELDS = tuple(f for f in ComparisonRow.__dataclass_fields__ if f.endswith("_time_s"))


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def scenario_digest(scenario: Scenario) -> str:
    """A fingerprint of the scenario's parameters: the digest of the grid values' canonical
    description (``learned_values.grid.io.scenario_fingerprint``: dynamics, bounds, hypotheses,
    belief updater, margins) with the time limit, target speed, lane and opponent noise."""
    from learned_values.grid.io import scenario_fingerprint

    from .runlog import digest

    return digest({**scenario_fingerprint(scenario), "time_limit_s": scenario.time_limit_s,
                   "target_speed": scenario.target_speed, "lane_y": scenario.lane_y,
                   "opponent_noise": list(scenario.opponent_noise)})


def provenance(scenario: Scenario, backend: str = "local") -> dict:
    """The ``ComparisonRow`` fields that say which scenario ran, and where."""
    return {"scenario_fingerprint": scenario_digest(scenario),
            "time_limit_s": float(scenario.time_limit_s), "backend": backend,
            "thresholds": {f.name: float(f.threshold) for f in scenario.hypotheses.families}}


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054
                    ) -> tuple[float, float]:
    """The Wilson score interval (default 95 %) of a binomial rate ``successes / trials``."""
    k, n = int(successes), int(trials)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"expected 0 <= successes <= trials and trials >= 1, got {k}, {n}")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(result: SimulationResult, *, scenario: str, ego: str, opponent: str, seed: int,
              distribution: str, families: tuple[str, ...] | None = None) -> ComparisonRow:
    """The row of one pair; ``families``: the hypothesis families' names (per-family violation
    rates)."""
    n = result.num_trials
    done = result.completion_time_s[result.completed]
    steps = int(result.active_steps.sum())
    return ComparisonRow(
        scenario=scenario, ego=ego, opponent=opponent, trials=n, seed=seed,
        distribution=distribution,
        failure_rate=float(result.failed.mean()),
        failure_ci95=wilson_interval(int(result.failed.sum()), n),
        incompletion_ci95=wilson_interval(int(n - result.completed.sum()), n),
        completion_rate=float(result.completed.mean()),
        timeout_rate=float(result.timed_out.mean()),
        incompletion_rate=float(1.0 - result.completed.mean()),
        completion_time_mean=float(done.mean()) if done.size else math.nan,
        completion_time_std=float(done.std(ddof=1)) if done.size > 1 else math.nan,
        intervention_rate=float(result.intervention_steps.sum() / steps) if steps else 0.0,
        completion_ci95=wilson_interval(int(result.completed.sum()), n),
        timeout_ci95=wilson_interval(int(result.timed_out.sum()), n),
        intervention_ci95=_interval(int(result.intervention_steps.sum()), steps),
        wall_time_s=float(result.wall_time_s),
        ego_time_s=float(result.ego_time_s),
        planner_time_s=float((result.ego_timing or {}).get("planner_time_s", math.nan)),
        shield_time_s=float((result.ego_timing or {}).get("shield_time_s", math.nan)),
        **_violation_rates(result, steps, families),
        **_smoothness(result),
    )


def _smoothness(result: SimulationResult) -> dict:
    out = {}
    jerk = result.mean_squared_jerk
    if jerk is not None and np.any(~np.isnan(jerk)):
        out["mean_squared_jerk"] = float(np.nanmean(jerk))
    if result.steering_sign_changes is not None and result.steering_sign_changes.size:
        out["steering_sign_changes"] = float(result.steering_sign_changes.mean())
    return out


def _violation_rates(result: SimulationResult, steps: int, families=None) -> dict:
    if result.violation_steps is None:
        return {}
    n = result.num_trials
    out = {"violation_rate": float((result.violation_steps > 0).mean()),
           "violation_step_rate": float(result.violation_steps.sum() / steps) if steps else 0.0,
           "violation_ci95": wilson_interval(int((result.violation_steps > 0).sum()), n),
           "violation_step_ci95": _interval(int(result.violation_steps.sum()), steps)}
    if result.violation_family_steps is not None and families is not None:
        out["violation_rate_by_family"] = {
            name: float((result.violation_family_steps[:, k] > 0).mean())
            for k, name in enumerate(families)}
    first = result.first_recovery_step
    if first is None:
        return out
    recovered, violated = first >= 0, result.first_violation_step >= 0
    both = recovered & violated
    delay = first[both] - result.first_violation_step[both]
    return {**out, "recovery_rate": float(recovered.mean()),
            "false_alarm_rate": float((recovered & ~violated).mean()),
            "detection_delay_steps": float(delay.mean()) if delay.size else math.nan,
            "recovery_ci95": wilson_interval(int(recovered.sum()), n),
            "false_alarm_ci95": wilson_interval(int((recovered & ~violated).sum()), n)}


def _interval(successes: int, trials: int) -> tuple[float, float]:
    return wilson_interval(successes, trials) if trials > 0 else (math.nan, math.nan)


def _resolve(item, scenario: Scenario, make, **options):
    if isinstance(item, str):
        return item, make(item, scenario, **options)
    name, policy = item
    return str(name), policy


def _ego_options(item, shield):
    """``shield``: ``(shield_config, shield_overrides)`` for shielded ego names."""
    if not (isinstance(item, str) and "+" in item):
        return {}
    config, overrides = shield
    return {"shield_config": config, "shield_overrides": overrides}


def library_info() -> dict:
    """This library's version and, in a git checkout, the commit (``+dirty`` with local
    changes); recorded in every result row."""
    import subprocess
    from importlib.metadata import PackageNotFoundError, version
    from pathlib import Path

    try:
        lib = version("deception-shield")
    except PackageNotFoundError:
        lib = "unknown"
    root = Path(__file__).resolve().parent.parent
    commit = None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5, check=True).stdout.strip()
        commit = out + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass  # not a git checkout (an installed wheel): the version says what ran
    return {"version": lib, "git_commit": commit}


def _record(item, scenario, shield, kind: str, policy=None) -> tuple[dict | None, dict]:
    """(shield description, artifacts) of an ego or opponent item, for its rows; the built
    policy's own shield when there is one (a worker-built ego is described from its name)."""
    guard = getattr(policy, "shield", None)
    built = guard.describe() if hasattr(guard, "describe") else None
    if not isinstance(item, str):
        return built, {}
    described = built
    if kind == "ego" and policy is None:
        config, overrides = shield
        described = registry.describe_shield(item, scenario, shield_config=config,
                                             shield_overrides=overrides)
    return described, registry.artifacts(kind, item, scenario)


def _run_chunk(scenario, ego_item, opp_item, seed, trials, initial, record, shield):
    """One pair on one chunk of trials (runs in a worker process when workers > 1)."""
    _, ego = _resolve(ego_item, scenario, make_ego, **_ego_options(ego_item, shield))
    _, opp = _resolve(opp_item, scenario, make_opponent)
    return simulate(scenario, ego, opp, seed=seed, trials=trials, initial=initial, record=record)


def _compare(scenario: Scenario, egos: Sequence[str | tuple[str, EgoPolicy]],
             opponents: Sequence[str | tuple[str, Opponent]], *, trials: int, seed: int,
             distribution: str | None = None, progress: bool = True, record: bool = False,
            keep_results: bool = False, workers: int = 1, shield_config=None,
            shield_overrides: dict | None = None, trial_ids=None,
            initial: JointState | None = None, log=None, chunk: int | None = None,
            on_chunk=None, backend: str = "local", ray_address: str | None = None):
    """Run every (ego, opponent) pair on the same ``trials`` seeded trials.

    ``egos`` / ``opponents`` are registry names or ``(name, policy)`` pairs (policy objects must
    be picklable when ``workers > 1``). An ego name ``"NOMINAL+VALUE"`` is the nominal shielded
    by the value source VALUE with the source's own shield configuration, or ``shield_config``
    (a whole ``ShieldConfig``) in its place, and ``shield_overrides`` (``ShieldConfig`` fields)
    on top; each row records the shield that ran. ``workers > 1``
    splits the trials over that many processes; since a trial depends only on (seed, trial
    index), the results equal those of a single process. ``trial_ids`` / ``initial`` give the
    trials explicitly (e.g. starts kept by a filter); ``trials`` must then equal their number.
    ``backend="ray"`` runs the chunks as Ray tasks (``dgshield.ray_runner``; ``ray_address``:
    None starts a local instance with ``workers`` CPUs, ``"auto"`` or an address joins a cluster)
    with the same results.
    ``log`` (a ``dgshield.runlog.RunLog``): append each finished chunk of ``chunk`` trials
    (None: a whole pair, or one part per worker) to it, and run only the trials of a pair that
    it does not hold yet; ``on_chunk(ego, opponent, finished, trials)`` is called after each
    chunk. Ctrl-C raises ``dgshield.runlog.EvaluationInterrupted`` with the rows so far (a pair
    cut short: a row over its finished trials).
    Returns the rows and, with ``keep_results``, a dict ``{(ego, opponent): SimulationResult}``
    (else an empty dict); a pair resumed from a log has no trajectories.
    """
    from .runlog import EvaluationInterrupted, run_cell

    if int(trials) < 1:
        raise ValueError(f"trials: expected >= 1, got {trials}")
    if int(workers) < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    if chunk is not None and int(chunk) < 1:
        raise ValueError(f"chunk: expected >= 1 or None, got {chunk}")
    _check_backend(backend, ray_address)
    dist = scenario.default_distribution if distribution is None else distribution
    trial_ids, initial = _trials_of(scenario, int(trials), seed, dist, trial_ids, initial)
    pairs = [(e, o) for e in egos for o in opponents]
    keep = record or keep_results
    shield = (shield_config, dict(shield_overrides or {}))
    library = library_info()
    where = provenance(scenario)
    cell_key = functools.partial(_cell_key, scenario, where["scenario_fingerprint"], seed, dist,
                                 trial_ids, initial, shield)
    # before anything runs: a policy object's key is a digest of its state, which running changes
    keys = [cell_key(ego_item, opp_item) for ego_item, opp_item in pairs]
    rows, results = [], {}
    runner = make_runner(backend, int(workers), scenario, seed, trial_ids, initial, keep, shield,
                         ray_address=ray_address)
    where["backend"] = "local" if runner is None else runner.backend
    n = int(trials)
    bar = _progress(len(pairs) * n, progress)
    finished: list = []

    def finish(ego_item, opp_item, result, ego=None, opp=None):
        ego_name = ego_item if isinstance(ego_item, str) else str(ego_item[0])
        opp_name = opp_item if isinstance(opp_item, str) else str(opp_item[0])
        described, ego_files = _record(ego_item, scenario, shield, "ego", ego)
        _, opp_files = _record(opp_item, scenario, shield, "opponent", opp)
        row = summarize(result, scenario=scenario.name, ego=ego_name, opponent=opp_name,
                        seed=seed, distribution=dist,
                        families=tuple(f.name for f in scenario.hypotheses.families))
        rows.append(replace(row, shield_record=described, artifacts={**ego_files, **opp_files},
                            library=library, **where))
        if keep_results:
            results[(ego_name, opp_name)] = result

    try:
        for (ego_item, opp_item), key in zip(pairs, keys, strict=True):
            ego_name = ego_item if isinstance(ego_item, str) else str(ego_item[0])
            opp_name = opp_item if isinstance(opp_item, str) else str(opp_item[0])
            bar.set_description(f"{ego_name} vs {opp_name}")
            ego = opp = None
            finished = []
            counted = [0]

            def chunk_done(pos, counted=counted, ego_name=ego_name, opp_name=opp_name):
                counted[0] += len(pos)
                if on_chunk is not None:
                    on_chunk(ego_name, opp_name, counted[0], n)

            if runner is not None:
                run = runner.parts(ego_item, opp_item, on_part=lambda pos: bar.update(len(pos)))
            else:
                _, ego = _resolve(ego_item, scenario, make_ego, **_ego_options(ego_item, shield))
                _, opp = _resolve(opp_item, scenario, make_opponent)
                run = functools.partial(_run_local, scenario, ego, opp, seed, trial_ids, initial,
                                        keep, bar)
            def resumed(k, counted=counted):
                counted[0] = k
                bar.update(k)

            result = run_cell(key, n, _counting(run, chunk_done), log=log, chunk=chunk,
                              workers=1 if runner is None else runner.workers,
                              finished=finished, on_resumed=resumed)
            finish(ego_item, opp_item, result, ego, opp)
            finished = []
    except KeyboardInterrupt:
        if finished:  # the pair cut short: its finished trials
            from .runlog import assemble

            finish(ego_item, opp_item, assemble(finished), ego, opp)
        raise EvaluationInterrupted(rows, results, None if log is None else log.path) from None
    finally:
        bar.close()
        if runner is not None:
            runner.close()
    return rows, results


def _trials_of(scenario, trials: int, seed, dist, trial_ids, initial):
    if initial is None:
        trial_ids = np.arange(trials) if trial_ids is None else np.asarray(trial_ids)
        initial = scenario.sample_initial(seed, trial_ids, dist)
    else:
        initial = scenario.validate(initial)
        trial_ids = (np.arange(initial.physical.shape[0]) if trial_ids is None
                     else np.asarray(trial_ids, dtype=np.int64))
    if trial_ids.shape != (trials,) or initial.physical.shape[0] != trials:
        raise ValueError(f"trial_ids/initial: expected {trials} trials, got "
                         f"{trial_ids.shape[0]} ids and {initial.physical.shape[0]} states")
    return trial_ids, initial


def _cell_key(scenario, fingerprint, seed, dist, trial_ids, initial, shield, ego_item,
              opp_item) -> dict:
    """What one pair's trials depend on (the run log's cell key)."""
    from .runlog import trials_digest

    config, overrides = shield
    return {"scenario": scenario.name, "scenario_fingerprint": fingerprint,
            "time_limit_s": float(scenario.time_limit_s), "seed": int(seed),
            "distribution": dist, "trials": trials_digest(trial_ids, initial),
            "ego": _item_key(ego_item), "opponent": _item_key(opp_item),
            "shield_config": None if config is None else config.to_dict(),
            "shield_overrides": overrides}


def _item_key(item):
    """A name, or for a policy object its name and a digest of its pickled state."""
    if isinstance(item, str):
        return item
    import hashlib
    import pickle

    name, policy = item
    try:
        state = hashlib.sha256(pickle.dumps(policy)).hexdigest()[:16]
    except Exception:  # an unpicklable policy: its type says what it is
        state = type(policy).__qualname__
    return [str(name), state]


def _counting(run, on_part):
    def counted(parts):
        for pos, result in run(parts):
            yield pos, result
            on_part(pos)
    return counted


def _run_local(scenario, ego, opp, seed, trial_ids, initial, keep, bar, parts):
    """``run`` of ``runlog.run_cell`` in this process; the bar counts trials, advanced per step."""
    steps = scenario.max_steps
    for pos in parts:
        shown, size = [0], len(pos)

        def tick(t, size=size, shown=shown):
            now = size * (t + 1) // steps
            bar.update(now - shown[0])
            shown[0] = now

        result = simulate(scenario, ego, opp, seed=seed, trials=trial_ids[pos],
                          initial=initial[pos], record=keep, on_step=tick)
        bar.update(len(pos) - shown[0])
        yield pos, result


@functools.wraps(_compare)
def compare(*args, **kwargs):
    # with BLAS limited to one thread for the evaluation (dgshield.threads)
    from .threads import blas_limit

    with blas_limit():
        return _compare(*args, **kwargs)


BACKENDS = ("local", "ray")


def _check_backend(backend: str, ray_address: str | None) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {list(BACKENDS)}, got {backend!r}")
    if ray_address is not None and backend != "ray":
        raise ValueError(f"ray_address: expected backend 'ray' with it, got backend {backend!r}")


def make_runner(backend: str, workers: int, scenario, seed, trial_ids, initial, record, shield,
                *, ray_address: str | None = None):
    """What runs the parts of a cell's trials away from this process: Ray tasks
    (``dgshield.ray_runner.RayRunner``), ``workers`` local processes (``_ParallelRunner``), or
    None (this process). A runner has ``parts(ego, opponent, on_part)`` (the ``run`` of
    ``runlog.run_cell``), ``close()``, ``backend`` (the rows' field) and ``workers`` (the parts
    of a cell without a chunk size)."""
    _check_backend(backend, ray_address)
    if backend == "ray":
        from .ray_runner import RayRunner

        return RayRunner(workers, scenario, seed, trial_ids, initial, record, shield,
                         address=ray_address)
    if workers > 1:
        return _ParallelRunner(workers, scenario, seed, trial_ids, initial, record, shield)
    return None


class _ParallelRunner:
    """Runs parts of the trials (position arrays) in spawned processes."""

    def __init__(self, workers, scenario, seed, trial_ids, initial, record, shield):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from .threads import limit_blas_threads

        self.backend, self.workers = f"workers={int(workers)}", int(workers)
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=limit_blas_threads)
        self._args = (scenario, seed, trial_ids, initial, record, shield)

    def parts(self, ego_item, opp_item, on_part):
        """``run`` of ``runlog.run_cell``: yields ``(positions, result)`` as each part ends."""
        from concurrent.futures import as_completed

        scenario, seed, trial_ids, initial, record, shield = self._args

        def run(parts):
            futures = {self._pool.submit(_run_chunk, scenario, ego_item, opp_item, seed,
                                         trial_ids[pos], initial[pos], record, shield): pos
                       for pos in parts}
            try:
                for f in as_completed(futures):
                    pos = futures[f]
                    on_part(pos)
                    yield pos, f.result()
            finally:
                for f in futures:
                    f.cancel()
        return run

    def close(self):
        self._pool.shutdown(cancel_futures=True)


def _progress(total: int, enabled: bool):
    # a bar on a terminal, a line per tenth elsewhere (dgshield.progress)
    from .progress import progress_bar

    return progress_bar(total, enabled=enabled, unit="trial", leave=False)


def _fmt_pct(x: float) -> str:
    return f"{100 * x:5.1f} %"


def _fmt_time(mean: float, std: float) -> str:
    if math.isnan(mean):
        return "   -"
    return f"{mean:5.2f} +- {std:4.2f}" if not math.isnan(std) else f"{mean:5.2f}"


def format_ci(interval) -> str:
    """A Wilson interval in percent, ``lo-hi``; ``-`` when undefined."""
    lo, hi = interval
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi):
        return "-"
    return f"{100 * lo:.1f}-{100 * hi:.1f}"


def format_table(rows: Iterable[ComparisonRow]) -> str:
    """A plain-text table like the paper's (rates in percent, time in seconds; the failure
    rate's Wilson 95 % interval beside it)."""
    header = (f"{'scenario':<13} {'ego':<22} {'opponent':<28} {'trials':>6} {'fail':>8} "
              f"{'fail 95% CI':>12} {'complete':>9} {'incomplete':>10} {'time (s)':>14} "
              f"{'interv.':>8}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(
            f"{r.scenario:<13} {r.ego:<22} {r.opponent:<28} {r.trials:>6} "
            f"{_fmt_pct(r.failure_rate):>8} {format_ci(r.failure_ci95):>12} "
            f"{_fmt_pct(r.completion_rate):>9} "
            f"{_fmt_pct(r.incompletion_rate):>10} "
            f"{_fmt_time(r.completion_time_mean, r.completion_time_std):>14} "
            f"{_fmt_pct(r.intervention_rate):>8}")
    return "\n".join(lines)

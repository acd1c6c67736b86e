"""Sweeps: a grid of scenarios x egos x shields x shield overrides x opponents x seeds, and
trainings of scenarios x games x training seeds.

A sweep is described by a TOML file with a ``[sweep]`` table, a ``[train]`` table, or both::

    [sweep]
    scenarios = ["crossing-18d", "crossing-5d"]
    egos = ["lane-keep"]                  # ego names, or NOMINAL+VALUE
    shields = ["none"]                    # value sources shielding every ego, or "none"
    opponents = ["noisily-rational", "random"]
    seeds = [0, 1]
    trials = 5
    distribution = "..."                  # optional: the scenarios' own by default
    time_limit = 10.0                     # optional, seconds: the scenarios' own by default

    [[sweep.overrides]]                   # optional: one cell per table for each shielded ego
    mode = "blend"                        # also monitor, margin, horizon, adversaries,
    recovery = false                      # terminal_margin (negative: none), recovery

    [train]                               # optional: one training per (scenario, game, seed)
    scenarios = ["crossing-18d"]          # scenarios with a training preset
    games = ["deception"]                 # deception or robust (dgshield train --game)
    budget = "smoke"                      # full, authors or smoke (dgshield train --budget)
    seeds = [0, 1, 2]                     # training seeds (dgshield train --seed)
    out = "sweep-train"                   # folder: one sub-folder per training
    selection = "safe-progress"           # optional, as dgshield train's --selection; also
    mode = "reach-avoid"                  # --mode, floor_anchor_only (--floor-anchor-only),
    optimizer = "fused"                   # --optimizer, threads (--threads: the CPUs of a
    tensorboard = false                   # training's Ray task) and tensorboard

Every name is checked before anything runs (``SweepError`` names the bad key and value; unknown
keys and tables are refused). An evaluation cell is one (scenario, ego, shield, overrides,
opponent, seed); it runs through
``dgshield.evaluation.compare`` exactly as ``dgshield compare`` would run that one pair, so its
row is the row ``compare`` gives. An unshielded ego (shield ``"none"``) runs once per cell, not
once per override table.

A training cell is one (scenario, game, seed): it runs what ``dgshield train --scenario S --game
G --budget B --seed K --out OUT/S-G-seedK --no-progress`` (with the table's other options) runs,
through that command's own code (``dgshield.commands.train.train``), in the folder
``OUT/S-G-seedK`` (relative to the working directory, as ``--out`` of the command). As the
command does, it resumes from the folder's ``resume.pt`` when one is there: a training that was
interrupted goes on from its last saved state, and one that finished only selects its ego again
(a new checkpoint file, with the same networks). The training cells run before the evaluation
cells.

The results file is JSONL: one line per finished cell, appended as it finishes. An evaluation
cell's line is its row (``ComparisonRow.as_dict()``); a training cell's line holds
``"kind": "train"``, the ``"summary"`` that the command writes to ``summary.json``, the
``"checkpoint"`` (``{"path", "sha256"}``: the trained ``model.safetensors``, its absolute path and
the SHA-256 of its bytes), the ``"backend"`` and the ``"library"`` (version and commit). Every
line holds under ``"sweep_cell"`` the cell's configuration (a training's with ``"kind": "train"``).
Resuming reads the file (a last line cut short by a kill is dropped) and runs only the cells
whose configuration no line holds. With ``backend="ray"`` each cell is one Ray task
(``dgshield.ray_runner`` connects or starts the instance; a training's task takes ``threads``
CPUs) and lines are appended in the order the cells finish; locally the cells run one after
another, each evaluation over ``workers`` processes, each training in this process. On a cluster
the training folders must be on a file system that every node sees, at the same path.

A training's summary (its ``wall_time_s`` and steps per second aside) and networks depend only
on its configuration and seed; the checkpoint's hash does not repeat (its metadata holds the
wall time).
A ``[sweep]`` grid evaluates a trained checkpoint under a bundled name through the
``DGSHIELD_CHECKPOINTS`` variable (``learned_values.isaacs.policies``), e.g.
``DGSHIELD_CHECKPOINTS=crossing-18d/deception-game=sweep-train/crossing-18d-deception-seed0/``
``model.safetensors dgshield sweep eval.toml --out eval.jsonl``: every ego, opponent or value
source that loads that name (``deception-game``, ``mpc+deception-game``, ...) loads the trained
file, and each row records its hash.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from .evaluation import ComparisonRow, compare

__all__ = ["SweepConfig", "SweepError", "Cell", "TrainGrid", "TrainCell", "load_config",
           "parse_config", "cells", "train_cells", "run_sweep", "run_cell", "run_train_cell",
           "read_results", "is_train_line", "OVERRIDE_KEYS", "TRAIN_KEYS"]

SWEEP_KEYS = frozenset({"scenarios", "egos", "shields", "overrides", "opponents", "seeds",
                        "trials", "distribution", "time_limit"})
REQUIRED_KEYS = ("scenarios", "egos", "opponents", "seeds", "trials")
# override key -> allowed values (a tuple) or type
OVERRIDE_KEYS = {"mode": ("switch", "blend"), "monitor": ("value", "rollout"), "margin": float,
                 "horizon": int, "adversaries": ("source", "source+bound"),
                 "terminal_margin": float, "recovery": bool}
TRAIN_KEYS = frozenset({"scenarios", "games", "budget", "seeds", "out", "selection", "mode",
                        "floor_anchor_only", "optimizer", "threads", "tensorboard"})
TRAIN_REQUIRED = ("scenarios", "games", "budget", "seeds", "out")
# [train] keys that set a `dgshield train` option of what the training computes (in the cell's
# configuration); threads and tensorboard only say how it runs
TRAIN_OPTIONS = ("selection", "mode", "floor_anchor_only", "optimizer")


class SweepError(ValueError):
    """A sweep configuration that cannot run (the message names the key and the value)."""


@dataclass(frozen=True)
class SweepConfig:
    """A checked sweep (see the module docstring for each field)."""

    scenarios: tuple[str, ...] = ()  # empty: no [sweep] table, no evaluation cells
    egos: tuple[str, ...] = ()
    opponents: tuple[str, ...] = ()
    seeds: tuple[int, ...] = ()
    trials: int = 0
    shields: tuple[str, ...] = ("none",)
    overrides: tuple[dict, ...] = field(default_factory=tuple)
    distribution: str | None = None
    time_limit: float | None = None
    train: TrainGrid | None = None  # the [train] table, if any


@dataclass(frozen=True)
class TrainGrid:
    """A checked ``[train]`` table: ``options`` holds every key of ``TRAIN_OPTIONS`` (absent
    ones at the train command's defaults)."""

    scenarios: tuple[str, ...]
    games: tuple[str, ...]
    budget: str
    seeds: tuple[int, ...]
    out: str
    options: dict
    threads: int = 1
    tensorboard: bool = True


@dataclass(frozen=True)
class Cell:
    """One cell of the grid; ``ego`` is the name ``compare`` runs (``EGO+SHIELD`` if shielded)."""

    scenario: str
    ego: str
    shield: str
    overrides: dict
    opponent: str
    seed: int
    trials: int
    distribution: str | None
    time_limit: float | None

    def key(self) -> dict:
        """The cell's configuration (what the results file records and ``--resume`` matches)."""
        return {"scenario": self.scenario, "ego": self.ego, "shield": self.shield,
                "shield_overrides": dict(sorted(self.overrides.items())),
                "opponent": self.opponent, "seed": self.seed, "trials": self.trials,
                "distribution": self.distribution, "time_limit": self.time_limit}


@dataclass(frozen=True)
class TrainCell:
    """One training: ``dgshield train`` with ``argv()`` in the folder ``out``."""

    scenario: str
    game: str
    budget: str
    seed: int
    out: str
    options: dict
    threads: int = 1
    tensorboard: bool = True

    def key(self) -> dict:
        """The training's configuration (what the results file records and ``--resume``
        matches): not ``threads`` and ``tensorboard``, which change how it runs only."""
        return {"kind": "train", "scenario": self.scenario, "game": self.game,
                "budget": self.budget, "seed": self.seed,
                **{k: self.options[k] for k in TRAIN_OPTIONS}, "out": self.out}

    def argv(self, out: str | None = None) -> list[str]:
        """The ``dgshield train`` arguments of this training (``--out out`` if given)."""
        actions = _train_actions()
        argv = ["--scenario", self.scenario, "--game", self.game, "--budget", self.budget,
                "--seed", str(self.seed), "--out", self.out if out is None else out,
                "--threads", str(self.threads), "--no-progress"]
        for key in TRAIN_OPTIONS:
            action, value = actions[key], self.options[key]
            if action.nargs == 0:  # a flag
                argv += [action.option_strings[0]] if value else []
            elif value is not None:
                argv += [action.option_strings[0], str(value)]
        return argv + ([] if self.tensorboard else ["--no-tensorboard"])


def _train_parser():
    """The ``dgshield train`` command's own argument parser."""
    import argparse

    from .commands import train as command

    parser = argparse.ArgumentParser(prog="dgshield train")
    command.add_arguments(parser)
    return parser


def _train_actions() -> dict:
    return {a.dest: a for a in _train_parser()._actions}


def load_config(path) -> SweepConfig:
    """The checked sweep of the TOML file ``path``."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: expected a sweep configuration file, got no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: expected TOML, got a syntax error ({exc})") from None
    return parse_config(data, where=str(path))


def _list(table: dict, key: str, kind: type, where: str, name: str = "sweep") -> tuple:
    value = table[key]
    if not isinstance(value, list) or not value:
        raise SweepError(f"{where}: {name}.{key}: expected a non-empty list, got {value!r}")
    for item in value:
        if not isinstance(item, kind) or isinstance(item, bool):
            raise SweepError(f"{where}: {name}.{key}: expected {kind.__name__} items, got "
                             f"{item!r}")
    if len(set(value)) != len(value):
        raise SweepError(f"{where}: {name}.{key}: expected distinct items, got {value!r}")
    return tuple(value)


def _unknown(names, known, key: str, where: str) -> None:
    for name in names:
        if name not in known:
            raise SweepError(f"{where}: {key}: unknown name {name!r}; expected one of "
                             f"{sorted(known)}")


def _override(table, index: int, where: str) -> dict:
    at = f"{where}: sweep.overrides[{index}]"
    if not isinstance(table, dict):
        raise SweepError(f"{at}: expected a table, got {table!r}")
    out = {}
    for key, value in table.items():
        if key not in OVERRIDE_KEYS:
            raise SweepError(f"{at}: unknown key {key!r}; expected some of "
                             f"{sorted(OVERRIDE_KEYS)}")
        allowed = OVERRIDE_KEYS[key]
        if isinstance(allowed, tuple):
            if value not in allowed:
                raise SweepError(f"{at}.{key}: expected one of {list(allowed)}, got {value!r}")
        elif allowed is bool:
            if not isinstance(value, bool):
                raise SweepError(f"{at}.{key}: expected true or false, got {value!r}")
        elif allowed is int:
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise SweepError(f"{at}.{key}: expected an integer >= 1, got {value!r}")
        elif not isinstance(value, (int, float)) or isinstance(value, bool):
            raise SweepError(f"{at}.{key}: expected a number, got {value!r}")
        if key == "terminal_margin":  # as the CLI's --terminal-margin: negative is none
            value = None if value < 0 else float(value)
        elif allowed is float:
            value = float(value)
        out[key] = value
    if not out:
        raise SweepError(f"{at}: expected at least one of {sorted(OVERRIDE_KEYS)}, got an empty "
                         f"table")
    return out


def parse_config(data: dict, *, where: str = "sweep") -> SweepConfig:
    """The checked sweep of a parsed TOML document (``SweepError`` on the first problem)."""
    for key in data:
        if key not in ("sweep", "train"):
            raise SweepError(f"{where}: unknown table or key {key!r}; expected [sweep] or "
                             f"[train]")
    if "sweep" not in data and "train" not in data:
        raise SweepError(f"{where}: expected a [sweep] or a [train] table, got neither")
    train = _train_grid(data["train"], where) if "train" in data else None
    if "sweep" not in data:
        return SweepConfig(train=train)
    table = _sweep_table(data, where)
    scenarios, egos, shields = _names(table, where)
    opponents = _list(table, "opponents", str, where)
    from . import registry

    _unknown(opponents, registry.opponent_names(), "sweep.opponents", where)
    seeds = _list(table, "seeds", int, where)
    trials = table["trials"]
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise SweepError(f"{where}: sweep.trials: expected an integer >= 1, got {trials!r}")
    raw = table.get("overrides", [])
    if not isinstance(raw, list):
        raise SweepError(f"{where}: sweep.overrides: expected a list of tables "
                         f"([[sweep.overrides]]), got {raw!r}")
    overrides = tuple(_override(t, i, where) for i, t in enumerate(raw))
    if overrides and all(s == "none" for s in shields) and all("+" not in e for e in egos):
        raise SweepError(f"{where}: sweep.overrides: expected a shielded ego (sweep.shields or "
                         f"NOMINAL+VALUE egos) to override, got none")
    return SweepConfig(scenarios=scenarios, egos=egos, opponents=opponents, seeds=seeds,
                       trials=trials, shields=shields, overrides=overrides,
                       distribution=_distribution(table, scenarios, where),
                       time_limit=_time_limit(table, where), train=train)


def _sweep_table(data: dict, where: str) -> dict:
    """The ``[sweep]`` table, with no unknown keys and every required key."""
    return _table(data, "sweep", SWEEP_KEYS, REQUIRED_KEYS, where)


def _table(data: dict, name: str, known, required, where: str) -> dict:
    table = data[name]
    if not isinstance(table, dict):
        raise SweepError(f"{where}: {name}: expected a [{name}] table, got {table!r}")
    for key in table:
        if key not in known:
            raise SweepError(f"{where}: {name}.{key}: unknown key; expected some of "
                             f"{sorted(known)}")
    for key in required:
        if key not in table:
            raise SweepError(f"{where}: {name}.{key}: required, got no such key")
    return table


def _train_grid(data, where: str) -> TrainGrid:
    """The checked ``[train]`` table: every value as ``dgshield train`` accepts it, and every
    training's preset made once (a scenario without one is refused here)."""
    from games.scenarios import scenario_names

    table = _table({"train": data}, "train", TRAIN_KEYS, TRAIN_REQUIRED, where)
    actions = _train_actions()

    def choice(key: str, value, dest: str | None = None):
        allowed = actions[dest or key].choices
        if value not in allowed:
            raise SweepError(f"{where}: train.{key}: expected one of {list(allowed)}, got "
                             f"{value!r}")
        return value

    scenarios = _list(table, "scenarios", str, where, "train")
    _unknown(scenarios, scenario_names(), "train.scenarios", where)
    games = tuple(choice("games", g, "game") for g in _list(table, "games", str, where, "train"))
    budget = choice("budget", table["budget"])
    seeds = _list(table, "seeds", int, where, "train")
    for seed in seeds:
        if seed < 0:
            raise SweepError(f"{where}: train.seeds: expected integers >= 0, got {seed!r}")
    out = table["out"]
    if not isinstance(out, str) or not out.strip():
        raise SweepError(f"{where}: train.out: expected a folder name, got {out!r}")
    options = {}
    for key in TRAIN_OPTIONS:
        value = table.get(key, actions[key].default)
        if actions[key].nargs == 0:
            if not isinstance(value, bool):
                raise SweepError(f"{where}: train.{key}: expected true or false, got {value!r}")
        elif value is not None:
            choice(key, value)
        options[key] = value
    threads = table.get("threads", actions["threads"].default)
    if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
        raise SweepError(f"{where}: train.threads: expected an integer >= 1, got {threads!r}")
    tensorboard = table.get("tensorboard", True)
    if not isinstance(tensorboard, bool):
        raise SweepError(f"{where}: train.tensorboard: expected true or false, got "
                         f"{tensorboard!r}")
    grid = TrainGrid(scenarios=scenarios, games=games, budget=budget, seeds=seeds, out=out,
                     options=options, threads=threads, tensorboard=tensorboard)
    from .commands.train import configuration

    parser = _train_parser()
    for cell in train_cells(SweepConfig(train=grid)):
        try:
            configuration(parser.parse_args(cell.argv()))
        except ValueError as exc:
            raise SweepError(f"{where}: train.scenarios: expected scenarios with a training "
                             f"preset, got {cell.scenario!r} ({exc})") from None
    return grid


def _names(table: dict, where: str) -> tuple[tuple, tuple, tuple]:
    """The checked scenarios, egos and shields."""
    from games.scenarios import scenario_names

    from . import registry

    scenarios = _list(table, "scenarios", str, where)
    _unknown(scenarios, scenario_names(), "sweep.scenarios", where)
    egos = _list(table, "egos", str, where)
    ego_names, values = set(registry.ego_names()), set(registry.value_source_names())
    for ego in egos:
        nominal, _, value = ego.partition("+")
        if ego not in ego_names and not (value and nominal in ego_names and value in values):
            raise SweepError(f"{where}: sweep.egos: unknown ego {ego!r}; expected one of "
                             f"{sorted(ego_names)} or NOMINAL+VALUE with a value source of "
                             f"{sorted(values)}")
    shields = _list(table, "shields", str, where) if "shields" in table else ("none",)
    _unknown(shields, values | {"none"}, "sweep.shields", where)
    if any(s != "none" for s in shields):
        for ego in egos:
            if "+" in ego:
                raise SweepError(f"{where}: sweep.egos: {ego!r} is shielded already; expected "
                                 f"plain ego names with sweep.shields other than none")
    return scenarios, egos, shields


def _time_limit(table: dict, where: str) -> float | None:
    value = table.get("time_limit")
    if value is None:
        return None
    if (not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0
            or not math.isfinite(value)):
        raise SweepError(f"{where}: sweep.time_limit: expected seconds > 0, got {value!r}")
    return float(value)


def _distribution(table: dict, scenarios: tuple, where: str) -> str | None:
    value = table.get("distribution")
    if value is None:
        return None
    if not isinstance(value, str):
        raise SweepError(f"{where}: sweep.distribution: expected a name, got {value!r}")
    from games import scenario as make_scenario

    for name in scenarios:
        known = make_scenario(name).initial_distributions
        if value not in known:
            raise SweepError(f"{where}: sweep.distribution: {value!r} is not a distribution of "
                             f"{name}; expected one of {sorted(known)}")
    return value


def cells(config: SweepConfig) -> list[Cell]:
    """The grid, scenario-major: scenarios x egos x shields x overrides x opponents x seeds (an
    unshielded ego once, whatever the override tables)."""
    out = []
    for scenario in config.scenarios:
        for ego in config.egos:
            for shield in config.shields:
                name = ego if shield == "none" else f"{ego}+{shield}"
                shielded = "+" in name
                for overrides in (config.overrides or ({},)) if shielded else ({},):
                    for opponent in config.opponents:
                        for seed in config.seeds:
                            out.append(Cell(scenario, name, shield, dict(overrides), opponent,
                                            seed, config.trials, config.distribution,
                                            config.time_limit))
    return out


def train_cells(config: SweepConfig) -> list[TrainCell]:
    """The trainings, scenario-major: scenarios x games x seeds (none without a [train])."""
    grid = config.train
    if grid is None:
        return []
    return [TrainCell(scenario, game, grid.budget, seed,
                      str(Path(grid.out) / f"{scenario}-{game}-seed{seed}"), dict(grid.options),
                      grid.threads, grid.tensorboard)
            for scenario in grid.scenarios for game in grid.games for seed in grid.seeds]


def _scenario(cell: Cell):
    from games import scenario as make_scenario

    scenario = make_scenario(cell.scenario)
    return scenario if cell.time_limit is None else scenario.with_time_limit(cell.time_limit)


def run_cell(cell: Cell, *, workers: int = 1, backend: str = "local",
             ray_address: str | None = None) -> ComparisonRow:
    """The row of one cell: ``compare`` on its one (ego, opponent) pair."""
    (row,), _ = compare(_scenario(cell), [cell.ego], [cell.opponent], trials=cell.trials,
                        seed=cell.seed, distribution=cell.distribution, progress=False,
                        workers=workers, shield_overrides=cell.overrides, backend=backend,
                        ray_address=ray_address)
    return row


def run_train_cell(cell: TrainCell, *, backend: str = "local", cwd: str | None = None) -> dict:
    """The line of one training (without its ``sweep_cell``): ``dgshield train``'s own code on
    the cell's arguments, in its folder (relative to ``cwd``, default this process's)."""
    from learned_values.isaacs.checkpoint import content_hash

    from .commands.train import train
    from .evaluation import library_info

    folder = Path(cwd or os.getcwd()) / cell.out
    _, result, summary = train(_train_parser().parse_args(cell.argv(str(folder))))
    path = Path(result.artifact).resolve()
    return {"kind": "train", "summary": summary,
            "checkpoint": {"path": str(path), "sha256": content_hash(path)},
            "backend": backend, "library": library_info()}


def is_train_line(line: dict) -> bool:
    """Whether a results-file line is a training cell's (else an evaluation cell's row)."""
    return (line.get("sweep_cell") or {}).get("kind") == "train"


def read_results(path) -> list[dict]:
    """The lines of a results file (a last line cut short by a kill is left out)."""
    lines = []
    for text in Path(path).read_text().splitlines():
        try:
            lines.append(json.loads(text))
        except json.JSONDecodeError:
            break
    return lines


def _line(cell: Cell | TrainCell, result) -> dict:
    body = result if isinstance(cell, TrainCell) else result.as_dict()
    return {**body, "sweep_cell": cell.key()}


def _run_here(cell: Cell | TrainCell, workers: int):
    if isinstance(cell, TrainCell):
        return run_train_cell(cell)
    return run_cell(cell, workers=workers)


def run_sweep(config: SweepConfig, out, *, resume: bool = False, workers: int = 1,
              backend: str = "local", ray_address: str | None = None,
              on_cell: Callable[[Cell | TrainCell, ComparisonRow | dict, int, int], None]
              | None = None) -> list[ComparisonRow | dict]:
    """Run the cells of ``config`` (its trainings first) that ``out`` (a JSONL results file)
    does not hold yet (without ``resume``: all of them, over any old file), appending each
    cell's line as it finishes; ``on_cell(cell, result, done, total)`` after each. Returns the
    new results: an evaluation cell's row, a training cell's line (a dict)."""
    from .evaluation import _check_backend

    if int(workers) < 1:
        raise SweepError(f"workers: expected >= 1, got {workers}")
    _check_backend(backend, ray_address)
    out = Path(out)
    grid = [*train_cells(config), *cells(config)]
    done = set()
    if resume:
        if not out.is_file():
            raise SweepError(f"--resume: expected the results file {out} of an earlier sweep, "
                             f"got no such file")
        lines = read_results(out)
        out.write_text("".join(json.dumps(line) + "\n" for line in lines))  # drop a cut line
        done = {json.dumps(line.get("sweep_cell"), sort_keys=True) for line in lines}
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("")
    todo = [c for c in grid if json.dumps(c.key(), sort_keys=True) not in done]
    total, count = len(grid), len(grid) - len(todo)
    rows = []
    runs = (_ray_cells(todo, workers, ray_address) if backend == "ray" else
            ((c, _run_here(c, workers)) for c in todo))
    for cell, row in runs:
        with open(out, "a") as fh:
            fh.write(json.dumps(_line(cell, row)) + "\n")
            fh.flush()
        rows.append(row)
        count += 1
        if on_cell is not None:
            on_cell(cell, row, count, total)
    return rows


def _ray_task(env: dict, cell: Cell | TrainCell, backend: str, cwd: str):
    """One cell in a Ray worker: the driver's ``DGSHIELD_*`` variables, this worker's process,
    a training's folder relative to the driver's working directory ``cwd``."""
    from dataclasses import replace

    from .ray_runner import _ENV_PREFIX

    for name in [k for k in os.environ if k.startswith(_ENV_PREFIX) and k not in env]:
        del os.environ[name]
    os.environ.update(env)
    if isinstance(cell, TrainCell):
        return run_train_cell(cell, backend=backend, cwd=cwd)
    return replace(run_cell(cell), backend=backend)


def _ray_cells(todo: list[Cell], workers: int, address: str | None) -> Iterator:
    """``(cell, result)`` of each cell run as a Ray task (of one CPU; a training's of its
    ``threads``), in the order they finish."""
    if not todo:
        return
    from .ray_runner import _ENV_PREFIX, _connect, require_ray

    ray = require_ray()
    backend = _connect(ray, address, workers)
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    env = {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIX)}
    cwd = os.getcwd()
    pending = {task.options(num_cpus=getattr(cell, "threads", 1)).remote(env, cell, backend, cwd):
               cell for cell in todo}
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            yield pending.pop(ref), ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref)

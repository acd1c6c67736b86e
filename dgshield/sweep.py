"""Sweeps: a grid of scenarios x egos x shields x shield overrides x opponents x seeds.

A sweep is described by a TOML file with one ``[sweep]`` table::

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

Every name is checked before anything runs (``SweepError`` names the bad key and value). A cell
is one (scenario, ego, shield, overrides, opponent, seed); it runs through
``dgshield.evaluation.compare`` exactly as ``dgshield compare`` would run that one pair, so its
row is the row ``compare`` gives. An unshielded ego (shield ``"none"``) runs once per cell, not
once per override table.

The results file is JSONL: one line per finished cell, appended as it finishes, holding the row
(``ComparisonRow.as_dict()``) and under ``"sweep_cell"`` the cell's configuration. Resuming reads
the file (a last line cut short by a kill is dropped) and runs only the cells whose configuration
no line holds. With ``backend="ray"`` each cell is one Ray task (``dgshield.ray_runner`` connects
or starts the instance) and lines are appended in the order the cells finish; locally the cells
run one after another, each over ``workers`` processes.

Training seeds (``dgshield train`` per seed) are not part of a sweep: a ``[train]`` table is
refused.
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

__all__ = ["SweepConfig", "SweepError", "Cell", "load_config", "parse_config", "cells",
           "run_sweep", "read_results", "OVERRIDE_KEYS"]

SWEEP_KEYS = frozenset({"scenarios", "egos", "shields", "overrides", "opponents", "seeds",
                        "trials", "distribution", "time_limit"})
REQUIRED_KEYS = ("scenarios", "egos", "opponents", "seeds", "trials")
# override key -> allowed values (a tuple) or type
OVERRIDE_KEYS = {"mode": ("switch", "blend"), "monitor": ("value", "rollout"), "margin": float,
                 "horizon": int, "adversaries": ("source", "source+bound"),
                 "terminal_margin": float, "recovery": bool}


class SweepError(ValueError):
    """A sweep configuration that cannot run (the message names the key and the value)."""


@dataclass(frozen=True)
class SweepConfig:
    """A checked sweep (see the module docstring for each field)."""

    scenarios: tuple[str, ...]
    egos: tuple[str, ...]
    opponents: tuple[str, ...]
    seeds: tuple[int, ...]
    trials: int
    shields: tuple[str, ...] = ("none",)
    overrides: tuple[dict, ...] = field(default_factory=tuple)
    distribution: str | None = None
    time_limit: float | None = None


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


def _list(table: dict, key: str, kind: type, where: str) -> tuple:
    value = table[key]
    if not isinstance(value, list) or not value:
        raise SweepError(f"{where}: sweep.{key}: expected a non-empty list, got {value!r}")
    for item in value:
        if not isinstance(item, kind) or isinstance(item, bool):
            raise SweepError(f"{where}: sweep.{key}: expected {kind.__name__} items, got "
                             f"{item!r}")
    if len(set(value)) != len(value):
        raise SweepError(f"{where}: sweep.{key}: expected distinct items, got {value!r}")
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
                       time_limit=_time_limit(table, where))


def _sweep_table(data: dict, where: str) -> dict:
    """The ``[sweep]`` table, with no unknown tables or keys and every required key."""
    for key in data:
        if key == "train":
            raise SweepError(f"{where}: [train]: training seeds are not part of a sweep; run "
                             f"dgshield train --seed N --out DIR once per seed")
        if key != "sweep":
            raise SweepError(f"{where}: unknown table or key {key!r}; expected [sweep]")
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise SweepError(f"{where}: expected a [sweep] table, got none")
    for key in table:
        if key not in SWEEP_KEYS:
            raise SweepError(f"{where}: sweep.{key}: unknown key; expected some of "
                             f"{sorted(SWEEP_KEYS)}")
    for key in REQUIRED_KEYS:
        if key not in table:
            raise SweepError(f"{where}: sweep.{key}: required, got no such key")
    return table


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


def read_results(path) -> list[dict]:
    """The lines of a results file (a last line cut short by a kill is left out)."""
    lines = []
    for text in Path(path).read_text().splitlines():
        try:
            lines.append(json.loads(text))
        except json.JSONDecodeError:
            break
    return lines


def _line(cell: Cell, row: ComparisonRow) -> dict:
    return {**row.as_dict(), "sweep_cell": cell.key()}


def run_sweep(config: SweepConfig, out, *, resume: bool = False, workers: int = 1,
              backend: str = "local", ray_address: str | None = None,
              on_cell: Callable[[Cell, ComparisonRow, int, int], None] | None = None
              ) -> list[ComparisonRow]:
    """Run the cells of ``config`` that ``out`` (a JSONL results file) does not hold yet
    (without ``resume``: all of them, over any old file), appending each cell's line as it
    finishes; ``on_cell(cell, row, done, total)`` after each. Returns the new rows."""
    from .evaluation import _check_backend

    if int(workers) < 1:
        raise SweepError(f"workers: expected >= 1, got {workers}")
    _check_backend(backend, ray_address)
    out = Path(out)
    grid = cells(config)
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
            ((c, run_cell(c, workers=workers)) for c in todo))
    for cell, row in runs:
        with open(out, "a") as fh:
            fh.write(json.dumps(_line(cell, row)) + "\n")
            fh.flush()
        rows.append(row)
        count += 1
        if on_cell is not None:
            on_cell(cell, row, count, total)
    return rows


def _ray_task(env: dict, cell: Cell, backend: str) -> ComparisonRow:
    """One cell in a Ray worker: the driver's ``DGSHIELD_*`` variables, this worker's process."""
    from dataclasses import replace

    from .ray_runner import _ENV_PREFIX

    for name in [k for k in os.environ if k.startswith(_ENV_PREFIX) and k not in env]:
        del os.environ[name]
    os.environ.update(env)
    return replace(run_cell(cell), backend=backend)


def _ray_cells(todo: list[Cell], workers: int, address: str | None) -> Iterator:
    """``(cell, row)`` of each cell run as a Ray task of one CPU, in the order they finish."""
    if not todo:
        return
    from .ray_runner import _ENV_PREFIX, _connect, require_ray

    ray = require_ray()
    backend = _connect(ray, address, workers)
    task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    env = {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIX)}
    pending = {task.remote(env, cell, backend): cell for cell in todo}
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            yield pending.pop(ref), ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref)

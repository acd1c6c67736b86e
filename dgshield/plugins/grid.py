"""Exact crossing-5d grid values: Table 1 egos, grid adversaries and shield value sources."""

from __future__ import annotations

import functools

from games.scenario import Scenario
from planners import LaneKeeper

from ..registry import (
    DEFAULT_RECOVERY,
    ValueSource,
    recovering_ego_factory,
    register_ego,
    register_for_scenarios,
    register_opponent,
    shield_config_from_record,
)

# --- crossing-5d exact grid values (learned_values.grid_*); they read the cached solution that
# `dgshield solve-grid` writes, and fail with a ValueError on scenarios without one.
_GRID_VALUE_SETS: dict = {}


def _grid_value_set(scenario: Scenario, solution=None):
    import json

    from learned_values.grid.io import scenario_fingerprint
    from learned_values.grid.policies import ValueSet
    from learned_values.grid.solve import load_or_solve

    if scenario.name != "crossing-5d":
        raise ValueError(f"grid policies: expected crossing-5d (the only scenario with a grid "
                         f"solution), got {scenario.name!r}")
    key = (json.dumps(scenario_fingerprint(scenario), sort_keys=True), str(solution))
    if key not in _GRID_VALUE_SETS:
        _GRID_VALUE_SETS[key] = ValueSet(load_or_solve(scenario, path=solution,
                                                       solve_if_missing=False))
    return _GRID_VALUE_SETS[key]


def _grid_ego(baseline: str):
    def factory(scenario, form="least-restrictive", margin=0.1, solution=None,
                outside="avoid", avoid_margin=None):
        from learned_values.grid.policies import DEFAULT_AVOID_MARGIN, GridEgoPolicy

        nominal = LaneKeeper() if form == "least-restrictive" else None
        return GridEgoPolicy(_grid_value_set(scenario, solution), baseline, form,
                             nominal=nominal, margin=margin, outside=outside,
                             avoid_margin=DEFAULT_AVOID_MARGIN if avoid_margin is None
                             else avoid_margin)
    return factory


UNMODELED_THRESHOLD = 0.05  # the unmodelled adversaries use every type with belief >= this


def grid_adversary(values, name: str, target: str = "map"):
    """The grid adversary ``name`` (``belief-adversary``, ``targeted-adversary``, each with an
    optional ``-unmodeled`` suffix) on the value set ``values``: the minimiser of the Deception
    Game value (belief) or of ``target``'s value (targeted), inside the modelled inferred bound
    (projected) or using every type with belief >= ``UNMODELED_THRESHOLD`` (not projected)."""
    from learned_values.grid.policies import GridAdversary

    base, _, suffix = name.partition("-adversary")
    if base not in ("belief", "targeted") or suffix not in ("", "-unmodeled"):
        raise ValueError(f"grid adversary: expected belief-adversary or targeted-adversary, "
                         f"optionally with -unmodeled, got {name!r}")
    modelled = suffix == ""
    return GridAdversary(values, "deception-game" if base == "belief" else target,
                         threshold=values.threshold if modelled else UNMODELED_THRESHOLD,
                         projected=modelled)


def _grid_adversary(name: str):
    def factory(scenario, target="map", solution=None):
        return grid_adversary(_grid_value_set(scenario, solution), name, target)
    return factory


# --- crossing-5d value sources for the shield: the exact grid values (grid_sources).
# Their calibrated shield configurations live next to the bundled checkpoints, one JSON file per
# scenario (``dgshield calibrate-shield --scenario crossing-5d`` writes it), keyed by value name
# and checked against the scenario's fingerprint.
def grid_shield_path(scenario: Scenario):
    from pathlib import Path

    import learned_values

    return Path(learned_values.__file__).resolve().parent / "data" / "grid" / (
        f"{scenario.name}-shield.json")


def read_grid_shield_records(scenario: Scenario) -> dict:
    """``{value name: {"config", "calibration"}}`` stored for ``scenario`` ({} when none);
    ValueError when the file was calibrated for other scenario parameters."""
    import json

    from learned_values.grid.io import scenario_fingerprint

    path = grid_shield_path(scenario)
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    want = json.loads(json.dumps(scenario_fingerprint(scenario)))
    if data.get("scenario_fingerprint") != want:
        raise ValueError(f"{path}: expected shield calibrations for the parameters of "
                         f"{scenario.name!r}, got a file calibrated for other parameters "
                         f"(re-run dgshield calibrate-shield --scenario {scenario.name})")
    return dict(data.get("values", {}))


def write_grid_shield_record(scenario: Scenario, value: str, record: dict):
    import json

    from learned_values.grid.io import scenario_fingerprint

    path = grid_shield_path(scenario)
    records = read_grid_shield_records(scenario)
    records[value] = record
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"scenario": scenario.name,
                               "scenario_fingerprint": scenario_fingerprint(scenario),
                               "values": records}, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return path


def uncalibrated_grid_config():
    """The shield of a grid value without a stored calibration: value monitor, switch, margin
    0.2 (the demo's configuration before calibration existed; docs/shield.md)."""
    from shield.core import ShieldConfig

    return ShieldConfig(mode="switch", monitor="value", margin=0.2)


def _solution_record(scenario: Scenario, solution) -> dict:
    """``{"path", "sha256"}`` of the grid solution file the values come from (cache or bundle)."""
    from learned_values.grid.solve import solution_file

    path = solution_file(scenario, path=solution)
    if path is None:
        return {"path": None, "sha256": None}
    stat = path.stat()
    return {"path": str(path), "sha256": _sha256(str(path), stat.st_mtime_ns, stat.st_size)}


@functools.lru_cache(maxsize=8)
def _sha256(path: str, mtime_ns: int, size: int) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _grid_value_source(baseline: str):
    def factory(scenario, solution=None):
        from .grid_sources import GridValueSource

        source = GridValueSource(_grid_value_set(scenario, solution), baseline)
        config, calibration = shield_config_from_record(
            read_grid_shield_records(scenario).get(baseline), uncalibrated_grid_config())
        origin = {"value_source": f"{scenario.name}/grid/{baseline}",
                  "artifacts": {f"{scenario.name}/grid": _solution_record(scenario, solution)},
                  "calibration": calibration}
        record = read_grid_shield_records(scenario).get(baseline) or {}
        recovery = record["recovery"] if "recovery" in record else (
            DEFAULT_RECOVERY if baseline == "deception-game" else None)
        return ValueSource(value_function=source, fallback=source, adversary=source,
                           shield_config=config, origin=origin, recovery=recovery)
    return factory


_BASELINES = (("map", "MAP type's belief-less value"),
              ("contingency", "contingency (plausible types now) value"),
              ("robust", "robust (all types) value"),
              ("deception-game", "Deception Game belief-space value"))
_ADVERSARIES = (
    ("belief-adversary", "minimiser of the Deception Game value in the 0.2 bound (modelled)"),
    ("belief-adversary-unmodeled", "the same using every type with belief >= 0.05 (unmodelled)"),
    ("targeted-adversary",
     "minimiser of a policy's own value (target=, default map) in the 0.2 bound"),
    ("targeted-adversary-unmodeled",
     "the targeted adversary using every type with belief >= 0.05"))


def register() -> None:
    """Register the crossing-5d grid policies, adversaries and value sources (plug-in entry)."""
    for baseline, text in _BASELINES:
        register_ego(f"grid-{baseline}", _grid_ego(baseline),
                     f"crossing-5d: lane keeper through a switch on the {text} (form= "
                     f"value-optimal for the argmax policy)")
    register_ego("grid-deception-game-recovering",
                 recovering_ego_factory("grid-deception-game", "grid-robust"),
                 "crossing-5d: grid Deception Game policy, the grid robust one while the "
                 "opponent acts outside the inferred bound")
    for name, text in _ADVERSARIES:
        register_opponent(name, _grid_adversary(name), f"crossing-5d: {text}")
    for baseline, _ in _BASELINES:
        register_for_scenarios("value source", baseline, ("crossing-5d",),
                               _grid_value_source(baseline),
                               f"crossing-5d: the exact grid {baseline} value, its optimal "
                               f"control and its minimising adversary")

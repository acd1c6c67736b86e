"""Exact crossing-5d grid values: Table 1 egos, grid adversaries and shield value sources."""

from __future__ import annotations

from games.scenario import Scenario
from planners import LaneKeeper

from ..registry import ValueSource, register_ego, register_for_scenarios, register_opponent

# --- crossing-5d exact grid values (learned_values.grid_*); they read the cached solution that
# `dgshield solve-grid` writes, and fail with a ValueError on scenarios without one.
_GRID_VALUE_SETS: dict = {}


def _grid_value_set(scenario: Scenario, solution=None):
    import json

    from learned_values.grid_policies import ValueSet
    from learned_values.grid_solve import load_or_solve
    from learned_values.io import scenario_fingerprint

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
        from learned_values.grid_policies import DEFAULT_AVOID_MARGIN, GridEgoPolicy

        nominal = LaneKeeper() if form == "least-restrictive" else None
        return GridEgoPolicy(_grid_value_set(scenario, solution), baseline, form,
                             nominal=nominal, margin=margin, outside=outside,
                             avoid_margin=DEFAULT_AVOID_MARGIN if avoid_margin is None
                             else avoid_margin)
    return factory


def _grid_adversary(targeted: bool, modelled: bool):
    def factory(scenario, target="map", solution=None):
        from learned_values.grid_policies import GridAdversary

        values = _grid_value_set(scenario, solution)
        return GridAdversary(values, target if targeted else "deception-game",
                             threshold=values.threshold if modelled else 0.05,
                             projected=modelled)
    return factory


for _baseline, _text in (("map", "MAP type's belief-less value"),
                         ("contingency", "contingency (plausible types now) value"),
                         ("robust", "robust (all types) value"),
                         ("deception-game", "Deception Game belief-space value")):
    register_ego(f"grid-{_baseline}", _grid_ego(_baseline),
                 f"crossing-5d: lane keeper through a switch on the {_text} (form= value-optimal "
                 f"for the argmax policy)")
register_opponent("belief-adversary", _grid_adversary(False, True),
                  "crossing-5d: minimiser of the Deception Game value in the 0.2 bound (modelled)")
register_opponent("belief-adversary-unmodeled", _grid_adversary(False, False),
                  "crossing-5d: the same using every type with belief >= 0.05 (unmodelled)")
register_opponent("targeted-adversary", _grid_adversary(True, True),
                  "crossing-5d: minimiser of a policy's own value (target=, default map) in the "
                  "0.2 bound")
register_opponent("targeted-adversary-unmodeled", _grid_adversary(True, False),
                  "crossing-5d: the targeted adversary using every type with belief >= 0.05")


# --- crossing-5d value sources for the shield: the exact grid values (shield.grid_sources).
def _grid_value_source(baseline: str):
    def factory(scenario, solution=None):
        from ..grid_sources import GridValueSource

        source = GridValueSource(_grid_value_set(scenario, solution), baseline)
        return ValueSource(value_function=source, fallback=source, adversary=source)
    return factory


for _baseline in ("map", "contingency", "robust", "deception-game"):
    register_for_scenarios("value source", _baseline, ("crossing-5d",),
                           _grid_value_source(_baseline),
                           f"crossing-5d: the exact grid {_baseline} value, its optimal control "
                           f"and its minimising adversary")

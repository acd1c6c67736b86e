"""Names on the command line -> ego policies and opponents.

Each entry is a factory ``factory(scenario, **options) -> policy``. Later parts of the library (the
MPC and iLQR planners, learned policies, learned adversaries) plug in with ``register_ego`` /
``register_opponent`` at import time of their module; the built-in names are below.

Ego policies implement ``games.simulate.EgoPolicy``; opponents ``games.simulate.Opponent``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from games.scenario import Scenario
from games.simulate import EgoPolicy, Opponent
from planners import LaneKeeper, NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman

__all__ = [
    "register_ego", "register_opponent", "make_ego", "make_opponent", "ego_names",
    "opponent_names", "describe", "ValueSource", "register_value_source", "make_value_source",
    "value_source_names", "make_shielded_ego",
]


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., object]
    description: str


_EGOS: dict[str, _Entry] = {}
_OPPONENTS: dict[str, _Entry] = {}
_VALUES: dict[str, _Entry] = {}


@dataclass(frozen=True)
class ValueSource:
    """What a shield needs from one value function: the value, its fallback policy and the
    imagined adversary (see ``shield.protocols``)."""

    value_function: object
    fallback: object
    adversary: object


def _register(table: dict[str, _Entry], kind: str, name: str, factory, description: str,
              replace: bool) -> None:
    if not name or any(c in name for c in ", +"):
        raise ValueError(f"{kind} name: expected a non-empty name without commas, spaces or "
                         f"'+', got {name!r}")
    if name in table and not replace:
        raise ValueError(f"{kind} {name!r} is registered already")
    table[name] = _Entry(factory, description)


def register_ego(name: str, factory: Callable[..., EgoPolicy], description: str, *,
                 replace: bool = False) -> None:
    _register(_EGOS, "ego", name, factory, description, replace)


def register_opponent(name: str, factory: Callable[..., Opponent], description: str, *,
                      replace: bool = False) -> None:
    _register(_OPPONENTS, "opponent", name, factory, description, replace)


def _make(table: dict[str, _Entry], kind: str, name: str, scenario: Scenario, options):
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}: expected one of {sorted(table)}")
    return table[name].factory(scenario, **options)


def register_value_source(name: str, factory: Callable[..., ValueSource], description: str, *,
                          replace: bool = False) -> None:
    """``factory(scenario) -> ValueSource``; raise ValueError for scenarios it does not cover."""
    _register(_VALUES, "value source", name, factory, description, replace)


def make_value_source(name: str, scenario: Scenario, **options) -> ValueSource:
    return _make(_VALUES, "value source", name, scenario, options)


def value_source_names() -> tuple[str, ...]:
    return tuple(_VALUES)


def make_ego(name: str, scenario: Scenario, **options) -> EgoPolicy:
    """An ego by name; ``"NOMINAL+VALUE"`` is NOMINAL shielded by the value source VALUE
    (options: ``shield_config``, a ``ShieldConfig``)."""
    if "+" in name:
        return make_shielded_ego(name, scenario, **options)
    return _make(_EGOS, "ego", name, scenario, options)


def make_shielded_ego(name: str, scenario: Scenario, *, shield_config=None, **options):
    from .core import Shield, ShieldConfig
    from .wrappers import ShieldedPolicy

    nominal_name, _, value_name = name.partition("+")
    if not nominal_name or not value_name:
        raise ValueError(f"expected a shielded ego name NOMINAL+VALUE, got {name!r}")
    nominal = _make(_EGOS, "ego", nominal_name, scenario, options)
    source = make_value_source(value_name, scenario)
    shield = Shield(scenario, fallback=source.fallback, value_function=source.value_function,
                    adversary=source.adversary,
                    config=shield_config if shield_config is not None else ShieldConfig())
    return ShieldedPolicy(nominal, shield)


def make_opponent(name: str, scenario: Scenario, **options) -> Opponent:
    return _make(_OPPONENTS, "opponent", name, scenario, options)


def ego_names() -> tuple[str, ...]:
    return tuple(_EGOS)


def opponent_names() -> tuple[str, ...]:
    return tuple(_OPPONENTS)


def describe() -> dict[str, dict[str, str]]:
    return {"ego": {k: v.description for k, v in _EGOS.items()},
            "opponent": {k: v.description for k, v in _OPPONENTS.items()},
            "value": {k: v.description for k, v in _VALUES.items()}}


register_ego("lane-keep", lambda scenario, **kw: LaneKeeper(**kw),
             "proportional lane keeping at the scenario's target speed")
register_opponent("noisily-rational", lambda scenario, **kw: NoisilyRationalHuman(**kw),
                  "LQR walk to a hidden goal with bounded noise, inside its hidden type's box")
register_opponent("random", lambda scenario, **kw: RandomInBound(**kw),
                  "uniform within the inferred control bound")
register_opponent("deceptive", lambda scenario, **kw: ScriptedDeceptiveHuman(**kw),
                  "heads for the ego, alternating type-typical actions (projected)")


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
    def factory(scenario, form="least-restrictive", margin=0.0, solution=None):
        from learned_values.grid_policies import GridEgoPolicy

        nominal = LaneKeeper() if form == "least-restrictive" else None
        return GridEgoPolicy(_grid_value_set(scenario, solution), baseline, form,
                             nominal=nominal, margin=margin)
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


# --- learned ISAACS policies on crossing-18d (learned_values.isaacs; bundled checkpoints). The
# factories dispatch on the scenario: crossing-18d uses the bundled checkpoints; a name registered
# before for other scenarios (e.g. the crossing-5d grid adversaries) keeps its factory there, and a
# new name raises a clear ValueError elsewhere.
_ISAACS_SCENARIOS = ("crossing-18d",)


def _isaacs_game(scenario: Scenario, game: str):
    from learned_values.isaacs.policies import bundled_path, load

    if scenario.name not in _ISAACS_SCENARIOS or not bundled_path(scenario.name, game).exists():
        raise ValueError(f"learned {game} policy: expected a scenario with a bundled ISAACS "
                         f"checkpoint ({', '.join(_ISAACS_SCENARIOS)}), got {scenario.name!r}")
    return load(f"{scenario.name}/{game}")


def _learned_ego(kind: str):
    def factory(scenario, **kw):
        from learned_values.isaacs.policies import ContingencyEgo, LearnedEgo

        if kind == "contingency":
            return ContingencyEgo(_isaacs_game(scenario, "deception"),
                                  _isaacs_game(scenario, "robust"), **kw)
        if kind == "robust":
            return LearnedEgo(_isaacs_game(scenario, "robust"), **kw)
        return LearnedEgo(_isaacs_game(scenario, "deception"),
                          belief="map" if kind == "map" else "true", **kw)
    return factory


def _learned_opponent(game: str, projected: bool):
    def factory(scenario, **kw):
        from learned_values.isaacs.policies import LearnedOpponent

        return LearnedOpponent(_isaacs_game(scenario, game), projected=projected, **kw)
    return factory


def _learned_value_source(scenario, **kw):
    dg = _isaacs_game(scenario, "deception")
    return ValueSource(value_function=dg, fallback=dg, adversary=dg)


def _register_dispatching(table: dict, register, name: str, factory, description: str) -> None:
    previous = table.get(name)

    def dispatch(scenario, **kw):
        if scenario.name in _ISAACS_SCENARIOS or previous is None:
            return factory(scenario, **kw)
        return previous.factory(scenario, **kw)

    text = description if previous is None else f"{previous.description}; {description}"
    register(name, dispatch, text, replace=True)


for _name, _kind, _text in (
        ("map", "map", "learned belief policy on the one-hot MAP belief"),
        ("contingency", "contingency", "learned belief policy on the pruned belief, else robust"),
        ("robust", "robust", "learned belief-less robust policy (full opponent box)"),
        ("deception-game", "deception-game", "learned Deception Game policy"),
):
    _register_dispatching(_EGOS, register_ego, _name, _learned_ego(_kind),
                          f"crossing-18d: {_text}")
for _name, _game, _proj, _text in (
        ("belief-adversary", "deception", True, "learned belief-space adversary, projected"),
        ("belief-adversary-unmodeled", "deception", False,
         "learned belief-space adversary, not projected (unmodelled)"),
        ("physical-adversary", "robust", True,
         "learned non-belief adversary on the physical state, projected"),
):
    _register_dispatching(_OPPONENTS, register_opponent, _name, _learned_opponent(_game, _proj),
                          f"crossing-18d: {_text}")
_register_dispatching(_VALUES, register_value_source, "deception-game", _learned_value_source,
                      "crossing-18d: the learned Deception Game critic, policy and adversary")


def _planner_ego(kind: str, options: dict):
    from planners import PlannerPolicy

    return PlannerPolicy(planner=kind, **options)


register_ego("mpc", lambda scenario, **kw: _planner_ego("mpc", kw),
             "CasADi MPC (fatrop, N = 20) tracking lane and speed, avoiding the MAP-predicted "
             "opponent")
register_ego("ilqr", lambda scenario, **kw: _planner_ego("ilqr", kw),
             "compiled iLQR (box-DDP + augmented Lagrangian, N = 20), same problem as mpc")


# --- crossing-5d value sources for the shield: the exact grid values (shield.grid_sources).
def _grid_value_source(baseline: str):
    def factory(scenario, solution=None):
        from .grid_sources import GridValueSource

        source = GridValueSource(_grid_value_set(scenario, solution), baseline)
        return ValueSource(value_function=source, fallback=source, adversary=source)
    return factory


def _register_for_scenario(table: dict, register, name: str, scenario_name: str, factory,
                           description: str) -> None:
    """Register ``factory`` for one scenario, keeping an earlier factory for the others."""
    previous = table.get(name)

    def dispatch(scenario, **kw):
        if scenario.name == scenario_name or previous is None:
            return factory(scenario, **kw)
        return previous.factory(scenario, **kw)

    text = description if previous is None else f"{previous.description}; {description}"
    register(name, dispatch, text, replace=True)


for _baseline in ("map", "contingency", "robust", "deception-game"):
    _register_for_scenario(_VALUES, register_value_source, _baseline, "crossing-5d",
                           _grid_value_source(_baseline),
                           f"crossing-5d: the exact grid {_baseline} value, its optimal control "
                           f"and its minimising adversary")

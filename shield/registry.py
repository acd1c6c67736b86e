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
    "value_source_names", "make_shielded_ego", "register_for_scenarios",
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


def register_for_scenarios(kind: str, name: str, scenarios: tuple[str, ...], factory,
                           description: str) -> None:
    """Register ``factory`` under ``name`` for ``scenarios``; an earlier factory of that name
    keeps serving every other scenario (so several sources can share a name)."""
    table = {"ego": _EGOS, "opponent": _OPPONENTS, "value source": _VALUES}[kind]
    previous = table.get(name)

    def dispatch(scenario, **kw):
        if scenario.name in scenarios or previous is None:
            return factory(scenario, **kw)
        return previous.factory(scenario, **kw)

    text = description if previous is None else f"{previous.description}; {description}"
    _register(table, kind, name, dispatch, text, replace=True)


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

# Plug-ins of the other packages (planners, exact grid values, learned ISAACS networks); each
# imports its heavy dependencies only when a factory is called. Order matters where names are
# shared: a later registration wraps the earlier one for its own scenarios.
from .plugins import grid as _grid  # noqa: E402,F401
from .plugins import learned as _learned  # noqa: E402,F401
from .plugins import planners as _planners  # noqa: E402,F401

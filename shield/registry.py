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
    "opponent_names", "describe",
]


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., object]
    description: str


_EGOS: dict[str, _Entry] = {}
_OPPONENTS: dict[str, _Entry] = {}


def _register(table: dict[str, _Entry], kind: str, name: str, factory, description: str,
              replace: bool) -> None:
    if not name or any(c in name for c in ", "):
        raise ValueError(f"{kind} name: expected a non-empty name without commas or spaces, "
                         f"got {name!r}")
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


def make_ego(name: str, scenario: Scenario, **options) -> EgoPolicy:
    return _make(_EGOS, "ego", name, scenario, options)


def make_opponent(name: str, scenario: Scenario, **options) -> Opponent:
    return _make(_OPPONENTS, "opponent", name, scenario, options)


def ego_names() -> tuple[str, ...]:
    return tuple(_EGOS)


def opponent_names() -> tuple[str, ...]:
    return tuple(_OPPONENTS)


def describe() -> dict[str, dict[str, str]]:
    return {"ego": {k: v.description for k, v in _EGOS.items()},
            "opponent": {k: v.description for k, v in _OPPONENTS.items()}}


register_ego("lane-keep", lambda scenario, **kw: LaneKeeper(**kw),
             "proportional lane keeping at the scenario's target speed")
register_opponent("noisily-rational", lambda scenario, **kw: NoisilyRationalHuman(**kw),
                  "LQR walk to a hidden goal with bounded noise, inside its hidden type's box")
register_opponent("random", lambda scenario, **kw: RandomInBound(**kw),
                  "uniform within the inferred control bound")
register_opponent("deceptive", lambda scenario, **kw: ScriptedDeceptiveHuman(**kw),
                  "heads for the ego, alternating type-typical actions (projected)")

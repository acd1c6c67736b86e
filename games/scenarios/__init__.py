"""Scenario registry: ``games.scenario(name, **options)`` builds a scenario by name."""

from __future__ import annotations

from collections.abc import Callable

from ..scenario import Scenario
from . import crossing5d, crossing18d, intersection

__all__ = ["scenario", "scenario_names", "describe_scenarios", "register_scenario"]

_REGISTRY: dict[str, Callable[..., Scenario]] = {
    "crossing-18d": crossing18d.make,
    "crossing-5d": crossing5d.make,
    "intersection-neural": intersection.make,
    "intersection-neural-free": intersection.free,
}


def register_scenario(name: str, factory: Callable[..., Scenario]) -> None:
    if name in _REGISTRY:
        raise ValueError(f"scenario {name!r} is registered already")
    _REGISTRY[name] = factory


def scenario_names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def scenario(name: str, **options) -> Scenario:
    """Build the scenario ``name`` (see ``scenario_names()``) with factory ``options``."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown scenario {name!r}: expected one of {sorted(_REGISTRY)}")
    return _REGISTRY[name](**options)


def describe_scenarios() -> list[tuple[str, str]]:
    return [(name, factory().description) for name, factory in _REGISTRY.items()]

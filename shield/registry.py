"""Names on the command line -> ego policies and opponents.

Each entry is a factory ``factory(scenario, **options) -> policy``. Later parts of the library (the
MPC and iLQR planners, learned policies, learned adversaries) plug in with ``register_ego`` /
``register_opponent`` at import time of their module; the built-in names are below.

Ego policies implement ``games.simulate.EgoPolicy``; opponents ``games.simulate.Opponent``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

from games.scenario import Scenario
from games.simulate import EgoPolicy, Opponent
from planners import LaneKeeper, NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman

__all__ = [
    "register_ego", "register_opponent", "make_ego", "make_opponent", "ego_names",
    "opponent_names", "describe", "ValueSource", "register_value_source", "make_value_source",
    "value_source_names", "make_shielded_ego", "make_shield", "describe_shield",
    "register_for_scenarios", "artifacts", "shield_config_from_record",
]


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., object]
    description: str
    # artifacts(scenario) -> {name: {"path", "sha256"}}: the trained files the factory loads
    artifacts: Callable[[Scenario], dict] | None = None


_EGOS: dict[str, _Entry] = {}
_OPPONENTS: dict[str, _Entry] = {}
_VALUES: dict[str, _Entry] = {}


@dataclass(frozen=True)
class ValueSource:
    """What a shield needs from one value function: the value, its fallback policy, the imagined
    adversary (see ``shield.protocols``), and the shield configuration that belongs to it.

    ``shield_config``: the configuration calibrated for this source (stored with its artefact,
    e.g. a checkpoint's metadata); None means the library's default ``ShieldConfig()``.
    ``origin``: JSON-ready facts about where the source and its configuration came from
    (artefact paths and hashes, the calibration record); result rows record it.
    """

    value_function: object
    fallback: object
    adversary: object
    shield_config: object = None
    origin: dict = field(default_factory=dict)

    def shield(self, scenario: Scenario, config=None, **overrides):
        """The shield of this source: its own configuration (or ``config``), with ``overrides``
        (``ShieldConfig`` fields) applied on top; the shield's ``describe()`` says which."""
        from .core import Shield, ShieldConfig

        base = config if config is not None else self.shield_config
        chosen = "explicit" if config is not None else (
            "value source" if self.shield_config is not None else "library default")
        cfg = dataclasses.replace(base if base is not None else ShieldConfig(), **overrides)
        origin = {**self.origin, "config_from": chosen,
                  "overrides": {k: _jsonable(v) for k, v in overrides.items()}}
        return Shield(scenario, fallback=self.fallback, value_function=self.value_function,
                      adversary=self.adversary, config=cfg, origin=origin)


def shield_config_from_record(record: dict | None, default) -> tuple[object, object]:
    """``(config, calibration)`` of a stored shield record (``{"config", "calibration"}``), or
    ``(default, "uncalibrated default ...")`` when there is none."""
    from .core import ShieldConfig

    if record is None:
        return default, "uncalibrated default (dgshield calibrate-shield writes one)"
    return ShieldConfig.from_dict(record["config"]), record.get("calibration", {})


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


def _register(table: dict[str, _Entry], kind: str, name: str, factory, description: str,
              replace: bool, artifacts=None) -> None:
    if not name or any(c in name for c in ", +"):
        raise ValueError(f"{kind} name: expected a non-empty name without commas, spaces or "
                         f"'+', got {name!r}")
    if name in table and not replace:
        raise ValueError(f"{kind} {name!r} is registered already")
    table[name] = _Entry(factory, description, artifacts)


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
                           description: str, *, artifacts=None) -> None:
    """Register ``factory`` under ``name`` for ``scenarios``; an earlier factory of that name
    keeps serving every other scenario (so several sources can share a name). ``artifacts``:
    optional ``artifacts(scenario) -> {name: {"path", "sha256"}}`` of the files it loads."""
    table = {"ego": _EGOS, "opponent": _OPPONENTS, "value source": _VALUES}[kind]
    previous = table.get(name)

    def ours(scenario):
        return scenario.name in scenarios or previous is None

    def dispatch(scenario, **kw):
        if ours(scenario):
            return factory(scenario, **kw)
        return previous.factory(scenario, **kw)

    def dispatch_artifacts(scenario):
        entry_artifacts = artifacts if ours(scenario) else previous.artifacts
        return {} if entry_artifacts is None else entry_artifacts(scenario)

    text = description if previous is None else f"{previous.description}; {description}"
    _register(table, kind, name, dispatch, text, replace=True, artifacts=dispatch_artifacts)


def artifacts(kind: str, name: str, scenario: Scenario) -> dict:
    """The trained files (``{name: {"path", "sha256"}}``) that the ego, opponent or value source
    ``name`` loads on ``scenario``; a shielded ego name includes its value source's."""
    if kind == "ego" and "+" in name:
        nominal, value = _split_shielded(name)
        return {**artifacts("ego", nominal, scenario), **artifacts("value source", value, scenario)}
    table = {"ego": _EGOS, "opponent": _OPPONENTS, "value source": _VALUES}[kind]
    entry = table.get(name)
    if entry is None or entry.artifacts is None:
        return {}
    try:
        return entry.artifacts(scenario)
    except ValueError:  # a name that does not serve this scenario loads nothing here
        return {}


def make_ego(name: str, scenario: Scenario, **options) -> EgoPolicy:
    """An ego by name; ``"NOMINAL+VALUE"`` is NOMINAL shielded by the value source VALUE with
    the source's own shield configuration (options: ``shield_config``, a whole ``ShieldConfig``
    instead of it; ``shield_overrides``, a dict of ``ShieldConfig`` fields set on top)."""
    if "+" in name:
        return make_shielded_ego(name, scenario, **options)
    return _make(_EGOS, "ego", name, scenario, options)


def _split_shielded(name: str) -> tuple[str, str]:
    nominal_name, _, value_name = name.partition("+")
    if not nominal_name or not value_name or "+" in value_name:
        raise ValueError(f"expected a shielded ego name NOMINAL+VALUE, got {name!r}")
    return nominal_name, value_name


def make_shield(value_name: str, scenario: Scenario, *, shield_config=None,
                shield_overrides: dict | None = None):
    """The shield of the value source ``value_name`` on ``scenario``: the source's calibrated
    configuration unless ``shield_config`` replaces it, with ``shield_overrides`` on top. Wrap
    any controller with it (``ShieldedPolicy``, ``shielded``, ``ShieldWrapper``)."""
    source = make_value_source(value_name, scenario)
    return source.shield(scenario, shield_config, **(shield_overrides or {}))


def make_shielded_ego(name: str, scenario: Scenario, *, shield_config=None,
                      shield_overrides: dict | None = None, **options):
    from .wrappers import ShieldedPolicy

    nominal_name, value_name = _split_shielded(name)
    nominal = _make(_EGOS, "ego", nominal_name, scenario, options)
    shield = make_shield(value_name, scenario, shield_config=shield_config,
                         shield_overrides=shield_overrides)
    return ShieldedPolicy(nominal, shield)


def describe_shield(name: str, scenario: Scenario, *, shield_config=None,
                    shield_overrides: dict | None = None) -> dict | None:
    """What ``make_ego(name, ...)`` would shield with (``Shield.describe()``), without building
    the nominal; None for an unshielded name."""
    if "+" not in name:
        return None
    _, value_name = _split_shielded(name)
    return make_shield(value_name, scenario, shield_config=shield_config,
                       shield_overrides=shield_overrides).describe()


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

"""Names on the command line -> ego policies, opponents and value sources.

Each entry is a factory ``factory(scenario, **options) -> policy``. Ego policies implement
``games.simulate.EgoPolicy``; opponents ``games.simulate.Opponent``; value sources return a
``ValueSource``.

Plug-ins. A plug-in is a module with a function ``register()`` that calls ``register_ego``,
``register_opponent``, ``register_value_source`` or ``register_for_scenarios``. The tables are
filled on first use, in this order: the built-in plug-ins (``BUILTIN_PLUGINS``: the lane keeper
and scripted humans, the exact crossing-5d grid values, the learned crossing-18d networks, the
planners, the value-constrained MPC, intersection-neural's untrained egos and opponents, its
learned mode networks), then
every entry point of the group ``dgshield.plugins`` (a module with ``register()``
or a callable), then whatever ``load_plugin(name)`` (the CLI's ``--plugin NAME``) loads. Order
matters only where names are shared: ``register_for_scenarios`` wraps an earlier factory of the
same name for its own scenarios. Importing this module registers nothing; each plug-in imports
its heavy dependencies only when one of its factories is called.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from games.scenario import Scenario
from games.simulate import EgoPolicy, Opponent

__all__ = [
    "register_ego", "register_opponent", "make_ego", "make_opponent", "ego_names",
    "opponent_names", "describe", "ValueSource", "register_value_source", "make_value_source",
    "value_source_names", "make_shielded_ego", "make_shield", "describe_shield",
    "register_for_scenarios", "register_ego_shield", "artifacts", "shield_config_from_record",
    "load_plugin", "plugins",
    "BUILTIN_PLUGINS", "ENTRY_POINT_GROUP",
]


BUILTIN_PLUGINS = ("dgshield.plugins.builtin", "dgshield.plugins.grid",
                   "dgshield.plugins.learned", "dgshield.plugins.planners",
                   "dgshield.plugins.value_constrained", "dgshield.plugins.intersection",
                   "dgshield.plugins.learned_intersection")
ENTRY_POINT_GROUP = "dgshield.plugins"


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., object]
    description: str
    # artifacts(scenario) -> {name: {"path", "sha256"}}: the trained files the factory loads
    artifacts: Callable[[Scenario], dict] | None = None


_EGOS: dict[str, _Entry] = {}
_OPPONENTS: dict[str, _Entry] = {}
_VALUES: dict[str, _Entry] = {}
_PLUGINS: list[str] = []  # loaded plug-ins, in order
_state = {"builtins": "unloaded"}


def _ensure_plugins() -> None:
    """Load the built-in plug-ins and the entry points once (see the module docstring)."""
    if _state["builtins"] != "unloaded":
        return
    _state["builtins"] = "loading"
    try:
        for name in BUILTIN_PLUGINS:
            _load(name)
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            _call_register(ep.load(), f"entry point {ep.name!r} ({ep.value})")
            _PLUGINS.append(f"entry point {ep.name}")
    finally:
        _state["builtins"] = "loaded"


def _call_register(obj, what: str) -> None:
    register = obj if callable(obj) and not hasattr(obj, "register") else getattr(
        obj, "register", None)
    if not callable(register):
        raise ValueError(f"plug-in {what}: expected a module with a register() function or a "
                         f"callable, got {type(obj).__name__}")
    register()


def _load(name: str) -> None:
    import importlib

    if name in _PLUGINS:
        return
    try:
        module = importlib.import_module(name)
    except ImportError as exc:
        raise ValueError(f"plug-in {name!r}: cannot import it ({exc})") from exc
    _call_register(module, repr(name))
    _PLUGINS.append(name)


def load_plugin(name: str) -> None:
    """Import the module ``name`` and call its ``register()`` (after the built-in plug-ins; a
    module already loaded is not loaded twice)."""
    _ensure_plugins()
    _load(name)


def plugins() -> tuple[str, ...]:
    """The plug-ins loaded so far, in order."""
    _ensure_plugins()
    return tuple(_PLUGINS)


# the reaction to a violated inference hypothesis of the belief-space sources (when their artefact
# stores none): the robust source's shield takes a row over until the episode ends
# (shield.recovery). Chosen on calibration seed 1 among hold 20 / until the end / until the end
# with a stricter robust shield / the robust fallback alone (docs/recovery.md)
DEFAULT_RECOVERY = {"source": "robust", "hold_steps": None, "clear_steps": 10}


@dataclass(frozen=True)
class ValueSource:
    """What a shield needs from one value function: the value, its fallback policy, the imagined
    adversary (see ``shield.protocols``), and the shield configuration that belongs to it.

    ``shield_config``: the configuration calibrated for this source (stored with its artefact,
    e.g. a checkpoint's metadata); None means the library's default ``ShieldConfig()``.
    ``origin``: JSON-ready facts about where the source and its configuration came from
    (artefact paths and hashes, the calibration record); result rows record it.
    ``recovery``: the reaction to a violated inference hypothesis (``shield.recovery``):
    ``{"source": NAME, **RecoveryConfig fields}``, the value source whose shield takes a row over
    while the opponent acts outside the inferred bound (``"overrides"``: optional ``ShieldConfig``
    fields of that shield; ``"calibration"``: how it was chosen, for records); None: no
    violation monitor.
    """

    value_function: object
    fallback: object
    adversary: object
    shield_config: object = None
    origin: dict = field(default_factory=dict)
    recovery: dict | None = None

    def shield(self, scenario: Scenario, config=None, **overrides):
        """The shield of this source: its own configuration (or ``config``), with ``overrides``
        (``ShieldConfig`` fields) applied on top; the shield's ``describe()`` says which.

        The override ``recovery`` switches the violation monitor: False (off), True (the
        source's), or a dict of ``RecoveryConfig`` fields and/or ``source`` set on top of the
        source's. With a recovery the result is a ``shield.recovery.RecoveringShield``."""
        from shield.core import Shield, ShieldConfig

        recovery = overrides.pop("recovery", None)
        base = config if config is not None else self.shield_config
        chosen = "explicit" if config is not None else (
            "value source" if self.shield_config is not None else "library default")
        cfg = dataclasses.replace(base if base is not None else ShieldConfig(), **overrides)
        recorded = {k: _jsonable(v) for k, v in overrides.items()}
        if recovery is not None:
            recorded["recovery"] = recovery
        origin = {**self.origin, "config_from": chosen, "overrides": recorded}
        primary = Shield(scenario, fallback=self.fallback, value_function=self.value_function,
                         adversary=self.adversary, config=cfg, origin=origin)
        spec = self._recovery_spec(recovery)
        if spec is None:
            return primary
        from shield.recovery import RecoveringShield, RecoveryConfig

        spec = dict(spec)
        name = spec.pop("source")
        robust_overrides = dict(spec.pop("overrides", None) or {})
        chosen_by = spec.pop("calibration", "library default (dgshield.registry.DEFAULT_RECOVERY)")
        robust = make_value_source(name, scenario).shield(scenario, **robust_overrides)
        return RecoveringShield(primary, robust, RecoveryConfig.from_dict(spec),
                                origin={"source": name, "overrides": robust_overrides,
                                        "calibration": chosen_by})

    def _recovery_spec(self, recovery) -> dict | None:
        if recovery is None or recovery is True:
            if recovery is True and self.recovery is None:
                raise ValueError("recovery: this value source has no recovery source; give "
                                 "one, e.g. {'source': 'robust'}")
            return self.recovery
        if recovery is False:
            return None
        if not isinstance(recovery, dict):
            raise ValueError(f"recovery: expected True, False or a dict, got {recovery!r}")
        spec = {**(self.recovery or {}), **recovery}
        if "source" not in spec:
            raise ValueError("recovery: expected a 'source' (the value source of the robust "
                             "shield)")
        return spec


def shield_config_from_record(record: dict | None, default) -> tuple[object, object]:
    """``(config, calibration)`` of a stored shield record (``{"config", "calibration"}``), or
    ``(default, "uncalibrated default ...")`` when there is none."""
    from shield.core import ShieldConfig

    if record is None:
        return default, "uncalibrated default (dgshield calibrate-shield writes one)"
    return ShieldConfig.from_dict(record["config"]), record.get("calibration", {})


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


def _register(table: dict[str, _Entry], kind: str, name: str, factory, description: str,
              replace: bool, artifacts=None) -> None:
    _ensure_plugins()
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
    _ensure_plugins()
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
    _ensure_plugins()
    return tuple(_VALUES)


def register_for_scenarios(kind: str, name: str, scenarios: tuple[str, ...], factory,
                           description: str, *, artifacts=None) -> None:
    """Register ``factory`` under ``name`` for ``scenarios``; an earlier factory of that name
    keeps serving every other scenario (so several sources can share a name). ``artifacts``:
    optional ``artifacts(scenario) -> {name: {"path", "sha256"}}`` of the files it loads."""
    _ensure_plugins()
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
    if kind == "opponent" and name.startswith(BEST_RESPONSE_PREFIX):
        from learned_values.isaacs.checkpoint import content_hash

        path = _best_response_path(name)
        if not Path(path).is_file():
            raise FileNotFoundError(f"opponent {name!r}: expected a best-response file at "
                                    f"{path}, got no such file")
        return {name: {"path": path, "sha256": content_hash(path)}}
    _ensure_plugins()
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
    from shield.wrappers import ShieldedPolicy

    nominal_name, value_name = _split_shielded(name)
    nominal = _make(_EGOS, "ego", nominal_name, scenario, options)
    shield = make_shield(value_name, scenario, shield_config=shield_config,
                         shield_overrides=shield_overrides)
    return ShieldedPolicy(nominal, shield)


_SHIELDED_EGOS: dict[str, str] = {}  # ego name -> the value source whose shield it carries


def register_ego_shield(name: str, value_name: str) -> None:
    """Declare that the ego ``name`` (one without '+') carries the shield of the value source
    ``value_name`` (``make_shield``), so that ``describe_shield`` records it without building
    the ego (e.g. ``mpc-vc``)."""
    _SHIELDED_EGOS[name] = value_name


def describe_shield(name: str, scenario: Scenario, *, shield_config=None,
                    shield_overrides: dict | None = None) -> dict | None:
    """What ``make_ego(name, ...)`` would shield with (``Shield.describe()``), without building
    the nominal; None for an unshielded name."""
    if "+" not in name and name not in _SHIELDED_EGOS:
        return None
    value_name = _SHIELDED_EGOS[name] if "+" not in name else _split_shielded(name)[1]
    return make_shield(value_name, scenario, shield_config=shield_config,
                       shield_overrides=shield_overrides).describe()


def default_recovery_config():
    """``DEFAULT_RECOVERY`` as a ``shield.recovery.RecoveryConfig`` (without its source name)."""
    from shield.recovery import RecoveryConfig

    return RecoveryConfig(**{k: v for k, v in DEFAULT_RECOVERY.items() if k != "source"})


def recovering_ego_factory(primary: str, robust: str):
    """A factory of ``shield.recovery.RecoveringPolicy``: the ego ``primary`` (options go to it),
    and ``robust`` on the trials whose opponent recently left the inferred bound
    (``DEFAULT_RECOVERY``'s hold and clear steps)."""
    def factory(scenario, **options):
        from shield.recovery import RecoveringPolicy

        return RecoveringPolicy(make_ego(primary, scenario, **options),
                                make_ego(robust, scenario), default_recovery_config())
    return factory


BEST_RESPONSE_PREFIX = "best-response:"  # + the path of a `dgshield exploit --out` adversary


def make_opponent(name: str, scenario: Scenario, **options) -> Opponent:
    """An opponent by registered name, or ``best-response:PATH``: a best response kept by
    ``dgshield exploit --out`` (``learned_values.isaacs.best_response.load_best_response``,
    which checks the file's scenario and observation layout), projected as it was trained."""
    if name.startswith(BEST_RESPONSE_PREFIX):
        if options:
            raise ValueError(f"opponent {name!r}: a best response takes no options, got "
                             f"{sorted(options)}")
        from learned_values.isaacs.best_response import load_best_response

        return load_best_response(_best_response_path(name), scenario)
    return _make(_OPPONENTS, "opponent", name, scenario, options)


def _best_response_path(name: str) -> str:
    path = name[len(BEST_RESPONSE_PREFIX):]
    if not path:
        raise ValueError(f"opponent {name!r}: expected best-response:PATH with the path of a "
                         f"`dgshield exploit --out` adversary (.safetensors), got no path")
    return path


def ego_names() -> tuple[str, ...]:
    _ensure_plugins()
    return tuple(_EGOS)


def opponent_names() -> tuple[str, ...]:
    _ensure_plugins()
    return tuple(_OPPONENTS)


def describe() -> dict[str, dict[str, str]]:
    _ensure_plugins()
    return {"ego": {k: v.description for k, v in _EGOS.items()},
            "opponent": {k: v.description for k, v in _OPPONENTS.items()},
            "value": {k: v.description for k, v in _VALUES.items()}}

"""Defending the inference hypothesis: a violation monitor and a recovery to a robust shield.

The Deception Game's certificate holds while the opponent acts inside the inferred bound
(paper, Proposition 1). ``ViolationTracker`` tests every observed opponent action against the
bound of the belief the step was predicted under (``games.violation``: per row, and per
hypothesis family for attribution) and keeps, per row, whether the robot is *recovering*:

* a row enters recovery at the step after an out-of-bound action (the earliest a controller can
  react: the action is observed once the step has been taken);
* it leaves recovery once it has spent ``hold_steps`` steps in it *and* the last ``clear_steps``
  observed actions all lay inside the bound (the belief explains the opponent again);
  ``hold_steps=None`` never leaves before ``reset`` (the episode's end): an opponent that broke
  the hypothesis once is not trusted again;
* an observed action that is not finite (a broken tracker) counts as a violation.

``RecoveringShield(primary, robust)`` decides rows that are not recovering with ``primary`` (e.g.
the Deception Game shield) and recovering rows with ``robust`` (a shield whose value, fallback
and imagined adversary assume the opponent's whole control box: the grid's ``robust`` variant,
the learned robust checkpoint). ``RecoveringPolicy(primary, robust)`` does the same for plain ego
policies (e.g. the learned Deception Game ego). Both learn the observed opponent actions through
``observe(z, u_o, active)``, which ``games.simulate`` calls after every step; the Gymnasium
wrapper calls it with ``info["opponent_action"]``. Decisions report ``recovering`` and
``violation`` per row (``ShieldDecision``), and the simulator records the first recovering step
of each trial (``SimulationResult.first_recovery_step``: detection delay = that minus the first
violation step, 1 when the reaction is immediate).

The tracker never touches the belief: re-opening the belief (mixing it toward the prior) would
change the learning dynamics the values were computed for, and is not offered.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from games.hypotheses import HypothesisSpace
from games.joint import JointState
from games.simulate import ControlDecision
from games.violation import VIOLATION_TOL, family_violations

from .core import Shield, ShieldDecision

__all__ = ["RecoveryConfig", "ViolationTracker", "RecoveringShield", "RecoveringPolicy"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecoveryConfig:
    """hold_steps: the least number of steps a row stays in recovery once it entered (None: until
    the episode ends); clear_steps: consecutive in-bound observed actions needed before it leaves;
    tol: an action within this distance of the bound (every axis) counts as inside."""

    hold_steps: int | None = None
    clear_steps: int = 10
    tol: float = VIOLATION_TOL

    def __post_init__(self):
        for name in ("hold_steps", "clear_steps"):
            value = getattr(self, name)
            if name == "hold_steps" and value is None:
                continue
            if (isinstance(value, bool) or not isinstance(value, (int, np.integer))
                    or value < 0):
                raise ValueError(f"{name}: expected an integer >= 0, got {value!r}")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol: expected a finite number >= 0, got {self.tol!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data) -> RecoveryConfig:
        if not isinstance(data, dict):
            raise ValueError(f"recovery configuration: expected a mapping, got "
                             f"{type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"recovery configuration: unknown keys {unknown}; expected some of "
                             f"{sorted(names)}")
        return cls(**data)


class ViolationTracker:
    """Per-row violation monitor and recovery state (see the module docstring)."""

    def __init__(self, space: HypothesisSpace, config: RecoveryConfig | None = None):
        self.space = space
        self.config = config if config is not None else RecoveryConfig()
        self.reset(0)

    def reset(self, num_rows: int | None = None) -> None:
        n = 0 if num_rows is None else int(num_rows)
        self.recovering = np.zeros(n, dtype=bool)
        self.violation = np.zeros(n, dtype=bool)  # the last observed action was out of bound
        self.families = np.zeros((n, len(self.space.families)), dtype=bool)
        self.violations = np.zeros(n, dtype=np.int64)  # count since reset
        self._held = np.zeros(n, dtype=np.int64)
        self._clean = np.zeros(n, dtype=np.int64)

    def reset_rows(self, rows) -> None:
        for a in (self.recovering, self.violation, self.families, self.violations, self._held,
                  self._clean):
            a[rows] = 0

    def ensure(self, n: int) -> None:
        if self.recovering.shape != (n,):
            self.reset(n)

    def update(self, physical, belief, action, active=None) -> np.ndarray:
        """Observe the opponent actions ``(N, m_o)`` applied from ``(physical, belief)``; rows
        with ``active`` False (finished trials) are left as they are. Returns the violations."""
        physical = np.atleast_2d(np.asarray(physical, dtype=np.float64))
        belief = np.atleast_2d(np.asarray(belief, dtype=np.float64))
        action = np.atleast_2d(np.asarray(action, dtype=np.float64))
        n = physical.shape[0]
        if belief.shape[0] != n or action.shape != (n, self.space.control_dim):
            raise ValueError(f"observe: expected {n} states, beliefs and opponent actions of "
                             f"size {self.space.control_dim}, got {physical.shape}, "
                             f"{belief.shape}, {action.shape}")
        self.ensure(n)
        live = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        finite = (np.all(np.isfinite(action), axis=1) & np.all(np.isfinite(physical), axis=1)
                  & np.all(np.isfinite(belief), axis=1))
        # the joint test (the bound itself) decides; families say which hypothesis broke (only
        # computed for the rows that broke it)
        violated = ~finite
        if finite.any():
            bound = self.space.inferred_bound(physical[finite], belief[finite])
            violated[finite] = ~np.asarray(bound.contains(action[finite], self.config.tol),
                                           dtype=bool)
        families = np.zeros((n, len(self.space.families)), dtype=bool)
        families[~finite] = True
        broke = violated & finite
        if broke.any():
            families[broke] = family_violations(self.space, physical[broke], belief[broke],
                                                action[broke], self.config.tol)
        violated &= live
        self.violation = np.where(live, violated, self.violation)
        self.families = np.where(live[:, None], families & violated[:, None], self.families)
        self.violations += violated
        entering = violated & ~self.recovering
        self._held = np.where(entering, 0, self._held + (self.recovering & live))
        self._clean = np.where(violated, 0, self._clean + live)
        self.recovering |= violated
        if self.config.hold_steps is not None:
            release = (self.recovering & ~violated & live
                       & (self._held >= self.config.hold_steps)
                       & (self._clean >= self.config.clear_steps))
            self.recovering &= ~release
        return violated


def _merge(primary: ShieldDecision, robust: ShieldDecision, rows: np.ndarray) -> tuple:
    pick = lambda a, b: np.where(rows.reshape(rows.shape + (1,) * (np.ndim(a) - 1)), b, a)  # noqa: E731
    return (pick(primary.control, robust.control), pick(primary.intervened, robust.intervened),
            pick(primary.reason, robust.reason), pick(primary.nominal_value, robust.nominal_value))


class RecoveringShield:
    """A shield that switches each row to ``robust`` while the opponent breaks the inference
    hypothesis (module docstring). Same interface as ``Shield`` plus ``observe``."""

    def __init__(self, primary: Shield, robust: Shield, config: RecoveryConfig | None = None,
                 origin: dict | None = None):
        if primary.scenario.name != robust.scenario.name:
            raise ValueError(f"RecoveringShield: expected two shields of one scenario, got "
                             f"{primary.scenario.name!r} and {robust.scenario.name!r}")
        self.primary, self.robust = primary, robust
        self.scenario = primary.scenario
        self.config = primary.config
        self.recovery = config if config is not None else RecoveryConfig()
        self.tracker = ViolationTracker(self.scenario.hypotheses, self.recovery)
        self.origin = dict(origin or {})
        self._last: JointState | None = None
        self._observed, self._warned = True, False

    # the primary's properties, for code that inspects a shield
    @property
    def compiled(self) -> bool:
        return self.primary.compiled

    @property
    def default_control(self) -> np.ndarray:
        return self.primary.default_control

    @property
    def fallback(self):
        return self.primary.fallback

    @property
    def value_function(self):
        return self.primary.value_function

    @property
    def adversary(self):
        return self.primary.adversary

    @property
    def monitor(self):
        return self.primary.monitor

    def describe(self) -> dict:
        return {**self.primary.describe(),
                "recovery": {**self.recovery.to_dict(), **self.origin,
                             "shield": self.robust.describe()}}

    def reset(self, num_rows: int | None = None) -> None:
        self.primary.reset(num_rows)
        self.robust.reset(num_rows)
        self.tracker.reset(num_rows)
        self._last = None
        self._observed = True

    def reset_rows(self, rows) -> None:
        self.primary.reset_rows(rows)
        self.robust.reset_rows(rows)
        self.tracker.reset_rows(rows)

    def filter(self, z: JointState, nominal_control) -> ShieldDecision:
        start = time.perf_counter()
        if not self._observed and not self._warned:
            self._warned = True
            log.warning("RecoveringShield: filter called again without observe(z, u_o) for the "
                        "previous step: the violation monitor sees no opponent actions and never "
                        "reacts; call observe after each step (the simulator and the Gymnasium "
                        "wrappers do) or build the shield with recovery off")
        self._observed = False
        unbatched = np.ndim(z.physical) == 1
        n = 1 if unbatched else int(np.shape(z.physical)[0])
        self.tracker.ensure(n)
        self._last = JointState(np.array(z.physical, dtype=np.float64, ndmin=2),
                                np.array(z.belief, dtype=np.float64, ndmin=2))
        rows = self.tracker.recovering.copy()
        violation = self.tracker.violation.copy()
        if unbatched:  # one shield decides (keeps the compiled one-state path)
            d = (self.robust if rows[0] else self.primary).filter(z, nominal_control)
            return ShieldDecision(d.control, d.intervened, d.reason, d.nominal_value,
                                  time.perf_counter() - start, np.bool_(rows[0]),
                                  np.bool_(violation[0]))
        if not rows.any():
            d = self.primary.filter(z, nominal_control)
            parts = (d.control, d.intervened, d.reason, d.nominal_value)
        elif rows.all():
            d = self.robust.filter(z, nominal_control)
            parts = (d.control, d.intervened, d.reason, d.nominal_value)
        else:  # both on the whole batch: each keeps its per-row latches aligned with the rows
            parts = _merge(self.primary.filter(z, nominal_control),
                           self.robust.filter(z, nominal_control), rows)
        return ShieldDecision(*parts, time.perf_counter() - start, rows, violation)

    __call__ = filter

    def observe(self, z: JointState | None, opponent_action, active=None) -> np.ndarray:
        """The opponent actions applied from ``z`` (default: the state of the last ``filter``
        call). Returns the rows whose action was out of bound."""
        if z is None:
            if self._last is None:
                raise RuntimeError("RecoveringShield.observe: expected a state or a filter call "
                                   "before it")
            z = self._last
        self._observed = True
        return self.tracker.update(z.physical, z.belief, opponent_action, active)


class RecoveringPolicy:
    """An ego policy that acts with ``primary`` and, on recovering rows, with ``robust`` (module
    docstring); it reports ``ControlDecision.recovering``."""

    def __init__(self, primary, robust, config: RecoveryConfig | None = None):
        self.primary, self.robust = primary, robust
        self.recovery = config if config is not None else RecoveryConfig()
        self.tracker: ViolationTracker | None = None

    def reset(self, scenario, initial, trials, seed) -> None:
        for policy in (self.primary, self.robust):
            if hasattr(policy, "reset"):
                policy.reset(scenario, initial, trials, seed)
        self.tracker = ViolationTracker(scenario.hypotheses, self.recovery)
        self.tracker.reset(np.asarray(trials).size)

    @staticmethod
    def _control(decision):
        return decision.control if isinstance(decision, ControlDecision) else decision

    def act(self, z: JointState, step: int) -> ControlDecision:
        if self.tracker is None:
            raise RuntimeError("RecoveringPolicy.act called before reset")
        rows = self.tracker.recovering.copy()
        u = np.asarray(self._control(self.primary.act(z, step)), dtype=np.float64)
        if rows.any():
            u_r = np.asarray(self._control(self.robust.act(z, step)), dtype=np.float64)
            u = np.where(rows[:, None], u_r, u)
        return ControlDecision(u, rows.copy(), rows.copy())

    def observe(self, z: JointState, opponent_action, active=None) -> None:
        self.tracker.update(z.physical, z.belief, opponent_action, active)

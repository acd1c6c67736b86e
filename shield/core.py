"""The least-restrictive shield: certify, blend, or switch to the fallback — with a reason.

``Shield.filter(z, u_nom)`` (batched; an unbatched state gives an unbatched decision):

1. Rows whose state or belief is not finite, or whose belief's marginals are off the simplex,
   get the default control (``BAD_STATE``): nothing the shield relies on can be trusted there.
   Only the marginals (``HypothesisSpace.marginal_slice``) are probabilities; the belief
   parameters after them (e.g. ``intersection-neural``'s nominal actions and history) are
   checked for finiteness only (``HypothesisSpace.belief_ok``).
2. The fallback control ``u_fb = fallback.control(z)`` is computed (a failure, a non-finite or an
   out-of-box fallback gives the default control, ``FALLBACK_ERROR``, even where the monitor
   would certify ``u_nom``: a certificate promises that the fallback can take over). Switch mode
   without a latch computes the fallback only for the rows the monitor does not certify, so
   there a broken fallback shows only where it is needed.
3. A nominal control that is not finite or lies outside the ego box is not used
   (``BAD_NOMINAL``: the fallback is applied).
4. The monitor checks ``u_nom``. Certified rows pass ``u_nom`` unchanged (``CERTIFIED``), unless a
   latch holds them on the fallback (``LATCHED``). A failing or non-finite monitor gives the
   fallback (``MONITOR_ERROR`` / ``NONFINITE_VALUE``).
5. Rows not certified: ``mode="switch"`` applies ``u_fb`` (``SWITCHED``). ``mode="blend"`` solves
   the QP of ``shield.qp`` — the control closest to ``u_nom`` (weighted) inside the box with
   ``Q(z, u_fb) + dQ/du (u - u_fb) >= margin`` (Q linearised at the fallback) — then re-checks the
   blended control with the monitor: ``BLENDED`` when certified, else the fallback
   (``BLEND_INFEASIBLE``, ``BLEND_SOLVER_ERROR``, ``BLEND_RECHECK_FAILED``).
6. A last guard replaces any non-finite or out-of-box control by the default control
   (``OUTPUT_GUARD``; it should never fire).

The returned control is always finite and inside the ego box. Latching (optional): once the
shield intervenes on a row it keeps the fallback for at least ``min_hold_steps`` steps and until
the monitor's value for ``u_nom`` is at least ``margin + release_hysteresis``; ``reset()`` clears
every latch (call it at each episode start).

The default control is full braking with the other inputs zero (clipped to the box), unless
configured.

One state at a time (``filter_single``, or ``filter`` on an unbatched state) runs the compiled
kernels of ``shield.fast`` when the configuration has one (``Shield.compiled``): the same rules
and reasons, tested against this batched path. The compiled constants (box, default control,
blend weights, margin) are taken from the configuration at construction.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Literal, get_args

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

from .adversaries import AdversarySet, bound_adversaries
from .monitors import MonitorResult, RolloutMonitor, ValueMonitor
from .protocols import Adversary, FallbackPolicy, ValueFunction
from .qp import PersistentOSQPBlend, QPStatus, closed_form_blend, qpsolvers_blend
from .reasons import Reason
from .tolerances import BELIEF_SUM_TOL, BELIEF_TOL, BOX_TOL, GEOMETRY_TOL

__all__ = ["Reason", "ShieldConfig", "ShieldDecision", "Shield"]


def _unchecked(n: int) -> MonitorResult:
    """A monitor result for rows whose check did not run: not certified, no value."""
    return MonitorResult(certified=np.zeros(n, dtype=bool), value=np.full(n, np.nan),
                         finite=np.ones(n, dtype=bool))

_REASONS = tuple(Reason)  # by value: the codes returned by the compiled kernels
Mode = Literal["switch", "blend"]
Monitor = Literal["value", "rollout"]
AdversarySetName = Literal["source", "source+bound"]
MODES, MONITORS, ADVERSARY_SETS = get_args(Mode), get_args(Monitor), get_args(AdversarySetName)


@dataclass(frozen=True)
class ShieldConfig:
    """Settings of a shield (validated).

    mode: "switch" or "blend"; monitor: "value" or "rollout"; margin: certify when the monitor's
    value is >= margin (value monitor) — the rollout monitor certifies on "no imagined failure";
    horizon: rollout steps of the fallback after the nominal step; terminal_margin: optional
    final-value check of the rollout; blend_weights: diagonal weights of the QP norm (None = 1);
    qp_backend: "closed-form" (2-D box + one half-space, exact), "osqp-persistent" (OSQP set up
    once and updated per call) or a qpsolvers solver name (e.g. "osqp");
    gradient_step: relative step (fraction of the box width) of the finite-difference gradient
    used when the value function has no ``q_value_and_gradient``; blend_offset: the blend aims
    this far inside the linearised condition (so that rounding does not fail the re-check);
    latch, min_hold_steps, release_hysteresis: see the module docstring; default_control: the
    control used when nothing else can be trusted (None = full braking); adversaries: whom the
    rollout monitor imagines, "source" (the value source's adversary) or "source+bound" (that
    one and the bound strategies of ``shield.adversaries``, every one in the same batch; a row
    is certified only when none of them breaks the imagined game).
    """

    mode: Mode = "switch"
    monitor: Monitor = "value"
    margin: float = 0.0
    horizon: int = 20
    terminal_margin: float | None = None
    project: bool = True
    blend_weights: tuple[float, ...] | None = None
    qp_backend: str = "closed-form"
    gradient_step: float = 1e-3
    blend_offset: float = 1e-6
    latch: bool = False
    min_hold_steps: int = 0
    release_hysteresis: float = 0.0
    default_control: tuple[float, ...] | None = None
    adversaries: AdversarySetName = "source"

    def __post_init__(self):
        if self.adversaries not in ADVERSARY_SETS:
            raise ValueError(f"adversaries: expected one of {ADVERSARY_SETS}, got "
                             f"{self.adversaries!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.monitor not in MONITORS:
            raise ValueError(f"monitor: expected one of {MONITORS}, got {self.monitor!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin: expected a finite number, got {self.margin}")
        if int(self.horizon) < 0 or int(self.min_hold_steps) < 0:
            raise ValueError(f"horizon/min_hold_steps: expected >= 0, got {self.horizon}, "
                             f"{self.min_hold_steps}")
        if self.release_hysteresis < 0:
            raise ValueError(f"release_hysteresis: expected >= 0, got {self.release_hysteresis}")
        if self.blend_offset < 0:
            raise ValueError(f"blend_offset: expected >= 0, got {self.blend_offset}")
        if not 0 < self.gradient_step < 1:
            raise ValueError(f"gradient_step: expected in (0, 1), got {self.gradient_step}")
        if self.terminal_margin is not None and not np.isfinite(self.terminal_margin):
            raise ValueError(f"terminal_margin: expected a finite number or None, got "
                             f"{self.terminal_margin}")
        if self.default_control is not None:
            default = np.asarray(self.default_control, dtype=np.float64)
            if default.ndim != 1 or not np.all(np.isfinite(default)):
                raise ValueError(f"default_control: expected a finite 1-D sequence, got "
                                 f"{self.default_control!r}")

    def to_dict(self) -> dict:
        """JSON-ready (tuples become lists); ``ShieldConfig.from_dict`` inverts it."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, data) -> ShieldConfig:
        """A validated configuration from ``to_dict``'s output (missing keys: the defaults;
        unknown keys are refused)."""
        if not isinstance(data, dict):
            raise ValueError(f"shield configuration: expected a mapping, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"shield configuration: unknown keys {unknown}; expected some of "
                             f"{sorted(names)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)


@dataclass(frozen=True)
class ShieldDecision:
    """control (N, m); intervened (N,); reason (N,) Reason values; nominal_value (N,) the
    monitor's value for u_nom (NaN where not evaluated); time_s: wall time of the call.

    A shield with a violation monitor (``shield.recovery.RecoveringShield``) also fills
    ``recovering`` (N,): the row was decided by the recovery (robust) shield because the
    opponent recently left the inferred bound, and ``violation`` (N,): the opponent's last
    observed action lay outside the bound it was predicted under. None for a plain ``Shield``.
    """

    control: np.ndarray
    intervened: np.ndarray
    reason: np.ndarray
    nominal_value: np.ndarray
    time_s: float
    recovering: np.ndarray | None = None
    violation: np.ndarray | None = None

    def reasons(self) -> list[str]:
        return [Reason(int(r)).name for r in np.atleast_1d(self.reason)]

    def as_dict(self) -> dict:
        """JSON-ready; an unbatched decision gives scalars (a reason string)."""
        reasons = self.reasons()
        out = {"control": np.asarray(self.control).tolist(),
               "intervened": np.asarray(self.intervened).tolist(),
               "reason": reasons[0] if np.ndim(self.reason) == 0 else reasons,
               "nominal_value": np.asarray(self.nominal_value).tolist(),
               "time_s": self.time_s}
        for name in ("recovering", "violation"):
            value = getattr(self, name)
            if value is not None:
                out[name] = np.asarray(value).tolist()
        return out


class Shield:
    """A least-restrictive shield over one scenario's ego (see the module docstring)."""

    def __init__(self, scenario: Scenario, *, fallback: FallbackPolicy,
                 value_function: ValueFunction | None = None, adversary: Adversary | None = None,
                 config: ShieldConfig | None = None, origin: dict | None = None, **overrides):
        if config is None:
            config = ShieldConfig(**overrides)
        elif overrides:
            from dataclasses import replace

            config = replace(config, **overrides)
        self.scenario, self.config = scenario, config
        # where the configuration came from (a value source's calibration, overrides), for records
        self.origin = dict(origin or {})
        self.fallback, self.value_function, self.adversary = fallback, value_function, adversary
        ego = scenario.dynamics.ego
        self._lo, self._hi = ego.control_lower, ego.control_upper
        if config.monitor == "value" and value_function is None:
            raise ValueError("monitor='value': expected a value_function, got None")
        if config.mode == "blend" and value_function is None:
            raise ValueError("mode='blend': expected a value_function (for the linearised "
                             "condition), got None")
        if config.monitor == "rollout" and adversary is None:
            raise ValueError("monitor='rollout': expected an adversary, got None")
        if config.monitor == "value":
            self.monitor = ValueMonitor(value_function, config.margin)
        else:
            imagined = adversary
            if config.adversaries == "source+bound":
                imagined = AdversarySet((adversary, *bound_adversaries(scenario)))
            self.monitor = RolloutMonitor(scenario, fallback, imagined, config.horizon,
                                          config.project, value_function, config.terminal_margin)
        if config.default_control is None:
            default = np.zeros(ego.control_dim)
            default[0] = ego.control_lower[0]
        else:
            default = np.asarray(config.default_control, dtype=np.float64)
            if default.shape != (ego.control_dim,):
                raise ValueError(f"default_control: expected {ego.control_dim} values, got "
                                 f"{default.shape}")
            if np.any(default < self._lo) or np.any(default > self._hi):
                raise ValueError(f"default_control: expected a control inside the ego box "
                                 f"[{self._lo.tolist()}, {self._hi.tolist()}], got "
                                 f"{default.tolist()}")
        self._default = np.clip(default, self._lo, self._hi)
        self._default.setflags(write=False)
        self._engaged = np.zeros(0, dtype=bool)
        self._held = np.zeros(0, dtype=np.int64)
        self._n, self._m = scenario.dynamics.state_dim, ego.control_dim
        self._nb = scenario.hypotheses.belief_dim
        # where each family's marginal starts, then where the marginals end (the belief
        # parameters after them are checked for finiteness only)
        space = scenario.hypotheses
        self._num_marginals = space.num_marginals
        self._family_bounds = np.array([sl.start for sl in space.slices()]
                                       + [space.num_marginals], dtype=np.int64)
        self._osqp = None
        self._program = self._compiled_program()
        if self._program is not None:  # compile (or load from numba's cache) now, not mid-loop
            self._compiled_single(np.zeros(self._n), scenario.hypotheses.uniform_belief(),
                                  self.default_control)

    def _compiled_program(self):
        """The compiled batch-1 program (``shield.fast``) when this configuration has a kernel:
        value monitor, switch or closed-form blend (m <= 2), and one trained game as value
        function and fallback that describes its networks (``network_description()``,
        ``shield.protocols.NetworkGame``); else None. ``shield.fast`` (numba) is imported here, only
        for such a value function. A latch runs around the kernel (``_latch_single``)."""
        cfg, vf = self.config, self.value_function
        if not (cfg.monitor == "value" and vf is not None
                and vf is self.fallback and hasattr(vf, "network_description")):
            return None
        if cfg.mode == "blend" and not (cfg.qp_backend == "closed-form" and self._m <= 2):
            return None
        from . import fast

        program = fast.program_of(vf)
        if program is None:
            return None
        self._fast = fast
        weights = (np.ones(self._m) if cfg.blend_weights is None
                   else np.asarray(cfg.blend_weights, dtype=np.float64))
        if weights.shape != (self._m,) or np.any(weights <= 0):
            return None  # the general path reports the bad weights
        self._box = np.stack([self._lo, self._hi, self.default_control, weights])
        self._shapes = ((self._n,), (self._nb,), (self._m,))
        self._switch, self._margin = cfg.mode == "switch", float(cfg.margin)
        return program.arrays

    def describe(self) -> dict:
        """JSON-ready record of this shield: its configuration and where it came from."""
        return {"config": self.config.to_dict(), **self.origin}

    @property
    def compiled(self) -> bool:
        """Whether one-state decisions run the compiled kernels of ``shield.fast``."""
        return self._program is not None

    @property
    def default_control(self) -> np.ndarray:
        """The control used when nothing else can be trusted (read-only; set it through
        ``ShieldConfig.default_control``: the compiled path copies it at construction)."""
        return self._default

    # --- latch state ----------------------------------------------------------------------------
    def reset(self, num_rows: int | None = None) -> None:
        """Clear every latch (call at each episode start)."""
        n = 0 if num_rows is None else int(num_rows)
        self._engaged = np.zeros(n, dtype=bool)
        self._held = np.zeros(n, dtype=np.int64)

    def reset_rows(self, rows) -> None:
        """Clear the latches of some rows only (a boolean mask or indices over the batch; e.g.
        the sub-environments of a vector environment that started a new episode)."""
        if self._engaged.size:
            self._engaged[rows] = False
            self._held[rows] = 0

    def _latch_arrays(self, n: int):
        if self._engaged.shape != (n,):
            self.reset(n)
        return self._engaged, self._held

    # --- the decision ---------------------------------------------------------------------------
    def filter(self, z: JointState, nominal_control) -> ShieldDecision:
        start = time.perf_counter()
        unbatched = np.ndim(z.physical) == 1
        if unbatched and self._program is not None:
            u, why, q = self._compiled_single(z.physical, z.belief, nominal_control)
            return ShieldDecision(u, np.bool_(why != Reason.CERTIFIED), np.int64(why),
                                  np.float64(q), time.perf_counter() - start)
        if unbatched:
            z = JointState(np.asarray(z.physical, float)[None], np.asarray(z.belief, float)[None])
            nominal_control = np.asarray(nominal_control, dtype=np.float64)[None]
        decision = self._filter_batch(z, np.asarray(nominal_control, dtype=np.float64))
        elapsed = time.perf_counter() - start
        if unbatched:
            return ShieldDecision(decision.control[0], decision.intervened[0],
                                  decision.reason[0], decision.nominal_value[0], elapsed)
        return ShieldDecision(decision.control, decision.intervened, decision.reason,
                              decision.nominal_value, elapsed)

    __call__ = filter

    def filter_single(self, physical, belief, nominal_control):
        """Fast path for one state (the 100 Hz loop): same decision as ``filter`` for the value
        monitor in switch mode (latched or not; and the compiled blend); other configurations use
        ``filter``.

        Returns ``(control (m,), reason: Reason, nominal_value: float)``. Value functions may
        provide ``q_value_single(physical, belief, u) -> float`` and fallbacks
        ``control_single(physical, belief) -> (m,)`` to avoid batch overhead; otherwise their
        batched methods are called on a batch of one.
        """
        cfg = self.config
        if self._program is not None:
            return self._compiled_single(physical, belief, nominal_control)
        if cfg.monitor != "value" or cfg.mode != "switch":
            d = self.filter(JointState(np.asarray(physical, float), np.asarray(belief, float)),
                            nominal_control)
            return d.control, Reason(int(d.reason)), float(d.nominal_value)
        x = np.asarray(physical, dtype=np.float64)
        b = np.asarray(belief, dtype=np.float64)
        u = np.asarray(nominal_control, dtype=np.float64)
        if x.shape != (self._n,) or b.shape != (self._nb,) or u.shape != (self._m,):
            raise ValueError(f"expected physical ({self._n},), belief ({self._nb},), control "
                             f"({self._m},), got {x.shape}, {b.shape}, {u.shape}")
        decision = self._switch_single(x, b, u)
        if cfg.latch:
            decision = self._latch_single(decision, lambda q: self._single_fallback(
                x, b, Reason.LATCHED, q))
        return decision

    def _switch_single(self, x, b, u):
        """The value monitor's switch decision for one checked-shape state (filter_single)."""
        cfg = self.config
        marginals = b[:self._num_marginals]
        sums = np.add.reduceat(marginals, self._family_bounds[:-1])
        if not (np.isfinite(x).all() and np.isfinite(b).all() and marginals.min() >= -BELIEF_TOL
                and np.abs(sums - 1.0).max() <= BELIEF_SUM_TOL):
            return self.default_control.copy(), Reason.BAD_STATE, math.nan
        if not (np.isfinite(u).all() and (u >= self._lo - BOX_TOL).all()
                and (u <= self._hi + BOX_TOL).all()):
            return self._single_fallback(x, b, Reason.BAD_NOMINAL, math.nan)
        try:
            q = float(self._q_single(x, b, u))
        except Exception:  # noqa: BLE001 - a failing value means the fallback
            return self._single_fallback(x, b, Reason.MONITOR_ERROR, math.nan)
        if q >= cfg.margin:  # False for NaN
            return u, Reason.CERTIFIED, q
        return self._single_fallback(
            x, b, Reason.SWITCHED if math.isfinite(q) else Reason.NONFINITE_VALUE, q)

    def _compiled_single(self, physical, belief, nominal_control):
        x = np.asarray(physical, dtype=np.float64)
        b = np.asarray(belief, dtype=np.float64)
        u = np.asarray(nominal_control, dtype=np.float64)
        shape_x, shape_b, shape_u = self._shapes
        if x.shape != shape_x or b.shape != shape_b or u.shape != shape_u:
            raise ValueError(f"expected physical {shape_x}, belief {shape_b}, control {shape_u}, "
                             f"got {x.shape}, {b.shape}, {u.shape}")
        out = np.empty(shape_u)
        if self._switch:
            code, q = self._fast.switch_single(self._program, x, b, u, self._margin,
                                          self._family_bounds, self._box, out)
        else:
            code, q = self._fast.blend_single(self._program, x, b, u, self._margin,
                                         self.config.blend_offset, self._family_bounds,
                                         self._box, out)
        if not self.config.latch:
            return out, _REASONS[code], q

        def fallback(value):  # the kernel's fallback alone (Q is known)
            held = np.empty(shape_u)
            code = self._fast.fallback_single(self._program, x, b, self._box, held,
                                              int(Reason.LATCHED))
            return held, _REASONS[code], value

        return self._latch_single((out, _REASONS[code], q), fallback)

    def _latch_single(self, decision, fallback):
        """The latch of ``_apply_latch`` on one state: a certified ``decision`` ``(u, reason,
        Q)`` of an engaged row that may not be released yet becomes ``fallback(Q)`` (``LATCHED``,
        or ``FALLBACK_ERROR`` with the default control), computed only then."""
        cfg = self.config
        u, reason, q = decision
        engaged, held = self._latch_arrays(1)
        if engaged[0] and reason == Reason.CERTIFIED and not (
                held[0] >= cfg.min_hold_steps and q >= cfg.margin + cfg.release_hysteresis):
            u, reason, q = fallback(q)
        intervened = reason != Reason.CERTIFIED
        held[0] = (held[0] + 1 if engaged[0] else 1) if intervened else 0
        engaged[0] = intervened
        return u, reason, q

    def _q_single(self, x, b, u):
        vf = self.value_function
        if hasattr(vf, "q_value_single"):
            return vf.q_value_single(x, b, u)
        return vf.q_value(JointState(x[None], b[None]), u[None])[0]

    def _single_fallback(self, x, b, reason, value):
        """(fallback control, reason, value); the default control if the fallback fails."""
        failed = (self.default_control.copy(), Reason.FALLBACK_ERROR, value)
        try:
            if hasattr(self.fallback, "control_single"):
                u = np.asarray(self.fallback.control_single(x, b), dtype=np.float64)
            else:
                u = np.asarray(self.fallback.control(JointState(x[None], b[None])),
                               dtype=np.float64)[0]
        except Exception:  # noqa: BLE001 - a failing fallback means the default control
            return failed
        if u.shape != (self._m,) or not np.isfinite(u).all():
            return failed
        if not ((u >= self._lo - BOX_TOL).all() and (u <= self._hi + BOX_TOL).all()):
            return failed
        return np.minimum(np.maximum(u, self._lo), self._hi), reason, value

    def _filter_batch(self, z: JointState, u_nom: np.ndarray) -> ShieldDecision:
        m = self._lo.size
        n = z.physical.shape[0]
        if u_nom.shape != (n, m):
            raise ValueError(f"nominal_control: expected shape {(n, m)}, got {u_nom.shape}")
        control = np.tile(self.default_control, (n, 1))
        reason = np.full(n, int(Reason.BAD_STATE), dtype=np.int64)
        nominal_value = np.full(n, np.nan)
        ok = self._valid_rows(z)
        rows = np.flatnonzero(ok)
        fallback_control = control.copy()
        if rows.size and self.config.mode == "switch" and not self.config.latch:
            self._switch_rows(z[rows], u_nom[rows], rows, control, reason, nominal_value)
        elif rows.size:
            zs = z[rows]
            u_fb, fb_ok = self._fallback_rows(zs)
            fallback_control[rows] = u_fb
            control[rows] = u_fb
            reason[rows] = np.where(fb_ok, int(Reason.SWITCHED), int(Reason.FALLBACK_ERROR))
            nom = u_nom[rows]
            nom_ok = self._in_box(nom)
            reason[rows[fb_ok & ~nom_ok]] = int(Reason.BAD_NOMINAL)
            check = np.flatnonzero(nom_ok)
            if check.size:
                self._decide(zs, nom, u_fb, fb_ok, check, rows, control, reason, nominal_value)
        self._apply_latch(control, reason, nominal_value, fallback_control)
        bad = ~self._in_box(control)
        if np.any(bad):
            control[bad] = self.default_control
            reason[bad] = int(Reason.OUTPUT_GUARD)
        control = np.clip(control, self._lo, self._hi)  # only rounding: rows were checked above
        intervened = reason != int(Reason.CERTIFIED)
        return ShieldDecision(control, intervened, reason, nominal_value, 0.0)

    def _switch_rows(self, zs, nom, rows, control, reason, nominal_value) -> None:
        """Switch mode without latching: the monitor first, the fallback only for the rows it
        does not certify (the same decisions and reasons as the general path, which computes
        the fallback of every row because blending and latching need it)."""
        n = nom.shape[0]
        nom_ok = self._in_box(nom)
        certified = np.zeros(n, dtype=bool)
        monitor_error = np.zeros(n, dtype=bool)
        nonfinite = np.zeros(n, dtype=bool)
        check = np.flatnonzero(nom_ok)
        if check.size:
            result, ran = self._check(zs[check], nom[check])
            nominal_value[rows[check]] = result.value
            certified[check] = result.certified & ran
            nonfinite[check] = ran & ~result.certified & ~result.finite
            monitor_error[check] = ~ran
        passed = np.flatnonzero(certified)
        control[rows[passed]] = nom[passed]
        reason[rows[passed]] = int(Reason.CERTIFIED)
        need = np.flatnonzero(~certified)
        if not need.size:
            return
        u_fb, fb_ok = self._fallback_rows(zs[need])
        control[rows[need]] = u_fb
        why = np.full(need.size, int(Reason.SWITCHED))
        why[~nom_ok[need]] = int(Reason.BAD_NOMINAL)
        why[monitor_error[need]] = int(Reason.MONITOR_ERROR)
        why[nonfinite[need]] = int(Reason.NONFINITE_VALUE)
        reason[rows[need]] = np.where(fb_ok, why, int(Reason.FALLBACK_ERROR))

    def _valid_rows(self, z: JointState) -> np.ndarray:
        space = self.scenario.hypotheses
        x, b = np.asarray(z.physical, float), np.asarray(z.belief, float)
        if x.ndim != 2 or x.shape[1] != self.scenario.dynamics.state_dim or \
                b.shape != (x.shape[0], space.belief_dim):
            raise ValueError(f"state: expected physical (N, {self.scenario.dynamics.state_dim}) "
                             f"and belief (N, {space.belief_dim}), got {x.shape}, {b.shape}")
        # every entry finite; the simplex only on the marginals (space.marginal_slice): the
        # belief parameters (a mode's nominal action, a predictor's history) are not probabilities
        return np.all(np.isfinite(x), axis=1) & space.belief_ok(b, tol=BELIEF_TOL,
                                                                 sum_tol=BELIEF_SUM_TOL)

    def _fallback_rows(self, z: JointState):
        """``(controls (N, m), ok (N,))``: the fallback's controls, the default control on the
        rows where it failed (raised, non-finite, outside the box). When the batched call
        raises, each row is asked alone (one row's failure never decides another's)."""
        n = z.physical.shape[0]
        u = self._fallback_batch(z, n)
        if u is None and n > 1:
            u = np.full((n, self._m), np.nan)
            for i in range(n):
                one = self._fallback_batch(z[i:i + 1], 1)
                if one is not None:
                    u[i] = one[0]
        if u is None:
            return np.tile(self.default_control, (n, 1)), np.zeros(n, dtype=bool)
        ok = self._in_box(u)
        return np.where(ok[:, None], np.clip(u, self._lo, self._hi), self.default_control), ok

    def _fallback_batch(self, z: JointState, n: int):
        try:
            u = np.asarray(self.fallback.control(z), dtype=np.float64)
        except Exception:  # noqa: BLE001 - a failing fallback means the default control
            return None
        return u if u.shape == (n, self._m) else None

    def _in_box(self, u: np.ndarray) -> np.ndarray:
        """``(N,)``: rows of ``u`` that are finite and inside the ego control box (to rounding)."""
        return np.all(np.isfinite(u), axis=1) & np.all(
            (u >= self._lo - BOX_TOL) & (u <= self._hi + BOX_TOL), axis=1)

    def _check(self, z: JointState, u: np.ndarray) -> tuple[MonitorResult, np.ndarray]:
        """The monitor on every row, and ``ran (N,)``: False on the rows where it raised. When
        a batched check raises, each row is checked alone, so that one row's failure (e.g. a
        state off a grid) cannot change another row's decision."""
        n = u.shape[0]
        try:
            return self.monitor.check(z, u), np.ones(n, dtype=bool)
        except Exception:  # noqa: BLE001 - any failure of value/fallback/adversary: not certified
            if n == 1:
                return _unchecked(1), np.zeros(1, dtype=bool)
        out = _unchecked(n)
        ran = np.zeros(n, dtype=bool)
        for i in range(n):
            try:
                one = self.monitor.check(z[i:i + 1], u[i:i + 1])
            except Exception:  # noqa: BLE001 - this row alone: not certified
                continue
            out.certified[i], out.value[i], out.finite[i] = (one.certified[0], one.value[0],
                                                              one.finite[0])
            ran[i] = True
        return out, ran

    def _decide(self, zs, nom, u_fb, fb_ok, check, rows, control, reason, nominal_value):
        zc = zs[check]
        result, ran = self._check(zc, nom[check])
        failed = check[~ran]
        reason[rows[failed]] = np.where(fb_ok[failed], int(Reason.MONITOR_ERROR),
                                        int(Reason.FALLBACK_ERROR))
        nominal_value[rows[check]] = result.value
        certified = result.certified & ran
        # a certificate promises that the fallback can take over next step: with a broken
        # fallback the row keeps FALLBACK_ERROR and the default control
        passed = check[certified & fb_ok[check]]
        control[rows[passed]] = nom[passed]
        reason[rows[passed]] = int(Reason.CERTIFIED)
        nonfinite = check[ran & ~certified & ~result.finite]
        reason[rows[nonfinite]] = np.where(fb_ok[nonfinite], int(Reason.NONFINITE_VALUE),
                                           int(Reason.FALLBACK_ERROR))
        if self.config.mode == "blend":
            todo = check[ran & ~certified & result.finite & fb_ok[check]]
            if todo.size:
                self._blend(zs[todo], nom[todo], u_fb[todo], rows[todo], control, reason)

    def _q_and_gradient(self, z: JointState, u: np.ndarray):
        vf = self.value_function
        if hasattr(vf, "q_value_and_gradient"):
            q, grad = vf.q_value_and_gradient(z, u)
            return np.asarray(q, float), np.asarray(grad, float)
        n, m = u.shape
        h = self.config.gradient_step * (self._hi - self._lo)
        probes = [u]
        for k in range(m):
            for sign in (1.0, -1.0):
                p = u.copy()
                p[:, k] = np.clip(p[:, k] + sign * h[k], self._lo[k], self._hi[k])
                probes.append(p)
        big = JointState(np.tile(z.physical, (len(probes), 1)), np.tile(z.belief, (len(probes), 1)))
        q_all = np.asarray(vf.q_value(big, np.concatenate(probes)), float).reshape(len(probes), n)
        grad = np.empty((n, m))
        for k in range(m):
            up, down = probes[1 + 2 * k], probes[2 + 2 * k]
            grad[:, k] = (q_all[1 + 2 * k] - q_all[2 + 2 * k]) / np.maximum(
                up[:, k] - down[:, k], GEOMETRY_TOL)
        return q_all[0], grad

    def _blend(self, z, nom, u_fb, out_rows, control, reason):
        cfg = self.config
        try:
            q_fb, grad = self._q_and_gradient(z, u_fb)
        except Exception:  # noqa: BLE001 - a failing value keeps the fallback
            reason[out_rows] = int(Reason.BLEND_SOLVER_ERROR)
            return
        usable = np.isfinite(q_fb) & np.all(np.isfinite(grad), axis=1)
        b = cfg.margin + cfg.blend_offset - q_fb + np.einsum("ij,ij->i", grad, u_fb)
        n = nom.shape[0]
        lo, hi = np.tile(self._lo, (n, 1)), np.tile(self._hi, (n, 1))
        grad_s = np.where(usable[:, None], grad, 0.0)
        b_s = np.where(usable, b, 1.0)
        if cfg.qp_backend == "closed-form":
            res = closed_form_blend(nom, lo, hi, grad_s, b_s, cfg.blend_weights)
        elif cfg.qp_backend == "osqp-persistent":
            if self._osqp is None:
                self._osqp = PersistentOSQPBlend(self._m, cfg.blend_weights)
            res = self._osqp.solve(nom, lo, hi, grad_s, b_s)
        else:
            res = qpsolvers_blend(nom, lo, hi, grad_s, b_s, cfg.blend_weights,
                                  solver=cfg.qp_backend)
        solved = (res.status == QPStatus.SOLVED) & usable
        reason[out_rows[~solved]] = np.where(res.status[~solved] == QPStatus.INFEASIBLE,
                                             int(Reason.BLEND_INFEASIBLE),
                                             int(Reason.BLEND_SOLVER_ERROR))
        idx = np.flatnonzero(solved)
        if not idx.size:
            return
        blended = np.clip(res.control[idx], self._lo, self._hi)
        # never farther from the nominal than the fallback (it is the cheaper safe answer then)
        w = np.ones(self._lo.size) if cfg.blend_weights is None else np.asarray(cfg.blend_weights)
        d_blend = np.sum(w * (blended - nom[idx]) ** 2, axis=1)
        d_fb = np.sum(w * (u_fb[idx] - nom[idx]) ** 2, axis=1)
        closer = d_blend <= d_fb + GEOMETRY_TOL
        reason[out_rows[idx[~closer]]] = int(Reason.SWITCHED)
        idx, blended = idx[closer], blended[closer]
        if not idx.size:
            return
        recheck, ran = self._check(z[idx], blended)
        good = recheck.certified & ran
        control[out_rows[idx[good]]] = blended[good]
        reason[out_rows[idx[good]]] = int(Reason.BLENDED)
        reason[out_rows[idx[~good]]] = int(Reason.BLEND_RECHECK_FAILED)

    def _apply_latch(self, control, reason, nominal_value, fallback_control):
        cfg = self.config
        if not cfg.latch:
            return
        engaged, held = self._latch_arrays(control.shape[0])
        release = (held >= cfg.min_hold_steps) & (
            nominal_value >= cfg.margin + cfg.release_hysteresis)
        keep = engaged & ~release & (reason == int(Reason.CERTIFIED))
        control[keep] = fallback_control[keep]
        reason[keep] = int(Reason.LATCHED)
        intervened = reason != int(Reason.CERTIFIED)
        held[:] = np.where(intervened, np.where(engaged, held + 1, 1), 0)
        engaged[:] = intervened

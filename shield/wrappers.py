"""Drop-in use: turn any controller into a shielded one.

* ``ShieldedPolicy(nominal, shield)``: an ``EgoPolicy`` for the batched simulator and the
  evaluation harness. ``nominal`` is an ``EgoPolicy`` or a plain callable ``f(z) -> (N, m)``.
  A nominal that raises, or returns something of the wrong shape, is replaced by the fallback
  for that step with the reason ``PLANNER_ERROR``; the shield's own guards handle NaN or
  out-of-box nominal controls. A nominal that reports per-trial failures (a method
  ``planner_errors() -> (N,) bool``, e.g. ``planners.PlannerPolicy(hand_failures=True)``, which
  gives those trials a NaN control) gets the fallback on those trials with ``PLANNER_ERROR``
  too. ``last_decision`` keeps the latest ShieldDecision; each step's ``Reason`` travels as
  ``ControlDecision.code`` (the simulator records it with the trajectories). A shield with
  a violation monitor (``shield.recovery.RecoveringShield``) is told the observed opponent
  actions through ``observe``, which the simulator calls after every step.
* ``shielded(controller, shield)``: the same for a single-state callable ``f(z) -> (m,)``; returns
  a callable ``g(z) -> (control, decision)``.
"""

from __future__ import annotations

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.simulate import ControlDecision

from .core import Reason, Shield, ShieldDecision

__all__ = ["ShieldedPolicy", "shielded"]


class ShieldedPolicy:
    def __init__(self, nominal, shield: Shield):
        self.nominal, self.shield = nominal, shield
        self.last_decision: ShieldDecision | None = None
        self.nominal_time_s = 0.0
        self.shield_time_s = 0.0

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        if hasattr(self.nominal, "reset"):
            self.nominal.reset(scenario, initial, trials, seed)
        self.shield.reset(np.asarray(trials).size)
        self.nominal_time_s = self.shield_time_s = 0.0

    def _nominal(self, z: JointState, step: int):
        n, m = z.physical.shape[0], self.shield.scenario.dynamics.ego.control_dim
        try:
            if hasattr(self.nominal, "act"):
                u = self.nominal.act(z, step)
            else:
                u = self.nominal(z)
            if isinstance(u, ControlDecision):
                u = u.control
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (n, m):
                raise ValueError(f"expected nominal control of shape {(n, m)}, got {u.shape}")
            errors = (np.asarray(self.nominal.planner_errors(), dtype=bool)
                      if hasattr(self.nominal, "planner_errors") else np.zeros(n, dtype=bool))
            if errors.shape != (n,):
                raise ValueError(f"expected planner_errors() of shape {(n,)}, got {errors.shape}")
            return u, errors
        except Exception:  # noqa: BLE001 - a failing planner means the fallback, with a reason
            return np.full((n, m), np.nan), np.ones(n, dtype=bool)

    def timing(self) -> dict:
        """Seconds spent in the nominal planner and in the shield since the last reset."""
        return {"planner_time_s": self.nominal_time_s, "shield_time_s": self.shield_time_s}

    def act(self, z: JointState, step: int) -> ControlDecision:
        import time

        t0 = time.perf_counter()
        u_nom, failed = self._nominal(z, step)
        t1 = time.perf_counter()
        decision = self.shield.filter(z, u_nom)
        self.nominal_time_s += t1 - t0
        self.shield_time_s += time.perf_counter() - t1
        if np.any(failed):
            reason = decision.reason.copy()
            reason[failed & (reason == int(Reason.BAD_NOMINAL))] = int(Reason.PLANNER_ERROR)
            decision = ShieldDecision(decision.control, decision.intervened, reason,
                                      decision.nominal_value, decision.time_s,
                                      decision.recovering, decision.violation)
        self.last_decision = decision
        return ControlDecision(decision.control, decision.intervened, decision.recovering,
                               decision.reason)

    def observe(self, z: JointState, opponent_action, active=None) -> None:
        """The opponent actions applied from ``z`` (the simulator calls this after each step);
        passed to the shield's violation monitor when it has one."""
        if hasattr(self.shield, "observe"):
            self.shield.observe(z, opponent_action, active)


def shielded(controller, shield: Shield):
    """Wrap a single-state controller ``f(z) -> (m,)``; returns ``g(z) -> (control, decision)``."""

    def guarded(z: JointState):
        try:
            u = np.asarray(controller(z), dtype=np.float64)
            failed = False
        except Exception:  # noqa: BLE001 - a failing controller means the fallback
            u, failed = np.full(shield.scenario.dynamics.ego.control_dim, np.nan), True
        decision = shield.filter(z, u)
        if failed and decision.reason == int(Reason.BAD_NOMINAL):
            decision = ShieldDecision(decision.control, decision.intervened,
                                      np.int64(Reason.PLANNER_ERROR), decision.nominal_value,
                                      decision.time_s, decision.recovering, decision.violation)
        return decision.control, decision

    return guarded

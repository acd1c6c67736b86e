"""A constraint on the first control of an MPC plan: a game value condition ``Q(z, u_0) >= margin``.

The value-constrained MPC (``mpc-vc``, docs/value_constraint.md) adds to the problem of
``planners.ocp``::

    min   J(X, U) + rho * s
    s.t.  (the constraints of planners.ocp)
          q_i(x_0, u_0; theta, shared) - margin + s >= 0       (i = 1 .. r)
          s >= 0

``q_i`` are CasADi expressions (``FirstStepConstraint.rows``) whose minimum over i is the one-step
game value ``Q(z, u_0)`` of a value source (several rows where the value is a minimum, e.g. the
worst opponent action of a grid game, so that the solver meets no ``min`` kink). ``theta`` are the
per-solve parameters (what the current joint state z fixes: the opponent's part of the state, the
belief, a window of a grid), ``shared`` those fixed for an episode (a network's weights). The
soft constraint is an exact L1 penalty: for ``rho`` larger than the multiplier of the hard
constraint, the penalised problem has the hard problem's solution (``s = 0``) whenever that one
is feasible (Nocedal and Wright, Numerical Optimization, Thm. 17.3), and otherwise the control
of least worst violation (``s = margin - Q``), which the plan record reports.

This module knows nothing of value sources (``planners`` imports no ``learned_values``): the
application builds a ``FirstStepConstraint`` from one (``dgshield.plugins.value_constrained``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["FirstStepConstraint", "ValueConstraintRecord"]


@dataclass(frozen=True, eq=False)
class FirstStepConstraint:
    """``rows(x0 (n), u0 (m), theta (p_row), shared (p_shared)) -> (r,)``: the values whose
    minimum is ``Q(z, u_0)``; the plan must keep each >= ``margin`` (softly, weight
    ``penalty``).

    ``parameters(z) -> (B, p_row)`` gives ``theta`` for a batch of joint states (the policy calls
    it); ``shared (p_shared,)`` is passed to every solve. ``describe`` is JSON-ready text about
    where the rows come from (for records).
    """

    rows: ca.Function
    margin: float
    parameters: Callable | None = None
    shared: np.ndarray = field(default_factory=lambda: np.zeros(0))
    penalty: float = 1e4
    describe: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.rows, ca.Function) or self.rows.n_in() != 4:
            raise TypeError(f"rows: expected a casadi.Function of (x0, u0, theta, shared), got "
                            f"{self.rows!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin: expected a finite number, got {self.margin}")
        if not self.penalty > 0:
            raise ValueError(f"penalty: expected > 0, got {self.penalty}")
        shared = np.asarray(self.shared, dtype=np.float64).reshape(-1)
        if shared.size != self.shared_dim:
            raise ValueError(f"shared: expected {self.shared_dim} values, got {shared.size}")
        object.__setattr__(self, "shared", shared)

    @property
    def num_rows(self) -> int:
        return int(self.rows.size1_out(0))

    @property
    def parameter_dim(self) -> int:
        return int(self.rows.numel_in(2))

    @property
    def shared_dim(self) -> int:
        return int(self.rows.numel_in(3))

    def check_shapes(self, state_dim: int, control_dim: int) -> None:
        if self.rows.numel_in(0) != state_dim or self.rows.numel_in(1) != control_dim:
            raise ValueError(f"rows: expected inputs x0 ({state_dim},), u0 ({control_dim},), got "
                             f"({self.rows.numel_in(0)},), ({self.rows.numel_in(1)},)")


@dataclass(frozen=True)
class ValueConstraintRecord:
    """What the first-step value constraint did in one solve (``PlanResult.value_constraint``).

    ``value``: ``min_i q_i`` at the returned ``u0`` (the constraint's Q; NaN if not evaluated);
    ``slack``: the solver's ``s`` (NaN when the solve failed); ``margin``; ``satisfied``:
    ``value >= margin - tolerance`` at the returned ``u0``.
    """

    value: float
    slack: float
    margin: float
    satisfied: bool

    def as_dict(self) -> dict:
        return {"value": self.value, "slack": self.slack, "margin": self.margin,
                "satisfied": self.satisfied}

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

A value the NLP cannot afford to contain (a network of 346 134 weights: its C code does not
compile, and interpreted it costs 0.8 s per solve) is imposed by sequential linearisation
instead (``LinearisedValueConstraint``, a real-time SQP on the one nonlinear row): the row is
``c + g . (u_0 - ubar)`` with the per-solve parameters ``theta = (c, g, ubar)``, ``c = Q(z, ubar)``
and ``g = dQ/du_0(z, ubar)`` computed outside the NLP by ``value_and_gradient``; the planner
solves, evaluates the true ``Q`` at the returned ``u_0``, and while it is below
``margin - constraint_tolerance`` re-linearises there and re-solves (warm-started from the last
solution), at most ``max_linearisations`` solves per call (``planners.mpc``,
docs/value_constraint.md). The L1 penalty is exact for each linearised problem; the plan
record reports the true value.

Optionally (``HorizonValueConstraint``, the issue's "V >= margin along the horizon under a
frozen belief") the later stages get rows too::

    v_j(f(x_{k-1}, u_{k-1}); theta_k) - margin_h + s_k >= 0,  s_k >= 0,  cost + rho_h s_k
                                                             (k in stages, a subset of 1 .. N)

``v_j`` are CasADi expressions whose minimum is the value ``V(x_k, b)`` of a value source with
the belief ``b`` frozen at the current one and the opponent at its predicted position for stage
k (``theta_k``, per-solve parameters computed outside the NLP around an initial guess of the
plan). Each stage has its own slack (an exact L1 penalty per row, as for the first step); the
row of stage k is written in stage k-1's variables (through the dynamics), so that it sits in
stage k-1 of fatrop's structure like the first-step rows in stage 0, and stage N needs no
control of its own.

This module knows nothing of value sources (``planners`` imports no ``learned_values``): the
application builds a ``FirstStepConstraint`` or ``LinearisedValueConstraint`` from one
(``dgshield.plugins.value_constrained``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["FirstStepConstraint", "HorizonValueConstraint", "LinearisedValueConstraint",
           "ValueConstraintRecord"]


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

    def rows_for(self, state_dim: int) -> ca.Function:
        """``rows`` (the same interface as ``LinearisedValueConstraint.rows_for``)."""
        return self.rows

    def check_shapes(self, state_dim: int, control_dim: int) -> None:
        if self.rows.numel_in(0) != state_dim or self.rows.numel_in(1) != control_dim:
            raise ValueError(f"rows: expected inputs x0 ({state_dim},), u0 ({control_dim},), got "
                             f"({self.rows.numel_in(0)},), ({self.rows.numel_in(1)},)")


@dataclass(frozen=True, eq=False)
class LinearisedValueConstraint:
    """``Q(z, u_0) >= margin`` by sequential linearisation (see the module docstring).

    ``value_and_gradient(context (context_dim,), u0 (m,)) -> (Q, dQ/du0 (m,))`` evaluates the
    true value outside the NLP; ``parameters(z) -> (B, context_dim)`` gives the contexts of a
    batch of joint states (the policy calls it and passes one row per solve as
    ``constraint_parameters``). The NLP sees one row ``c + g . (u_0 - ubar)`` with
    ``theta = (c, g, ubar)`` (``1 + 2 m`` numbers, no shared parameters), so it compiles like
    the plain MPC's.
    """

    value_and_gradient: Callable
    control_dim: int
    context_dim: int
    margin: float
    parameters: Callable | None = None
    penalty: float = 1e4
    max_linearisations: int = 4
    """solves per planner call at most (the first linearisation and its re-linearisations)"""
    describe: dict = field(default_factory=dict)

    def __post_init__(self):
        if not callable(self.value_and_gradient):
            raise TypeError(f"value_and_gradient: expected a callable, got "
                            f"{self.value_and_gradient!r}")
        for name in ("control_dim", "context_dim", "max_linearisations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin: expected a finite number, got {self.margin}")
        if not self.penalty > 0:
            raise ValueError(f"penalty: expected > 0, got {self.penalty}")

    @property
    def num_rows(self) -> int:
        return 1

    @property
    def parameter_dim(self) -> int:
        """The NLP's per-solve parameters ``theta = (c, g, ubar)``."""
        return 1 + 2 * self.control_dim

    @property
    def shared(self) -> np.ndarray:
        return np.zeros(0)

    @property
    def shared_dim(self) -> int:
        return 0

    def rows_for(self, state_dim: int) -> ca.Function:
        """The linearised row ``rows(x0 (n), u0 (m), theta (1 + 2m), shared (0)) -> (1,)``."""
        m = self.control_dim
        x0, u0 = ca.SX.sym("x0", state_dim), ca.SX.sym("u0", m)
        theta, shared = ca.SX.sym("theta", 1 + 2 * m), ca.SX.sym("shared", 0)
        row = theta[0] + ca.dot(theta[1:1 + m], u0 - theta[1 + m:])
        return ca.Function("linearised_value_row", [x0, u0, theta, shared], [row],
                           ["x0", "u0", "theta", "shared"], ["rows"])

    def theta(self, value: float, gradient, point) -> np.ndarray:
        """``(c, g, ubar)``: the row's parameters for the linearisation at ``point``."""
        return np.concatenate([[float(value)], np.asarray(gradient, dtype=np.float64).ravel(),
                               np.asarray(point, dtype=np.float64).ravel()])

    def evaluate(self, context: np.ndarray, u0: np.ndarray) -> tuple[float, np.ndarray]:
        """``(Q, dQ/du0)`` from ``value_and_gradient``, as a float and an ``(m,)`` array."""
        value, gradient = self.value_and_gradient(context, u0)
        return float(value), np.asarray(gradient, dtype=np.float64).reshape(self.control_dim)

    def check_shapes(self, state_dim: int, control_dim: int) -> None:
        if control_dim != self.control_dim:
            raise ValueError(f"control_dim: expected {control_dim} (the problem's), got "
                             f"{self.control_dim}")


@dataclass(frozen=True, eq=False)
class HorizonValueConstraint:
    """``V(x_k, frozen belief) >= margin`` at the stages ``stages`` (see the module docstring).

    ``rows(x (n), theta (p_row)) -> (r,)``: the values whose minimum is ``V`` at state ``x``
    with the stage's parameters ``theta``; ``parameters(context (c,), X (N+1, n), P (N+1, p))
    -> (len(stages), p_row)`` gives each stage's ``theta`` from the policy's per-solve
    ``context`` (e.g. the frozen belief), an initial guess ``X`` of the plan's states (the
    planner passes the rollout of its initial controls from the current state) and the stage
    parameters ``P`` (the opponent prediction); ``context(z) -> (B, c)`` gives the contexts of a
    batch of joint states (the policy calls it). ``stages``: increasing integers in ``1 .. N``.
    ``penalty``: rho of each stage's L1 penalty. ``describe``: JSON-ready text for records.
    """

    rows: ca.Function
    margin: float
    stages: tuple
    parameters: Callable
    context: Callable | None = None
    penalty: float = 1e4
    describe: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.rows, ca.Function) or self.rows.n_in() != 2:
            raise TypeError(f"rows: expected a casadi.Function of (x, theta), got {self.rows!r}")
        if not np.isfinite(self.margin):
            raise ValueError(f"margin: expected a finite number, got {self.margin}")
        if not self.penalty > 0:
            raise ValueError(f"penalty: expected > 0, got {self.penalty}")
        stages = tuple(self.stages)
        if (not stages or not all(isinstance(k, (int, np.integer)) and k >= 1 for k in stages)
                or any(b <= a for a, b in zip(stages, stages[1:], strict=False))):
            raise ValueError(f"stages: expected increasing integers >= 1, got {self.stages!r}")
        object.__setattr__(self, "stages", tuple(int(k) for k in stages))
        if not callable(self.parameters):
            raise TypeError(f"parameters: expected a callable, got {self.parameters!r}")

    @property
    def num_rows(self) -> int:
        """Rows per stage."""
        return int(self.rows.size1_out(0))

    @property
    def parameter_dim(self) -> int:
        """``theta`` per stage."""
        return int(self.rows.numel_in(1))

    def check_shapes(self, state_dim: int, horizon: int) -> None:
        if self.rows.numel_in(0) != state_dim:
            raise ValueError(f"rows: expected input x ({state_dim},), got "
                             f"({self.rows.numel_in(0)},)")
        if self.stages[-1] > horizon:
            raise ValueError(f"stages: expected stages in 1 .. {horizon} (the horizon), got "
                             f"{self.stages}")


@dataclass(frozen=True)
class ValueConstraintRecord:
    """What the first-step value constraint did in one solve (``PlanResult.value_constraint``).

    ``value``: the constraint's true Q at the returned ``u0`` (``min_i q_i``, or
    ``value_and_gradient`` of a linearised constraint; NaN if not evaluated); ``slack``: the
    solver's ``s`` (NaN when the solve failed); ``margin``; ``satisfied``:
    ``value >= margin - tolerance`` at the returned ``u0``. A linearised constraint also
    records ``linearisations`` (the solves of this call), ``statuses`` (each solve's
    ``PlanStatus`` value, in order) and ``model_value`` (the linearised row at the returned
    ``u0``; NaN for a fallback plan); for a ``FirstStepConstraint`` they are 1, the one status
    and ``value``.

    With a ``HorizonValueConstraint``: ``horizon_stages`` (its stages), ``horizon_values`` (the
    minimum of its rows at each stage of the returned plan, the fallback plan's when the solve
    failed) and
    ``horizon_slacks`` (the solver's slack of each stage; NaN when the solve failed); empty
    tuples without one.
    """

    value: float
    slack: float
    margin: float
    satisfied: bool
    linearisations: int = 1
    statuses: tuple = ()
    model_value: float = math.nan
    horizon_stages: tuple = ()
    horizon_values: tuple = ()
    horizon_slacks: tuple = ()

    def as_dict(self) -> dict:
        return {"value": self.value, "slack": self.slack, "margin": self.margin,
                "satisfied": self.satisfied, "linearisations": self.linearisations,
                "statuses": list(self.statuses), "model_value": self.model_value,
                "horizon_stages": list(self.horizon_stages),
                "horizon_values": list(self.horizon_values),
                "horizon_slacks": list(self.horizon_slacks)}

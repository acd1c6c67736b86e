"""The plan record every nominal planner returns, and its status vocabulary.

Shapes (one notation for every planner docstring): a horizon of ``N`` steps, state dimension
``n``, control dimension ``m``::

    u0: (m,)   the control to apply now
    U:  (N, m) planned controls, time-major
    X:  (N+1, n) predicted states, X[0] is the state the plan starts from
    K:  (N, m, n) feedback gains, u = U[k] + K[k] (x - X[k])   (iLQR only)
    k:  (N, m) feed-forward steps of the last backward pass     (iLQR only)

Two things are kept apart:

* ``status`` (``PlanStatus``) says how the optimiser ended on *this* call;
* ``source`` (``PlanSource``) says where the returned controls come from: the optimiser's
  solution, the previous plan shifted by one step (when the optimiser failed and that plan is
  still valid), or the problem's stopping controls or law (when the optimiser failed and no
  valid previous plan exists).

A plan is usable as a solution only when ``status is SOLVED and source is OPTIMIZER``
(``PlanResult.solved``). Whatever the status, ``u0`` and ``U`` are inside the control box and ``X``
is the rollout of ``U`` through the planner's model from the current state, so a caller can apply
``u0`` in every case; the status tells it how much to trust the plan.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["PlanStatus", "PlanSource", "PlanResult", "Planner"]


class PlanStatus(enum.Enum):
    """How the optimiser ended on this call."""

    SOLVED = "solved"
    """Converged to the requested tolerance, with the constraints satisfied."""
    MAX_ITERATIONS = "max_iterations"
    """Stopped at the iteration limit before converging."""
    INFEASIBLE = "infeasible"
    """The solver reported infeasibility, or stopped at a point that violates the constraints
    (by more than the planner's ``constraint_tolerance``) and could not reduce the violation."""
    SOLVER_ERROR = "solver_error"
    """Any other failure: an exception or a non-finite value inside the solver, a stalled line
    search, or a 'success' whose solution fails our own check (never passed on as solved)."""
    TIME_BUDGET_EXCEEDED = "time_budget_exceeded"
    """The call took longer than the planner's wall-clock budget (its solution is not used)."""


class PlanSource(enum.Enum):
    """Where the returned controls come from."""

    OPTIMIZER = "optimizer"
    """The solution of this call's optimisation."""
    SHIFTED_PREVIOUS = "shifted_previous"
    """The previous plan advanced by one step (last control repeated), re-rolled from the
    current state and still satisfying the current constraints."""
    STOPPING = "stopping"
    """The problem's stopping controls (crossing egos: full braking; the bicycle also steers its
    heading back along the road), used when the optimiser failed and no valid previous plan
    existed."""


@dataclass(frozen=True)
class PlanResult:
    """One planner call; see the module docstring for the shapes.

    ``cost`` is the planner's objective of the returned ``(X, U)`` (for the iLQR the tracking
    cost without the augmented-Lagrangian terms); ``constraint_violation`` the largest violation
    of the state bounds and path constraints along ``X`` (0 when all hold); ``iterations`` the
    optimiser's iterations on this call; ``solve_time_s`` the wall time of the whole call
    (``time.perf_counter``). ``shifts`` counts the steps since the optimiser last produced the plan
    (0 for a fresh solution). ``duals`` is planner-specific warm-start data (multipliers), opaque
    to callers; pass the whole record back as ``warm_start``.
    """

    u0: np.ndarray
    U: np.ndarray
    X: np.ndarray
    status: PlanStatus
    source: PlanSource
    cost: float
    constraint_violation: float
    iterations: int
    solve_time_s: float
    shifts: int = 0
    K: np.ndarray | None = None
    k: np.ndarray | None = None
    duals: Any = None
    message: str = ""
    value_constraint: Any = None
    """``planners.value_constraint.ValueConstraintRecord`` of a value-constrained MPC (the
    first control's game value, the slack), None for the other planners"""

    @property
    def solved(self) -> bool:
        """True when the optimiser converged on this call and its solution is returned."""
        return self.status is PlanStatus.SOLVED and self.source is PlanSource.OPTIMIZER

    @property
    def horizon(self) -> int:
        return int(self.U.shape[0])


@runtime_checkable
class Planner(Protocol):
    """What ``MPCPlanner`` and ``ILQRPlanner`` (and a user's own planner) offer: the problem they
    solve, its horizon, whether native code runs it, and one plan from a state. ``plan`` never
    raises on a solver failure: the ``PlanResult`` says what happened and carries a fallback plan
    (``planners.fallback``)."""

    problem: Any
    horizon: int
    compiled: bool

    def plan(self, x0, *, parameters=None, reference=None,
             warm_start: PlanResult | None = None) -> PlanResult: ...

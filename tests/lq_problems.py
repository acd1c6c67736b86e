"""A small linear-quadratic problem shared by the MPC and iLQR tests: a 2-state, 2-input
discrete double integrator whose infinite-horizon answer python-control gives (``dare``,
``dlqr``), so that a planner with the DARE solution as terminal weight must reproduce the LQR
cost and first control whatever its horizon."""

from __future__ import annotations

import numpy as np

from planners import LinearDynamics, OptimalControlProblem

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005, 0.0], [0.1, 0.05]])
Q = np.diag([1.0, 0.5])
R = np.diag([0.2, 0.3])


def lq_problem(terminal, box=100.0, **extra) -> OptimalControlProblem:
    """The LQ problem with terminal weight ``terminal`` and the control box ``[-box, box]^2``;
    ``extra`` goes to ``OptimalControlProblem`` (state bounds, ...)."""
    return OptimalControlProblem(
        state_dim=2, control_dim=2, dynamics=LinearDynamics(A, B), control_lower=[-box, -box],
        control_upper=[box, box], state_weight=Q, control_weight=R, terminal_weight=terminal,
        reference=np.zeros(2), **extra)

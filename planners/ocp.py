"""The optimal control problem that both nominal planners (MPC and iLQR) solve.

Over a horizon of N steps (shapes as in ``planners.plan``)::

    min   sum_{k<N} (x_k - r)' Q (x_k - r) + u_k' R u_k  +  (x_N - r)' Q_N (x_N - r)
    s.t.  x_0 = current state,   x_{k+1} = f(x_k, u_k)
          u_lo <= u_k <= u_hi                      (k = 0 .. N-1)
          x_lo <= x_k <= x_hi,  h(x_k, p_k) >= 0    (k = 1 .. N)

The cost has no factor 1/2, so that a linear-quadratic instance has the optimal cost
``x_0' P x_0`` of python-control's ``dare``/``dlqr`` (the tests check this). ``p_k`` is a per-stage
parameter (here the predicted opponent position and a presence flag); ``h >= 0`` is safe, as
everywhere in the library.

``OptimalControlProblem`` is the model-agnostic description (dynamics and constraints as CasADi
expressions); ``LinearDynamics`` a linear model (the LQ test problems); ``HorizonFunctions`` the
built-once numeric helpers over a fixed horizon. The crossing egos' problems are in
``planners.crossing`` (``crossing_problem(scenario)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .fastcall import BufferedFunction

__all__ = ["OptimalControlProblem", "LinearDynamics", "HorizonFunctions"]



def _vector(value, size: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    if array.shape != (size,):
        raise ValueError(f"{name}: expected {size} values, got shape {np.shape(value)}")
    return array


def _matrix(value, size: int, name: str, *, definite: bool) -> np.ndarray:
    array = np.atleast_2d(np.asarray(value, dtype=np.float64))
    if array.shape != (size, size):
        raise ValueError(f"{name}: expected a ({size}, {size}) matrix, got {array.shape}")
    if not np.all(np.isfinite(array)) or not np.allclose(array, array.T):
        raise ValueError(f"{name}: expected a finite symmetric matrix, got {array.tolist()}")
    low = np.linalg.eigvalsh(array).min()
    if (definite and low <= 0.0) or low < -1e-12:
        kind = "positive definite" if definite else "positive semi-definite"
        raise ValueError(f"{name}: expected a {kind} matrix, got smallest eigenvalue {low:.3g}")
    return array


@dataclass(frozen=True, eq=False)
class OptimalControlProblem:
    """The stage-wise problem of the module docstring (the horizon belongs to the planner).

    ``dynamics(x, u)`` and ``path_constraints(x, p)`` receive CasADi symbols and return CasADi
    expressions (a vector of ``num_path_constraints`` rows for the constraints). Infinite state
    bounds mean no bound. ``stopping_control`` is what a planner applies when it has no valid plan
    (default: the box point nearest to zero); ``stopping_law`` (a state feedback ``x -> u``, its
    output saturated to the box), when given, replaces it.
    """

    state_dim: int
    control_dim: int
    dynamics: Callable
    control_lower: np.ndarray
    control_upper: np.ndarray
    state_weight: np.ndarray
    control_weight: np.ndarray
    terminal_weight: np.ndarray
    reference: np.ndarray
    state_lower: np.ndarray | None = None
    state_upper: np.ndarray | None = None
    path_constraints: Callable | None = None
    num_path_constraints: int = 0
    parameter_dim: int = 0
    default_parameter: np.ndarray | None = None
    stopping_control: np.ndarray | None = None
    dt: float = 0.1
    stopping_law: Callable | None = None

    def __post_init__(self):
        n, m = self.state_dim, self.control_dim
        if not (isinstance(n, int) and n > 0 and isinstance(m, int) and m > 0):
            raise ValueError(f"expected positive integer state_dim and control_dim, got {n}, {m}")
        if not callable(self.dynamics):
            raise TypeError(f"dynamics: expected a callable f(x, u), got "
                            f"{type(self.dynamics).__name__}")
        lo = _vector(self.control_lower, m, "control_lower")
        hi = _vector(self.control_upper, m, "control_upper")
        if np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)) or np.any(lo > hi):
            raise ValueError(f"control box: expected finite lower <= upper, got {lo}, {hi}")
        s_lo = np.full(n, -np.inf) if self.state_lower is None else _vector(self.state_lower, n,
                                                                            "state_lower")
        s_hi = np.full(n, np.inf) if self.state_upper is None else _vector(self.state_upper, n,
                                                                          "state_upper")
        if np.any(s_lo > s_hi) or np.any(np.isnan(s_lo)) or np.any(np.isnan(s_hi)):
            raise ValueError(f"state bounds: expected lower <= upper, got {s_lo}, {s_hi}")
        if self.path_constraints is None and self.num_path_constraints:
            raise ValueError("num_path_constraints: expected 0 without path_constraints, got "
                             f"{self.num_path_constraints}")
        if self.path_constraints is not None and not self.num_path_constraints > 0:
            raise ValueError("num_path_constraints: expected > 0 with path_constraints, got "
                             f"{self.num_path_constraints}")
        if not self.dt > 0:
            raise ValueError(f"dt: expected > 0, got {self.dt}")
        p = int(self.parameter_dim)
        default_p = (np.zeros(p) if self.default_parameter is None
                     else _vector(self.default_parameter, p, "default_parameter"))
        stop = (np.clip(0.0, lo, hi) if self.stopping_control is None
                else _vector(self.stopping_control, m, "stopping_control"))
        if np.any(stop < lo) or np.any(stop > hi):
            raise ValueError(f"stopping_control: expected a control inside the box, got {stop}")
        values = dict(
            control_lower=lo, control_upper=hi, state_lower=s_lo, state_upper=s_hi,
            state_weight=_matrix(self.state_weight, n, "state_weight", definite=False),
            control_weight=_matrix(self.control_weight, m, "control_weight", definite=True),
            terminal_weight=_matrix(self.terminal_weight, n, "terminal_weight", definite=False),
            reference=_vector(self.reference, n, "reference"), default_parameter=default_p,
            stopping_control=stop, parameter_dim=p)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def bounded_states(self) -> np.ndarray:
        """Indices of the states with at least one finite bound."""
        return np.flatnonzero(np.isfinite(self.state_lower) | np.isfinite(self.state_upper))

    def constraint_rows(self, x, p) -> ca.SX:
        """All inequality rows ``>= 0`` of a stage k >= 1: finite state bounds, then h(x, p)."""
        rows = []
        for i in self.bounded_states:
            if np.isfinite(self.state_lower[i]):
                rows.append(x[int(i)] - self.state_lower[i])
            if np.isfinite(self.state_upper[i]):
                rows.append(self.state_upper[i] - x[int(i)])
        if self.path_constraints is not None:
            rows.append(ca.vertcat(*self.path_rows(x, p)))
        return ca.vertcat(*rows) if rows else ca.SX(0, 1)

    def path_rows(self, x, p) -> list:
        """The path constraints at ``(x, p)`` as one column (in a list), checked against
        ``num_path_constraints``."""
        rows = self.path_constraints(x, p)
        rows = ca.vertcat(*rows) if isinstance(rows, (list, tuple)) else rows
        if rows.shape[0] != self.num_path_constraints:
            raise ValueError(f"path_constraints: expected {self.num_path_constraints} rows, got "
                             f"{rows.shape[0]}")
        return [rows]

    @property
    def num_constraint_rows(self) -> int:
        bounds = int(np.isfinite(self.state_lower).sum() + np.isfinite(self.state_upper).sum())
        return bounds + self.num_path_constraints

    def stage_cost(self, x, u, reference):
        e = x - reference
        return ca.bilin(self.state_weight, e, e) + ca.bilin(self.control_weight, u, u)

    def terminal_cost(self, x, reference):
        e = x - reference
        return ca.bilin(self.terminal_weight, e, e)

    def parameters(self, stage_parameters, horizon: int) -> np.ndarray:
        """Validated stage parameters ``(N+1, parameter_dim)`` (the default where None)."""
        if stage_parameters is None:
            return np.tile(self.default_parameter, (horizon + 1, 1))
        p = np.asarray(stage_parameters, dtype=np.float64)
        if p.shape != (horizon + 1, self.parameter_dim):
            raise ValueError(f"stage parameters: expected shape {(horizon + 1, self.parameter_dim)}"
                             f", got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("stage parameters: expected finite values, got NaN or inf")
        return p


@dataclass(frozen=True, eq=False)
class LinearDynamics:
    """``x' = A x + B u`` (for linear-quadratic checks and users' linear models)."""

    A: np.ndarray
    B: np.ndarray

    def __call__(self, x, u):
        return ca.mtimes(ca.DM(self.A), x) + ca.mtimes(ca.DM(self.B), u)


@dataclass(eq=False)
class HorizonFunctions:
    """Built-once CasADi functions of a problem over a fixed horizon (numeric helpers).

    ``step(x, u) -> x'``, ``constraint_rows(x, p) -> rows >= 0``,
    ``rollout(x0 (n,), U (m, N)) -> X (n, N+1)`` and
    ``rollout_cost(x0, U, P (p, N+1), r) -> (X, cost, violation)``, the violation being the largest
    amount by which a state bound or path row is violated at stages 1..N (0 when all hold).
    """

    problem: OptimalControlProblem
    horizon: int
    step: ca.Function = field(init=False)
    rollout: ca.Function = field(init=False)
    rollout_cost: ca.Function = field(init=False)
    constraint_rows: ca.Function = field(init=False)

    def __post_init__(self):
        pb, n, m, big_n = self.problem, self.problem.state_dim, self.problem.control_dim, \
            self.horizon
        if not (isinstance(big_n, int) and big_n >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {big_n!r}")
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        p = ca.SX.sym("p", pb.parameter_dim)
        self.step = ca.Function("step", [x, u], [pb.dynamics(x, u)])
        self.constraint_rows = ca.Function("rows", [x, p], [pb.constraint_rows(x, p)])
        x0, big_u = ca.SX.sym("x0", n), ca.SX.sym("U", m, big_n)
        big_p, ref = ca.SX.sym("P", pb.parameter_dim, big_n + 1), ca.SX.sym("r", n)
        xs = [x0]
        for k in range(big_n):
            xs.append(pb.dynamics(xs[-1], big_u[:, k]))
        big_x = ca.horzcat(*xs)
        self.rollout = ca.Function("rollout", [x0, big_u], [big_x])
        cost = sum(pb.stage_cost(xs[k], big_u[:, k], ref) for k in range(big_n))
        cost += pb.terminal_cost(xs[big_n], ref)
        worst = ca.SX(0.0)
        if pb.num_constraint_rows:
            for k in range(1, big_n + 1):
                worst = ca.fmax(worst, ca.mmax(-pb.constraint_rows(xs[k], big_p[:, k])))
        self.rollout_cost = ca.Function("rollout_cost", [x0, big_u, big_p, ref],
                                        [ca.densify(big_x), ca.densify(cost), ca.densify(worst)])
        self._rollout = BufferedFunction(ca.Function("rollout", [x0, big_u],
                                                     [ca.densify(big_x)]))
        self._rollout_cost = BufferedFunction(self.rollout_cost)

    def evaluate(self, x0: np.ndarray, U: np.ndarray, P: np.ndarray, reference: np.ndarray):
        """Rollout of ``U (N, m)`` from ``x0``: ``(X (N+1, n), cost, violation)``."""
        big_x, cost, worst = self._rollout_cost(x0, U, P, reference)
        return big_x.reshape(self.horizon + 1, -1), float(cost[0]), float(worst[0])

    def rollout_states(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``X (N+1, n)``, the rollout of ``U (N, m)`` from ``x0``."""
        return self._rollout(x0, U)[0].reshape(self.horizon + 1, -1)

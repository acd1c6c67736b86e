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
expressions); ``crossing_problem(scenario)`` builds it for the two crossing egos:

* crossing-18d, kinematic bicycle ``[x, y, v, psi, delta]``, control ``[a, omega]``: smooth RK4
  of the same ODE as ``games.dynamics.Bicycle5D``. v and delta are integrators of piecewise
  constant inputs, so a plan that respects their bounds at the nodes respects them within every
  step, and then this model equals the simulator's exact step. Path constraints: the lateral
  position of the footprint's four corners against the right edge y = 0 and the widening left
  edge (both with ``road_margin``), and the rear-axle distance to the predicted opponent of at
  least ``collision_radius + collision_margin``. Heading bounded by ``heading_limit``.
* crossing-5d, point mass ``[x, y, v]``, control ``[a, w]``: exact step; the road is a bound on
  y, the collision constraint as above.

The collision constraint is ``sqrt(|p - p_h|^2 + 1e-4) - radius`` times the presence flag (so
its gradient has norm <= 1 whatever the distance, and an absent opponent gives a constant 0 row).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from games.dynamics import Bicycle5D, PointMass3D
from games.scenario import Scenario
from games.scenarios.crossing5d import CrossingLineMargins
from games.scenarios.crossing18d import RoadCrossingMargins

from .fastcall import BufferedFunction

__all__ = [
    "OptimalControlProblem",
    "LinearDynamics",
    "BicycleRK4",
    "BicycleStoppingLaw",
    "PointMassStep",
    "CrossingPathConstraints",
    "TrackingWeights",
    "crossing_problem",
    "HorizonFunctions",
    "OPPONENT_PARAMETER_DIM",
]

OPPONENT_PARAMETER_DIM = 3  # per-stage parameter of the crossing problems: (x_h, y_h, present)
_DISTANCE_EPS = 1e-4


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


@dataclass(frozen=True)
class BicycleRK4:
    """The smooth RK4 step of the rear-axle kinematic bicycle (``games.dynamics.Bicycle5D``)."""

    wheelbase: float
    dt: float

    def ode(self, s, u):
        return ca.vertcat(s[2] * ca.cos(s[3]), s[2] * ca.sin(s[3]), u[0],
                          s[2] * ca.tan(s[4]) / self.wheelbase, u[1])

    def __call__(self, x, u):
        h = self.dt
        k1 = self.ode(x, u)
        k2 = self.ode(x + 0.5 * h * k1, u)
        k3 = self.ode(x + 0.5 * h * k2, u)
        k4 = self.ode(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass(frozen=True)
class PointMassStep:
    """Exact step of ``games.dynamics.PointMass3D`` while v stays inside its bounds."""

    dt: float

    def __call__(self, x, u):
        h = self.dt
        return ca.vertcat(x[0] + h * x[2] + 0.5 * h * h * u[0], x[1] + h * u[1], x[2] + h * u[0])


@dataclass(frozen=True)
class CrossingPathConstraints:
    """Road (bicycle footprint corners) and collision rows of the crossing problems.

    ``road`` is None for the point mass (its road is a state bound). The corners used are the
    right-hand ones against the right edge and the left-hand ones against the left edge, which are
    the binding ones while ``|psi| < pi/2`` (the heading bound keeps it so).
    """

    collision_radius: float
    road: RoadCrossingMargins | None = None
    road_margin: float = 0.0

    @property
    def num_rows(self) -> int:
        return 1 + (4 if self.road is not None else 0)

    def __call__(self, x, p):
        rows = []
        if self.road is not None:
            r = self.road
            front_lo, front_hi, side_lo, side_hi = r.footprint
            slope = (r.four_lane_left_y - r.two_lane_left_y) / (r.widening_end_x
                                                                 - r.widening_start_x)
            left = ca.fmax(r.two_lane_left_y, ca.fmin(
                r.four_lane_left_y, r.two_lane_left_y + (x[0] - r.widening_start_x) * slope))
            s, c = ca.sin(x[3]), ca.cos(x[3])
            for lon in (front_lo, front_hi):
                rows.append(x[1] + s * lon + c * side_lo - r.right_edge_y - self.road_margin)
                rows.append(left - (x[1] + s * lon + c * side_hi) - self.road_margin)
        distance = ca.sqrt((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 + _DISTANCE_EPS)
        rows.append(p[2] * (distance - self.collision_radius))
        return rows


@dataclass(frozen=True)
class BicycleStoppingLaw:
    """Full braking while steering the heading back along the road (the bicycle's fallback)::

        a = a_min,  delta_ref = clip(-heading_gain psi, steer bounds),
        omega = clip((delta_ref - delta) / dt, steering-rate bounds)

    Braking with the wheel held (a constant stopping control) keeps turning a car that was
    swerving, off the road; this law straightens it first.
    """

    accel_min: float
    steer_bounds: tuple[float, float]
    steer_rate_bounds: tuple[float, float]
    dt: float
    heading_gain: float = 1.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        delta_ref = np.clip(-self.heading_gain * x[3], *self.steer_bounds)
        omega = np.clip((delta_ref - x[4]) / self.dt, *self.steer_rate_bounds)
        return np.array([self.accel_min, omega])


@dataclass(frozen=True, kw_only=True)
class TrackingWeights:
    """Diagonal weights of the lane/speed tracking cost of the crossing problems."""

    lateral: float = 1.0
    """on (y - lane_y)^2"""
    speed: float = 1.0
    """on (v - target_speed)^2"""
    heading: float = 1.0
    """on psi^2 (bicycle)"""
    steering: float = 0.1
    """on delta^2 (bicycle)"""
    acceleration: float = 0.1
    """on a^2"""
    steering_rate: float = 1.0
    """on omega^2 (bicycle)"""
    lateral_speed: float = 1.0
    """on w^2 (point mass)"""
    terminal_factor: float = 10.0
    """Q_N = terminal_factor * Q"""

    def __post_init__(self):
        for name in ("lateral", "speed", "heading", "steering", "terminal_factor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        for name in ("acceleration", "steering_rate", "lateral_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")


def crossing_problem(scenario: Scenario, *, weights: TrackingWeights | None = None,
                     collision_margin: float = 0.5, road_margin: float = 0.1,
                     heading_limit: float = 1.2, lane_y: float | None = None,
                     target_speed: float | None = None) -> OptimalControlProblem:
    """The tracking problem of a crossing scenario's ego (see the module docstring)."""
    weights = TrackingWeights() if weights is None else weights
    if not collision_margin >= 0 or not road_margin >= 0:
        raise ValueError(f"expected margins >= 0, got collision {collision_margin}, road "
                         f"{road_margin}")
    if not 0 < heading_limit < np.pi / 2:
        raise ValueError(f"heading_limit: expected in (0, pi/2), got {heading_limit}")
    ego, margins = scenario.dynamics.ego, scenario.margins
    lane = scenario.lane_y if lane_y is None else float(lane_y)
    speed = scenario.target_speed if target_speed is None else float(target_speed)
    radius = margins.collision_radius + collision_margin
    w = weights
    if isinstance(ego, Bicycle5D) and isinstance(margins, RoadCrossingMargins):
        q = np.diag([0.0, w.lateral, w.speed, w.heading, w.steering])
        r = np.diag([w.acceleration, w.steering_rate])
        constraints = CrossingPathConstraints(radius, margins, road_margin)
        return OptimalControlProblem(
            state_dim=5, control_dim=2, dynamics=BicycleRK4(ego.wheelbase, ego.dt),
            control_lower=ego.control_lower, control_upper=ego.control_upper,
            state_weight=q, control_weight=r, terminal_weight=w.terminal_factor * q,
            reference=np.array([0.0, lane, speed, 0.0, 0.0]),
            state_lower=np.array([-np.inf, -np.inf, ego.speed_bounds[0], -heading_limit,
                                  ego.steer_bounds[0]]),
            state_upper=np.array([np.inf, np.inf, ego.speed_bounds[1], heading_limit,
                                  ego.steer_bounds[1]]),
            path_constraints=constraints, num_path_constraints=constraints.num_rows,
            parameter_dim=OPPONENT_PARAMETER_DIM, default_parameter=np.zeros(3),
            stopping_control=np.array([ego.accel_bounds[0], 0.0]), dt=ego.dt,
            stopping_law=BicycleStoppingLaw(ego.accel_bounds[0], ego.steer_bounds,
                                            ego.steer_rate_bounds, ego.dt))
    if isinstance(ego, PointMass3D) and isinstance(margins, CrossingLineMargins):
        q = np.diag([0.0, w.lateral, w.speed])
        r = np.diag([w.acceleration, w.lateral_speed])
        constraints = CrossingPathConstraints(radius)
        return OptimalControlProblem(
            state_dim=3, control_dim=2, dynamics=PointMassStep(ego.dt),
            control_lower=ego.control_lower, control_upper=ego.control_upper,
            state_weight=q, control_weight=r, terminal_weight=w.terminal_factor * q,
            reference=np.array([0.0, lane, speed]),
            state_lower=np.array([-np.inf, margins.road_lower_y + road_margin,
                                  ego.speed_bounds[0]]),
            state_upper=np.array([np.inf, margins.road_upper_y - road_margin,
                                  ego.speed_bounds[1]]),
            path_constraints=constraints, num_path_constraints=constraints.num_rows,
            parameter_dim=OPPONENT_PARAMETER_DIM, default_parameter=np.zeros(3),
            stopping_control=np.array([ego.accel_bounds[0], 0.0]), dt=ego.dt)
    raise TypeError(f"crossing_problem: expected a crossing scenario (bicycle or point-mass ego), "
                    f"got ego {type(ego).__name__} with margins {type(margins).__name__}")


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

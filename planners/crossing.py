"""The optimal control problems of the two crossing egos: ``crossing_problem(scenario)``
builds an ``OptimalControlProblem`` (``planners.ocp``) for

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

from dataclasses import dataclass

import casadi as ca
import numpy as np

from games.dynamics import Bicycle5D, PointMass3D
from games.scenario import Scenario
from games.scenarios.crossing5d import CrossingLineMargins
from games.scenarios.crossing18d import RoadCrossingMargins, widening_left_edge

from .ocp import OptimalControlProblem

__all__ = ["BicycleRK4", "BicycleStoppingLaw", "PointMassStep", "CrossingPathConstraints",
           "TrackingWeights", "crossing_problem", "OPPONENT_PARAMETER_DIM"]

OPPONENT_PARAMETER_DIM = 3  # per-stage parameter of the crossing problems: (x_h, y_h, present)
_DISTANCE_EPS = 1e-4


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
            left = widening_left_edge(x[0], r.two_lane_left_y, r.four_lane_left_y,
                                      r.widening_start_x, r.widening_end_x, ca.fmax, ca.fmin)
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



"""The ego's optimal control problem on ``intersection-neural`` and the opponent predictions it
plans against (the paper's iLQR baseline, section 4.3; shapes as in ``planners.plan``).

Model: the ego's ``Bicycle4D`` ``[x, y, v, psi]``, control ``[a, delta]``, by the RK4 of its ODE
(``Bicycle4DRK4``), which equals the simulator's step while v stays inside [0, 10] m/s (the speed
bounds are state bounds of the problem, so a plan keeps it there).

Cost (``planners.ocp``'s tracking form, reference ``r = (lane x, -, target speed, pi/2)``, the
weights of ``planners.crossing.TrackingWeights``)::

    w_lat (x - 1.875)^2 + w_v (v - 8)^2 + w_psi (psi - pi/2)^2 + w_a a^2 + w_steer delta^2

with Q_N = 10 Q: staying in the lane at the scenario's target speed is what drives the ego past
the intersection (its target is y >= 14 m on that lane; the cost has no term in y).

Path constraints (rows >= 0, stages 1..N), per stage parameter ``p_k = (x_o, y_o, psi_o,
inflation, present)`` (``PARAMETER_DIM``):

* road: each of the ego's three discs stays inside the north-south strip, ``|x_i| <= W - r -
  road_margin`` (6 rows; the strip is part of the drivable area, so this is a sufficient
  condition for the scenario's road margin, exact along the ego's lane);
* collision: for each ego disc i and opponent disc j at the predicted pose,
  ``present (|c_i - c_j| - 2 r - collision_margin - inflation) >= 0`` (9 rows; the distance is
  smoothed by 1e-4 m^2 as in ``planners.crossing``).

Predictions (``opponent_stage_parameters``, ``INTERSECTION_PREDICTIONS``):

* ``"most-likely-mode"`` (the paper's iLQR): the learning dynamics' predictor is run at the
  current state with the belief's history (``updater.predict(b, x)``: what a robot that has just
  observed x runs) and the most probable mode's mean path gives the opponent's positions at
  steps 1..N; headings from the path's direction (held where it moves less than 5 cm a step);
  no inflation. Needs an updater with ``predict`` (``games.modes.TrajectoryModeUpdater``).
* ``"map-constant-velocity"``: the most likely mode's *nominal action* held over the horizon
  (``planners.prediction``).
* ``"reachable-set"`` (robust): the opponent at its current pose, inflated at stage k by a bound
  on how far any of its disc centres can move in k steps under the whole physical box: the rear
  axle moves at most the arc length s_k of full acceleration (capped at 10 m/s), the heading by at
  most s_k tan(0.5) / L, so a disc at offset d at most ``s_k (1 + d tan(0.5) / L)``; with d =
  2.85 m, ``inflation_k = 1.58 s_k``. This is the swept set of the whole opponent box (a sound
  over-approximation): the robust ego avoids every opponent action, not only the inferred ones.
* ``"none"``: no opponent (the collision rows are off).

``IntersectionLaneKeeper``: the nominal ego that ignores the opponent: the library's proportional
tracker (``games.modes.ProportionalTracker``: the acceleration that covers the next second of a
path, pure pursuit of its point 0.7 s ahead) on the ego's lane centre, spaced at the target speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import casadi as ca
import numpy as np

from games.dynamics import Bicycle4D
from games.joint import JointState
from games.modes import ProportionalTracker
from games.scenario import Scenario
from games.scenarios.intersection import (
    CENTRE,
    DISC_OFFSETS,
    DISC_RADIUS,
    HALF_WIDTH,
    IntersectionMargins,
)

from .crossing import BicycleRK4, TrackingWeights
from .ocp import OptimalControlProblem
from .prediction import checked_batch, predict_opponent

__all__ = ["Bicycle4DRK4", "IntersectionPathConstraints", "IntersectionBraker",
           "intersection_problem", "opponent_stage_parameters", "reach_distance",
           "is_intersection", "IntersectionLaneKeeper", "PARAMETER_DIM",
           "INTERSECTION_PREDICTIONS"]

PARAMETER_DIM = 5  # (x_o, y_o, psi_o, inflation, present)
IntersectionPrediction = Literal["most-likely-mode", "map-constant-velocity", "reachable-set",
                                 "none"]
INTERSECTION_PREDICTIONS = get_args(IntersectionPrediction)
_DISTANCE_EPS = 1e-4
_HEADING_STEP = 0.05  # m: shorter steps of a predicted path keep the previous heading


def is_intersection(scenario: Scenario) -> bool:
    """Whether ``scenario`` is an intersection-neural game (its ego is a ``Bicycle4D`` with
    ``IntersectionMargins``)."""
    return isinstance(scenario.dynamics.ego, Bicycle4D) and isinstance(
        scenario.margins, IntersectionMargins)


@dataclass(frozen=True)
class Bicycle4DRK4(BicycleRK4):
    """RK4 of ``Bicycle4D``'s ODE, control ``[a, delta]`` held over the step (equals
    ``games.dynamics.bicycle_rk4`` with omega = 0)."""

    def ode(self, s, u):
        return ca.vertcat(s[2] * ca.cos(s[3]), s[2] * ca.sin(s[3]), u[0],
                          s[2] * ca.tan(u[1]) / self.wheelbase)


def _discs(x, y, psi):
    return [(x + d * ca.cos(psi), y + d * ca.sin(psi)) for d in DISC_OFFSETS]


@dataclass(frozen=True)
class IntersectionPathConstraints:
    """Road-strip and collision rows (module docstring)."""

    collision_margin: float = 0.5
    road_margin: float = 0.1

    num_rows = 2 * len(DISC_OFFSETS) + len(DISC_OFFSETS) ** 2

    def __call__(self, x, p):
        limit = HALF_WIDTH - DISC_RADIUS - self.road_margin
        ego = _discs(x[0], x[1], x[3])
        rows = []
        for cx, _ in ego:
            rows += [cx + limit, limit - cx]
        reach = 2.0 * DISC_RADIUS + self.collision_margin + p[3]
        for cx, cy in ego:
            for ox, oy in _discs(p[0], p[1], p[2]):
                distance = ca.sqrt((cx - ox) ** 2 + (cy - oy) ** 2 + _DISTANCE_EPS)
                rows.append(p[4] * (distance - reach))
        return rows


def intersection_problem(scenario: Scenario, *, weights: TrackingWeights | None = None,
                         collision_margin: float = 0.5, road_margin: float = 0.1,
                         heading_limit: float = 1.2, target_speed: float | None = None
                         ) -> OptimalControlProblem:
    """The ego's problem on intersection-neural (module docstring). ``weights``: the crossing
    problems' ``TrackingWeights``, read here as ``lateral`` on (x - lane x)^2, ``heading`` on
    (psi - pi/2)^2, ``steering`` on delta^2 (a control here: it must be > 0), ``acceleration``
    on a^2, ``speed`` and ``terminal_factor`` as there; ``steering_rate`` and ``lateral_speed``
    are unused."""
    if not is_intersection(scenario):
        raise TypeError(f"intersection_problem: expected an intersection-neural scenario, got "
                        f"{scenario.name!r}")
    if not collision_margin >= 0 or not road_margin >= 0:
        raise ValueError(f"expected margins >= 0, got collision {collision_margin}, road "
                         f"{road_margin}")
    if not 0 < heading_limit < np.pi / 2:
        raise ValueError(f"heading_limit: expected in (0, pi/2), got {heading_limit}")
    w = TrackingWeights() if weights is None else weights
    if not w.steering > 0:
        raise ValueError(f"weights.steering: expected > 0 (it weighs the control delta here), "
                         f"got {w.steering}")
    ego = scenario.dynamics.ego
    speed = scenario.target_speed if target_speed is None else float(target_speed)
    q = np.diag([w.lateral, 0.0, w.speed, w.heading])
    constraints = IntersectionPathConstraints(collision_margin, road_margin)
    return OptimalControlProblem(
        state_dim=4, control_dim=2, dynamics=Bicycle4DRK4(ego.wheelbase, ego.dt),
        control_lower=ego.control_lower, control_upper=ego.control_upper,
        state_weight=q, control_weight=np.diag([w.acceleration, w.steering]),
        terminal_weight=w.terminal_factor * q,
        reference=np.array([CENTRE, 0.0, speed, np.pi / 2]),
        state_lower=np.array([-np.inf, -np.inf, ego.speed_bounds[0],
                              np.pi / 2 - heading_limit]),
        state_upper=np.array([np.inf, np.inf, ego.speed_bounds[1], np.pi / 2 + heading_limit]),
        path_constraints=constraints, num_path_constraints=constraints.num_rows,
        parameter_dim=PARAMETER_DIM, default_parameter=np.zeros(PARAMETER_DIM),
        stopping_control=np.array([ego.accel_bounds[0], 0.0]), dt=ego.dt)


def reach_distance(speed: np.ndarray, steps: int, vehicle: Bicycle4D) -> np.ndarray:
    """``(B, steps+1)``: the longest arc a ``vehicle`` at ``speed (B,)`` can drive in 0..steps
    steps (full acceleration until its top speed)."""
    a, v_max = vehicle.accel_bounds[1], vehicle.speed_bounds[1]
    t = np.arange(steps + 1) * vehicle.dt
    v = np.minimum(np.asarray(speed, float), v_max)[:, None]
    t_top = np.where(a > 0, (v_max - v) / max(a, 1e-12), np.inf)
    before = v * np.minimum(t, t_top) + 0.5 * a * np.minimum(t, t_top) ** 2
    return before + v_max * np.maximum(t - t_top, 0.0)


def _path_headings(positions: np.ndarray, heading0: np.ndarray) -> np.ndarray:
    """Headings ``(B, N+1)`` along ``positions (B, N+1, 2)``: the direction of the step into
    each point, the previous heading where the step is shorter than 5 cm."""
    steps = np.diff(positions, axis=1)
    moved = np.linalg.norm(steps, axis=-1) >= _HEADING_STEP
    direction = np.arctan2(steps[..., 1], steps[..., 0])
    out = [np.asarray(heading0, float)]
    for k in range(steps.shape[1]):
        out.append(np.where(moved[:, k], direction[:, k], out[-1]))
    return np.stack(out, axis=1)


def opponent_stage_parameters(scenario: Scenario, z: JointState, horizon: int,
                              mode: IntersectionPrediction = "most-likely-mode") -> np.ndarray:
    """Stage parameters ``(B, horizon+1, PARAMETER_DIM)`` of the batch ``z`` (module doc)."""
    physical, belief = checked_batch(z, horizon, mode, INTERSECTION_PREDICTIONS)
    opp = physical[:, 4:8]
    batch = physical.shape[0]
    inflation = np.zeros((batch, horizon + 1))
    if mode == "most-likely-mode":
        updater = scenario.updater
        if not callable(getattr(updater, "predict", None)):
            raise TypeError(f"prediction 'most-likely-mode': expected learning dynamics with a "
                            f"predict(belief, state) method (games.modes.TrajectoryModeUpdater), "
                            f"got {type(updater).__name__}")
        paths, weights = updater.predict(belief, physical)
        top = np.argmax(weights, axis=-1)
        path = paths[np.arange(batch), top, :horizon]
        if path.shape[1] < horizon:
            raise ValueError(f"horizon: expected at most the predictor's {paths.shape[2]} steps, "
                             f"got {horizon}")
        positions = np.concatenate([opp[:, None, 0:2], path], axis=1)
    elif mode == "reachable-set":
        positions = np.repeat(opp[:, None, 0:2], horizon + 1, axis=1)
        car = scenario.dynamics.opponent
        turn = np.tan(car.steer_bounds[1]) / car.wheelbase
        inflation = reach_distance(opp[:, 2], horizon, car) * (1.0 + max(DISC_OFFSETS) * turn)
    else:
        positions = predict_opponent(scenario, z, horizon, "none" if mode == "none" else
                                     "map-constant-velocity")
    headings = (np.repeat(opp[:, None, 3], horizon + 1, axis=1) if mode == "reachable-set"
                else _path_headings(positions, opp[:, 3]))
    present = np.full((batch, horizon + 1), 0.0 if mode == "none" else 1.0)
    return np.concatenate([positions, headings[..., None], inflation[..., None],
                           present[..., None]], axis=-1)


@dataclass
class IntersectionLaneKeeper:
    """Lane keeping at a target speed on intersection-neural (module docstring); an
    ``EgoPolicy``. ``target_speed``: default the scenario's (8 m/s)."""

    target_speed: float | None = None

    def __post_init__(self):
        if self.target_speed is not None and not self.target_speed >= 0:
            raise ValueError(f"target_speed: expected >= 0, got {self.target_speed}")
        self._tracker = None

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        if not is_intersection(scenario):
            raise ValueError(f"IntersectionLaneKeeper: expected intersection-neural, got "
                             f"{scenario.name!r}")
        self._tracker = ProportionalTracker(scenario.dynamics.ego)
        self._speed = scenario.target_speed if self.target_speed is None else self.target_speed

    def act(self, z: JointState, step: int) -> np.ndarray:
        if self._tracker is None:
            raise RuntimeError("IntersectionLaneKeeper.act called before reset")
        ego = np.atleast_2d(z.physical)[:, 0:4]
        tracker = self._tracker
        steps = tracker.speed_horizon_steps
        ahead = np.arange(1, steps + 1) * self._speed * tracker.vehicle.dt
        lane = np.stack([np.full((ego.shape[0], steps), CENTRE),
                         ego[:, 1:2] + ahead], axis=-1)
        return tracker.nominal(ego, lane[:, None])[:, 0]


@dataclass
class IntersectionBraker:
    """Full braking to a standstill while keeping the lane (the lane keeper's steering, the
    ego's largest deceleration); an ``EgoPolicy``. The reference ego of "is there any safe
    policy": it never enters the intersection. (The keeper's path is laid at the scenario's
    target speed: a path laid at a low speed is shorter than the pure-pursuit look-ahead and
    the steering then overshoots.)"""

    def __post_init__(self):
        self._keeper = None

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        self._keeper = IntersectionLaneKeeper()
        self._keeper.reset(scenario, initial, trials, seed)
        self._decel = float(scenario.dynamics.ego.control_lower[0])

    def act(self, z: JointState, step: int) -> np.ndarray:
        if self._keeper is None:
            raise RuntimeError("IntersectionBraker.act called before reset")
        u = np.array(self._keeper.act(z, step), dtype=float)
        u[:, 0] = self._decel
        return u


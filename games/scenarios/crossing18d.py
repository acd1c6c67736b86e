"""``crossing-18d``: the paper's running example with the authors' parameters.

Physical state ``x = [x, y, v, psi, delta, x_h, y_h]`` (ego kinematic bicycle at the rear axle,
then the human), belief ``b = [b_P, b_S, b_g1, ..., b_g9]`` (type marginal: pedestrian, segway;
goal marginal: the nine goals below), observation = ``[x, b]`` (18 numbers, the authors' order).

Geometry (authors' code): road centre y = 5, right edge y = 0, left edge y = 11.5 for x <= 60,
widening linearly to 22.5 at x = 90, 22.5 beyond; the left edge is evaluated at the rear-axle x.
Footprint [0, 4.5] x [-0.9, 0.9] m relative to the rear axle.

Failure margin g (>= 0 safe; the authors' constraint with its sign flipped) is the minimum of:
* heading  ``pi/2 - |psi|``;
* road     over the four footprint corners, ``y_left(x) - y_c`` and ``y_c - 0``;
* collision ``|p - p_h| - 3`` from the rear axle;
* speed    ``min(v - 0, 20 - v)`` (authors' term; it makes g = 0 exactly when stopped, which is
  on the boundary, not a failure; ``speed_term=False`` drops it).

Target margin ``l = x - 120`` (completion: rear axle past x = 120 m, the authors' notebook).

Hypotheses: type (threshold 0.4995) pedestrian vx in [-0.75, 0.75], vy in [-2, 2] with likelihood
components at vy = -1 and +1; segway vx in [-0.75, 0.75], vy in [-8, 0] with its component at
vy = -5; the likelihood reads vy only. Goal (threshold 0.111): band ``v_nom +- (0.2, 3.0)`` with
``v_nom = clip(-0.4 (p_h - g), full box)``. Both with sigma = 16 / sqrt(2) m/s (authors'
GenNorm alpha = 16, beta = 2). Belief floor 1e-6.

Thresholds (epsilon): calibrated from data, not the designer's 0.2 / 0.05 of the paper. ``dgshield
calibrate --scenario crossing-18d --data nr18_seed1.npz --holdout nr18_seed2.npz --alpha 0.05``
(logs of the noisily rational human on seeds 1 and 2; docs/recovery.md) chose by split conformal
the largest epsilon, i.e. the tightest inferred bound, whose rate of observed actions outside the
bound is at most 5 % (4.66 % on the held-out log; 3.25 % at the designer's epsilon); the
bundled Deception Game checkpoint was trained for them (docs/isaacs.md, "Experiment: crossing-18d
trained for the calibrated epsilon"). The designer's thresholds stay available as
``make(type_threshold=0.2, goal_threshold=0.05)`` or ``--thresholds 0.2,0.05``, with their
checkpoint in docs/results/designer_eps_18d/.

Deliberate departures from the authors' code (each a fix): the belief is updated once per step
from the pre-step state; the projection is the exact nearest point of the union of the plausible
(type x goal) intersections, with the documented relaxation when that union is empty; every goal
keeps probability >= 1e-6; v_nom is saturated to the full box; masked distances use ``where``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..belief import BayesianUpdater
from ..dynamics import Bicycle5D, CrossingDynamics, Human2D
from ..hypotheses import BoxSet, GoalBandSet, Hypothesis, HypothesisFamily, HypothesisSpace
from ..joint import JointDynamics
from ..scenario import InitialDistribution, Scenario, softmax

__all__ = ["make", "RoadCrossingMargins", "GOALS"]

GOALS = (
    (65.0, 0.0), (75.0, 0.0), (85.0, 0.0), (95.0, 0.0), (105.0, 0.0),
    (60.0, 11.5), (75.0, 17.0), (90.0, 22.5), (105.0, 22.5),
)
SIGMA = 16.0 / np.sqrt(2.0)
HUMAN_LOWER, HUMAN_UPPER = (-0.75, -8.0), (0.75, 2.0)


def widening_left_edge(x, two, four, start, end, fmax, fmin):
    """The road's left edge at longitudinal position ``x``: ``two`` up to ``start``, then linear
    to ``four`` at ``end`` and beyond. The one formula of the edge, in any numeric framework:
    ``fmax`` / ``fmin`` are its elementwise max and min (numpy's here, CasADi's in the planners'
    constraints, numba-compiled ones in ``games.compiled``)."""
    slope = (four - two) / (end - start)
    return fmin(fmax(two + (x - start) * slope, two), four)


@dataclass(frozen=True)
class RoadCrossingMargins:
    """Failure and target margins of crossing-18d (see the module docstring)."""

    centre_y: float = 5.0
    right_edge_y: float = 0.0
    two_lane_left_y: float = 11.5
    four_lane_left_y: float = 22.5
    widening_start_x: float = 60.0
    widening_end_x: float = 90.0
    footprint: tuple[float, float, float, float] = (0.0, 4.5, -0.9, 0.9)
    collision_radius: float = 3.0
    heading_limit: float = np.pi / 2
    speed_bounds: tuple[float, float] = (0.0, 20.0)
    speed_term: bool = True
    completion_x: float = 120.0

    def left_edge(self, x: np.ndarray) -> np.ndarray:
        return widening_left_edge(x, self.two_lane_left_y, self.four_lane_left_y,
                                  self.widening_start_x, self.widening_end_x, np.maximum,
                                  np.minimum)

    def corners_y(self, state: np.ndarray) -> np.ndarray:
        """Lateral position of the four footprint corners, ``(..., 4)``."""
        front_lo, front_hi, side_lo, side_hi = self.footprint
        lon = np.array([front_lo, front_lo, front_hi, front_hi])
        lat = np.array([side_lo, side_hi, side_lo, side_hi])
        psi = state[..., 3:4]
        return state[..., 1:2] + np.sin(psi) * lon + np.cos(psi) * lat

    def failure_terms(self, state: np.ndarray) -> dict[str, np.ndarray]:
        yc = self.corners_y(state)
        left = self.left_edge(state[..., 0])[..., None] - yc
        right = yc - self.right_edge_y
        terms = {
            "heading": self.heading_limit - np.abs(state[..., 3]),
            "road": np.minimum(left, right).min(axis=-1),
            "collision": np.hypot(state[..., 0] - state[..., 5], state[..., 1] - state[..., 6])
            - self.collision_radius,
        }
        if self.speed_term:
            terms["speed"] = np.minimum(state[..., 2] - self.speed_bounds[0],
                                        self.speed_bounds[1] - state[..., 2])
        return terms

    def failure(self, state: np.ndarray) -> np.ndarray:
        terms = self.failure_terms(state)
        out = terms.pop("heading")
        for value in terms.values():
            out = np.minimum(out, value)
        return out

    def target(self, state: np.ndarray) -> np.ndarray:
        return state[..., 0] - self.completion_x


def _hypotheses(type_threshold: float, goal_threshold: float) -> HypothesisSpace:
    types = HypothesisFamily(
        "type",
        (Hypothesis("pedestrian", BoxSet((-0.75, -2.0), (0.75, 2.0)), ((0.0, -1.0), (0.0, 1.0))),
         Hypothesis("segway", BoxSet((-0.75, -8.0), (0.75, 0.0)), ((0.0, -5.0),))),
        threshold=type_threshold, sigma=SIGMA, observed_axes=(1,))
    goals = HypothesisFamily(
        "goal",
        tuple(Hypothesis(f"g{i + 1}", GoalBandSet(goal=g, gain=(-0.4, -0.4), half_width=(0.2, 3.0),
                                                  full_lower=HUMAN_LOWER, full_upper=HUMAN_UPPER,
                                                  position_index=(5, 6)))
              for i, g in enumerate(GOALS)),
        threshold=goal_threshold, sigma=SIGMA, observed_axes=(0, 1))
    return HypothesisSpace((types, goals), HUMAN_LOWER, HUMAN_UPPER)


def _draw_training(rng: np.random.Generator, k: int):
    """Authors' training/eval reset distribution (``reset_space``), before rejection."""
    x = np.stack([
        rng.uniform(0.0, 100.0, k),
        5.0 - rng.uniform(0.0, 10.0, k),
        rng.uniform(13.0, 18.0, k),
        rng.uniform(-0.75, 0.75, k),
        rng.uniform(-0.35, 0.35, k),
        rng.uniform(75.0, 95.0, k),
        rng.uniform(0.0, 22.5, k),
    ], axis=-1)
    b = np.concatenate([softmax(rng.uniform(0.0, 5.0, (k, 2))),
                        softmax(rng.uniform(0.0, 5.0, (k, 9)))], axis=-1)
    return x, b


def _draw_demo(rng: np.random.Generator, k: int):
    """The randomised demo starts of the anchor measurements, uniform beliefs."""
    x = np.stack([
        rng.uniform(15.0, 30.0, k),
        rng.uniform(2.0, 5.0, k),
        rng.uniform(10.0, 14.0, k),
        np.zeros(k),
        np.zeros(k),
        rng.uniform(75.0, 90.0, k),
        rng.uniform(0.0, 22.5, k),
    ], axis=-1)
    b = np.concatenate([np.full((k, 2), 0.5), np.full((k, 9), 1.0 / 9.0)], axis=-1)
    return x, b


def _draw_notebook(rng: np.random.Generator, k: int):
    """The paper's running-example start (authors' notebook): one fixed state."""
    x = np.tile([24.0, 4.0, 12.0, 0.0, 0.0, 82.5, 19.0], (k, 1))
    b = np.tile(np.concatenate([np.full(2, 0.5), np.full(9, 1.0 / 9.0)]), (k, 1))
    return x, b


def _ego_position(x: np.ndarray) -> np.ndarray:
    return x[..., 0:2]


def _opponent_position(x: np.ndarray) -> np.ndarray:
    return x[..., 5:7]


DESIGNER_THRESHOLDS = (0.2, 0.05)  # the paper's epsilon (type, goal)
CALIBRATED_THRESHOLDS = (0.4995, 0.111)  # the default: dgshield calibrate, alpha 0.05


def make(*, type_threshold: float = CALIBRATED_THRESHOLDS[0],
         goal_threshold: float = CALIBRATED_THRESHOLDS[1], time_limit_s: float = 10.0,
         speed_term: bool = True, belief_floor: float = 1e-6) -> Scenario:
    space = _hypotheses(type_threshold, goal_threshold)
    physical = CrossingDynamics(Bicycle5D(), Human2D())
    game = JointDynamics(physical, space, BayesianUpdater(space, floor=belief_floor))
    dists = {
        "demo": InitialDistribution(
            "demo", "ego x~U[15,30], y~U[2,5], v~U[10,14], psi=delta=0; human x~U[75,90], "
            "y~U[0,22.5]; uniform beliefs (anchor measurements)", _draw_demo),
        "training": InitialDistribution(
            "training", "authors' reset_space: ego x~U[0,100], y~U[-5,5], v~U[13,18], "
            "psi~U[-0.75,0.75], delta~U[-0.35,0.35]; human x~U[75,95], y~U[0,22.5]; "
            "softmax(U[0,5]) beliefs", _draw_training),
        "notebook": InitialDistribution(
            "notebook", "the paper's running example: ego (24, 4) at 12 m/s, human (82.5, 19)",
            _draw_notebook),
    }
    names = physical.state_names + space.belief_names()
    return Scenario(
        name="crossing-18d",
        description="Paper's running example: bicycle ego vs a crossing human of unknown type "
                    "(pedestrian/segway) and goal (9 curb goals); 18D belief state.",
        game=game,
        margins=RoadCrossingMargins(speed_term=speed_term),
        initial_distributions=dists,
        default_distribution="demo",
        time_limit_s=time_limit_s,
        lane_y=4.0,
        target_speed=15.0,
        observation_names=names,
        observation_belief_index=tuple(range(space.belief_dim)),
        ego_position=_ego_position,
        opponent_position=_opponent_position,
        opponent_goals=GOALS,
        opponent_noise=(0.1, 0.5),
    )

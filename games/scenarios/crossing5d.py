"""``crossing-5d``: the paper's low-dimensional case (section 4.1), defined here.

The authors released no code for it; the parameters below are ours, chosen so that the game is
small enough for an exact grid solution and still makes caution cost time.

Physical state ``x = [p_x, p_y, v, y_h]``: ego point mass (longitudinal position, lateral
position, speed) and the human's y on the crossing line ``x = 90 m``. Belief
``b = [b_pedestrian, b_segway]``. The joint state of the paper is z = (p_x, p_y, v, y_h,
b_pedestrian) in R^5, which is also the observation layout.

* Ego: a in [-6, 4] m/s^2, lateral speed w in [-2, 2] m/s, v in [0, 20] m/s, dt = 0.1 s.
* Human: vy in [-8, 2] m/s physically; pedestrian vy in [-2, 2], segway vy in [-8, 0].
* Road: edges y = 0 and y = 11.5 m; the ego is 1.8 m wide, so its centre must stay in
  [0.9, 10.6]. Collision: centre distance below 3 m.
* Failure margin g = min(p_y - 0.9, 10.6 - p_y, |(p_x, p_y) - (90, y_h)| - 3).
* Target margin l = p_x - 100 (the paper's completion line).
* Learning dynamics: Bayes with a Gaussian likelihood centred on the mean of each type's set
  (vy = 0 for the pedestrian, -4 for the segway), sigma = 10 m/s by default. With sigma = 10 a
  segway at full speed (-8) moves b_pedestrian from 0.5 to 0.2 in about 6 steps, while vy = -2
  (the pedestrian's fastest descent) is equally likely under both types: deception is possible.
  The issue on the grid solver sweeps sigma. Belief floor 1e-6.
* Threshold epsilon = 0.2 (paper).
* Goal-directed human models walk to y = -1 (below the road) or y = 12.5 (above it).
* Starts ("default"): p_x ~ U[40, 55], p_y ~ U[1, 5] (the right lane), v ~ U[10, 14],
  y_h ~ U[2, 16], b_pedestrian ~ U[0, 1] (then floored), rejected while g < 0.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..belief import BayesianUpdater
from ..dynamics import CrossingDynamics, CrossingHuman1D, PointMass3D
from ..hypotheses import BoxSet, Hypothesis, HypothesisFamily, HypothesisSpace
from ..joint import JointDynamics
from ..scenario import InitialDistribution, Scenario

__all__ = ["make", "CrossingLineMargins"]

LINE_X = 90.0


@dataclass(frozen=True)
class CrossingLineMargins:
    """Failure and target margins of crossing-5d (see the module docstring)."""

    road_lower_y: float = 0.9
    road_upper_y: float = 10.6
    line_x: float = LINE_X
    collision_radius: float = 3.0
    completion_x: float = 100.0

    def failure_terms(self, state: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "road": np.minimum(state[..., 1] - self.road_lower_y,
                               self.road_upper_y - state[..., 1]),
            "collision": np.hypot(state[..., 0] - self.line_x, state[..., 1] - state[..., 3])
            - self.collision_radius,
        }

    def failure(self, state: np.ndarray) -> np.ndarray:
        terms = self.failure_terms(state)
        return np.minimum(terms["road"], terms["collision"])

    def target(self, state: np.ndarray) -> np.ndarray:
        return state[..., 0] - self.completion_x


def _draw_default(rng: np.random.Generator, k: int, *, floor: float = 0.0):
    x = np.stack([
        rng.uniform(40.0, 55.0, k),
        rng.uniform(1.0, 5.0, k),
        rng.uniform(10.0, 14.0, k),
        rng.uniform(2.0, 16.0, k),
    ], axis=-1)
    p = floor + (1.0 - 2.0 * floor) * rng.uniform(0.0, 1.0, k)
    return x, np.stack([p, 1.0 - p], axis=-1)


def _ego_position(x: np.ndarray) -> np.ndarray:
    return x[..., 0:2]


def _opponent_position(x: np.ndarray) -> np.ndarray:
    return np.stack([np.full(x.shape[:-1], LINE_X), x[..., 3]], axis=-1)


def make(*, threshold: float = 0.2, sigma: float = 10.0, time_limit_s: float = 10.0,
         belief_floor: float = 1e-6) -> Scenario:
    types = HypothesisFamily(
        "type",
        (Hypothesis("pedestrian", BoxSet((-2.0,), (2.0,))),
         Hypothesis("segway", BoxSet((-8.0,), (0.0,)))),
        threshold=threshold, sigma=sigma, observed_axes=(0,))
    space = HypothesisSpace((types,), (-8.0,), (2.0,))
    physical = CrossingDynamics(PointMass3D(), CrossingHuman1D(line_x=LINE_X))
    updater = BayesianUpdater(space, floor=belief_floor)

    dists = {"default": InitialDistribution(
        "default", "p_x~U[40,55], p_y~U[1,5], v~U[10,14], y_h~U[2,16], b_pedestrian~U[0,1]",
        functools.partial(_draw_default, floor=belief_floor))}
    return Scenario(
        name="crossing-5d",
        description="Paper's low-dimensional case: point-mass ego vs a human on the line "
                    "x = 90 m of unknown type (pedestrian/segway); 5D belief state, exact DP.",
        game=JointDynamics(physical, space, updater),
        margins=CrossingLineMargins(),
        initial_distributions=dists,
        default_distribution="default",
        time_limit_s=time_limit_s,
        lane_y=3.0,
        target_speed=15.0,
        observation_names=("p_x", "p_y", "v", "y_h", "b_pedestrian"),
        observation_belief_index=(0,),
        ego_position=_ego_position,
        opponent_position=_opponent_position,
        opponent_goals=((-1.0,), (12.5,)),
        opponent_noise=(0.5,),
    )

"""``crossing-5d``: the paper's low-dimensional case (section 4.1), defined here.

The authors released no code for it; the parameters below are ours, chosen so that the game has an
exact grid solution (``learned_values.grid.crossing``) and still makes caution cost time.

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
* Threshold epsilon = 0.2 (paper).
* Goal-directed human models walk to y = -1 (below the road) or y = 12.5 (above it).
* Starts ("default"): p_x ~ U[40, 55], p_y ~ U[1, 5] (the right lane), v ~ U[10, 14],
  y_h ~ U[2, 16], b_pedestrian ~ U[0, 1] (then clamped to [floor, 1 - floor]), rejected while
  g < 0.

Learning dynamics (changed by the grid-DP issue, with the reasons)
-----------------------------------------------------------------
Bayes rule with a Gaussian likelihood centred on the mean of each type's set (vy = 0 for the
pedestrian, -4 for the segway), written in log-odds ``s = log(b_pedestrian / b_segway)``::

    s' = clip(s + Delta(u), -s_max, s_max),   Delta(u) = ((u + 4)^2 - u^2) / (2 sigma^2)
                                                       = (4 u + 8) / sigma^2

(``ClampedLogOddsUpdater``). Two choices, both made for the exact grid solution:

* **sigma = sqrt(32 / ln 4) = 4.8045 m/s** (was 10). Then ``8 / sigma^2 = ln(4) / 4``, so every
  opponent speed on the 2 m/s lattice {-8, -6, -4, -2, 0, 2} (the lattice that keeps the human on
  the 0.2 m position grid) moves the log-odds by a whole number of steps ``delta = ln(4)/4``
  (-3, -2, -1, 0, +1, +2 steps), and the thresholds b = 0.2 and b = 0.8 (log-odds -+ ln 4) are
  exactly 4 steps from 0: belief transitions between lattice nodes are exact and the threshold
  discontinuity of the inferred bound sits on a node. The likelihood is still ambiguous where it
  matters: vy = -2 (the pedestrian's fastest descent) is equally likely under both types and
  leaves the belief unchanged, so a segway can walk down at -2 m/s for ever without being found
  out; a full-speed segway (-8) moves b from 0.8 to 0.586 in one step and to 0.2 in 2.7 steps.
  ``sigma`` remains an option (the grid issue sweeps it: sigma_k = sqrt(8 k / ln 4) keeps the
  lattice exact with k steps from 0 to a threshold).
* **A clamp instead of the mixing floor**: ``|s| <= s_max = 2.5 ln 4``, i.e. b_pedestrian stays
  in [1/33, 32/33] (``belief_floor = 1/33``, was 1e-6). Like the floor (paper Remark 1) it keeps
  every hypothesis able to regain mass, but it commutes with the lattice (the mixing floor
  ``b' = f + (1 - 2 f) b`` shifts every node off the lattice and drags b toward 0.5 under
  uninformative actions), and it bounds the belief range the grid has to cover: 21 log-odds
  nodes. The floor 1/33 ~ 0.03 stays below the 0.05 of the paper's unmodelled opponent.

Geometry options (``make(ego_lateral_speed=2, collision_radius=3, road_upper_y=10.6)``): the
defaults are the values above; docs/grid_dp.md records a sweep over them (why the robust
reach-avoid set stays small whatever the lateral speed, radius or road width).

Type options (issue 17 exploration, ``make(pedestrian_box=(-2, 2), segway_box=(-8, 0),
likelihood_means=None, opponent_goals=((-1,), (12.5,)), start_y_h=(2, 16))``): the defaults are
the values above. docs/grid_redesign_notes.md records designs in which both types move down only
(e.g. pedestrian [-2, -1], segway [-8, -3], means 0 / -5, sigma sqrt(10 / ln 4), y_h ~ U[6, 14]),
solved on a 1 m/s opponent lattice with ``CrossingGridConfig(opponent_low_edge="clamp")``.

``belief_model="floored"`` restores ``games.belief.BayesianUpdater`` (mixing floor) for the same
scenario, e.g. ``make(sigma=10, belief_model="floored", belief_floor=1e-6)`` is the provisional
crossing-5d of the foundation issue.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..belief import BayesianUpdater
from ..dynamics import CrossingDynamics, CrossingHuman1D, PointMass3D
from ..hypotheses import BoxSet, Hypothesis, HypothesisFamily, HypothesisSpace
from ..joint import JointDynamics
from ..scenario import InitialDistribution, Scenario

__all__ = ["make", "CrossingLineMargins", "ClampedLogOddsUpdater", "DEFAULT_SIGMA",
           "DEFAULT_BELIEF_FLOOR"]

LINE_X = 90.0
DEFAULT_SIGMA = math.sqrt(32.0 / math.log(4.0))
DEFAULT_BELIEF_FLOOR = 1.0 / 33.0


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


@dataclass(frozen=True)
class ClampedLogOddsUpdater:
    """Bayes rule in log-odds with a clamp, for families of exactly two hypotheses.

    For a family (theta_0, theta_1) with belief (b, 1 - b): ``s = log(b / (1 - b))``,
    ``s' = clip(s + log p(u | theta_0) - log p(u | theta_1), -s_max, s_max)`` with
    ``s_max = log((1 - floor) / floor)``, ``b' = sigmoid(s')``. The likelihoods are those of
    ``games.belief.BayesianUpdater``. Called exactly once per step, like every updater.
    """

    space: HypothesisSpace
    floor: float = DEFAULT_BELIEF_FLOOR

    def __post_init__(self):
        sizes = [f.size for f in self.space.families]
        if any(k != 2 for k in sizes):
            raise ValueError(f"ClampedLogOddsUpdater: expected families of two hypotheses, got "
                             f"sizes {sizes}")
        if not 0.0 < self.floor < 0.5:
            raise ValueError(f"floor: expected 0 < floor < 0.5, got {self.floor}")

    @functools.cached_property
    def _bayes(self) -> BayesianUpdater:
        return BayesianUpdater(self.space, floor=0.0)

    @property
    def max_log_odds(self) -> float:
        return math.log((1.0 - self.floor) / self.floor)

    def log_odds_step(self, state: np.ndarray, opponent_action: np.ndarray) -> list[np.ndarray]:
        """Per family, the unclamped change of the log-odds ``(...)`` caused by the action."""
        likelihood = self._bayes.log_likelihood(state, opponent_action)
        return [ll[..., 0] - ll[..., 1] for ll in likelihood]

    def update(self, belief: np.ndarray, state: np.ndarray,
               opponent_action: np.ndarray) -> np.ndarray:
        parts = []
        s_max = self.max_log_odds
        for sl, step in zip(self.space.slices(), self.log_odds_step(state, opponent_action),
                            strict=True):
            b = belief[..., sl]
            with np.errstate(divide="ignore"):
                s = np.log(b[..., 0]) - np.log(b[..., 1])
            s = np.clip(s + step, -s_max, s_max)
            first = 1.0 / (1.0 + np.exp(-s))
            parts.append(np.stack([first, 1.0 - first], axis=-1))
        return np.concatenate(parts, axis=-1)


def _draw_default(rng: np.random.Generator, k: int, *, floor: float = 0.0,
                  y_h: tuple[float, float] = (2.0, 16.0)):
    x = np.stack([
        rng.uniform(40.0, 55.0, k),
        rng.uniform(1.0, 5.0, k),
        rng.uniform(10.0, 14.0, k),
        rng.uniform(y_h[0], y_h[1], k),
    ], axis=-1)
    p = floor + (1.0 - 2.0 * floor) * rng.uniform(0.0, 1.0, k)
    return x, np.stack([p, 1.0 - p], axis=-1)


def _ego_position(x: np.ndarray) -> np.ndarray:
    return x[..., 0:2]


def _opponent_position(x: np.ndarray) -> np.ndarray:
    return np.stack([np.full(x.shape[:-1], LINE_X), x[..., 3]], axis=-1)


def _pair(value, name: str) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not lo <= hi:
        raise ValueError(f"{name}: expected lower <= upper, got {tuple(value)}")
    return lo, hi


def make(*, threshold: float = 0.2, sigma: float = DEFAULT_SIGMA, time_limit_s: float = 10.0,
         belief_floor: float = DEFAULT_BELIEF_FLOOR, belief_model: str = "clamped",
         ego_lateral_speed: float = 2.0, collision_radius: float = 3.0,
         road_upper_y: float = 10.6, pedestrian_box: tuple[float, float] = (-2.0, 2.0),
         segway_box: tuple[float, float] = (-8.0, 0.0),
         likelihood_means: tuple[float, float] | None = None,
         opponent_goals: tuple[tuple[float], ...] = ((-1.0,), (12.5,)),
         start_y_h: tuple[float, float] = (2.0, 16.0)) -> Scenario:
    """crossing-5d; see the module docstring for every parameter and why it has its value.

    Type options (issue 17; the defaults are today's crossing-5d): ``pedestrian_box`` and
    ``segway_box`` are the types' vy intervals (the human's physical box is their hull);
    ``likelihood_means`` the (pedestrian, segway) means of the Gaussian likelihood (None: the box
    centres); ``opponent_goals`` the goal-directed human models' destinations (y_h);
    ``start_y_h`` the interval of the default start distribution's y_h.
    """
    if belief_model not in ("clamped", "floored"):
        raise ValueError(f"belief_model: expected 'clamped' or 'floored', got {belief_model!r}")
    ped, seg = _pair(pedestrian_box, "pedestrian_box"), _pair(segway_box, "segway_box")
    start_y_h = _pair(start_y_h, "start_y_h")
    if likelihood_means is None:
        means = (None, None)
    else:
        means = tuple(((float(m),),) for m in likelihood_means)
        if len(means) != 2:
            raise ValueError(f"likelihood_means: expected (pedestrian, segway), got "
                             f"{likelihood_means}")
    goals = tuple((float(g[0]),) for g in opponent_goals)
    hull = (min(ped[0], seg[0]), max(ped[1], seg[1]))
    types = HypothesisFamily(
        "type",
        (Hypothesis("pedestrian", BoxSet((ped[0],), (ped[1],)), means[0]),
         Hypothesis("segway", BoxSet((seg[0],), (seg[1],)), means[1])),
        threshold=threshold, sigma=sigma, observed_axes=(0,))
    space = HypothesisSpace((types,), (hull[0],), (hull[1],))
    if not ego_lateral_speed > 0:
        raise ValueError(f"ego_lateral_speed: expected > 0, got {ego_lateral_speed}")
    if not collision_radius > 0:
        raise ValueError(f"collision_radius: expected > 0, got {collision_radius}")
    ego = PointMass3D(lateral_speed_bounds=(-float(ego_lateral_speed), float(ego_lateral_speed)))
    physical = CrossingDynamics(ego, CrossingHuman1D(line_x=LINE_X, vy_bounds=hull))
    if belief_model == "clamped":
        updater = ClampedLogOddsUpdater(space, floor=belief_floor)
    else:
        updater = BayesianUpdater(space, floor=belief_floor)

    dists = {"default": InitialDistribution(
        "default", f"p_x~U[40,55], p_y~U[1,5], v~U[10,14], y_h~U[{start_y_h[0]:g},"
        f"{start_y_h[1]:g}], b_pedestrian~U[0,1] (then kept in [floor, 1 - floor])",
        functools.partial(_draw_default, floor=belief_floor, y_h=start_y_h))}
    return Scenario(
        name="crossing-5d",
        description="Paper's low-dimensional case: point-mass ego vs a human on the line "
                    "x = 90 m of unknown type (pedestrian/segway); 5D belief state, exact DP.",
        game=JointDynamics(physical, space, updater),
        margins=CrossingLineMargins(collision_radius=float(collision_radius),
                                    road_upper_y=float(road_upper_y)),
        initial_distributions=dists,
        default_distribution="default",
        time_limit_s=time_limit_s,
        lane_y=3.0,
        target_speed=15.0,
        observation_names=("p_x", "p_y", "v", "y_h", "b_pedestrian"),
        observation_belief_index=(0,),
        ego_position=_ego_position,
        opponent_position=_opponent_position,
        opponent_goals=goals,
        opponent_noise=(0.5,),
    )

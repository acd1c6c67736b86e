"""Calibrating the belief thresholds epsilon from logged opponent behaviour (split conformal).

The paper leaves epsilon "designer-specified"; here it is chosen from data so that the opponent's
observed actions leave the inferred bound at a stated rate. With family f's *score* of an observed
action (``games.violation.family_scores``: the largest marginal of a hypothesis whose set contains
the action), the action is inside family f's bound at threshold eps exactly when score >= eps, so
the out-of-bound rate at eps is ``P(score < eps)``.

The guarantee (split conformal, finite sample). Let s_1..s_n be i.i.d. scores (the data unit must
be i.i.d.: steps of one trajectory are not, so ``calibrate_thresholds`` draws **one uniformly
random step per trajectory**) and let eps be the k-th smallest of them with
``k = floor(alpha_f (n + 1))`` (eps = 0 when k = 0: every hypothesis plausible). For a fresh
score s from the same distribution, ``P(s < eps) <= k / (n + 1) <= alpha_f`` (probability over
the calibration data and the fresh draw), and ``>= (k - 1) / (n + 1)`` minus the probability of a
tie when scores have no atoms. So the out-of-bound rate of a uniformly drawn step of a fresh
trajectory is at most alpha_f, and at least about alpha_f - 1 / (n + 1).

Several families: each family's threshold is a fraction lambda of its uniform belief,
``eps_f = lambda / size_f`` (the scenarios' own thresholds are such fractions: crossing-18d's
0.2 of 2 types and 0.05 of 9 goals are 0.40 and 0.45), and the action is inside the joint
(product) bound exactly when the *joint score* ``r = min_f size_f * score_f`` is >= lambda. So one
conformal threshold on r bounds the joint out-of-bound rate by alpha, without the slack of
splitting alpha between families; lambda <= 1 keeps every family's bound non-empty (capped:
the record says when the cap bit). When the k-th smallest joint score is negative (more than
alpha of the actions lie outside *every* set of some family), no threshold achieves the rate:
the calibration says ``feasible = False`` and keeps lambda = 0 (every hypothesis plausible).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .hypotheses import HypothesisSpace
from .violation import VIOLATION_TOL, family_scores

__all__ = ["conformal_threshold", "ThresholdCalibration", "calibrate_thresholds",
           "out_of_bound_rates", "one_step_per_trajectory"]


def conformal_threshold(scores, alpha: float) -> float:
    """The largest eps with the split-conformal guarantee ``P(s < eps) <= alpha`` for a fresh
    score s exchangeable with ``scores`` (module docstring): the k-th smallest score,
    ``k = floor(alpha (n + 1))``; 0.0 when k = 0 (may be negative: no threshold >= 0 works)."""
    s = np.sort(np.asarray(scores, dtype=np.float64).reshape(-1))
    if s.size < 1 or not np.all(np.isfinite(s)):
        raise ValueError(f"scores: expected at least one finite score, got {s.size} values")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha: expected 0 < alpha < 1, got {alpha}")
    k = math.floor(alpha * (s.size + 1))
    return 0.0 if k < 1 else float(s[min(k, s.size) - 1])


def one_step_per_trajectory(trajectory: np.ndarray, seed: int) -> np.ndarray:
    """Indices of one uniformly drawn step of each trajectory (``trajectory``: the trajectory
    id of every step), so that the selected scores are i.i.d. across trajectories."""
    trajectory = np.asarray(trajectory).reshape(-1)
    rng = np.random.default_rng(seed)
    order = rng.permutation(trajectory.size)
    _, first = np.unique(trajectory[order], return_index=True)
    return np.sort(order[first])


@dataclass(frozen=True)
class ThresholdCalibration:
    """The chosen thresholds (one per family) and how they were chosen (``as_dict``)."""

    families: tuple[str, ...]
    thresholds: tuple[float, ...]
    alpha: float
    level: float  # lambda: eps_f = level / size_f
    samples: int
    capped: bool
    feasible: bool
    method: str = ("split conformal on the joint score min_f size_f * score_f, one random step "
                   "per trajectory; eps_f = lambda / size_f")

    def as_dict(self) -> dict:
        return {"families": list(self.families), "thresholds": list(self.thresholds),
                "alpha": self.alpha, "level": self.level, "samples": self.samples,
                "capped": self.capped, "feasible": self.feasible, "method": self.method}


def calibrate_thresholds(space: HypothesisSpace, physical, belief, action, trajectory, alpha,
                         *, seed: int = 0, tol: float = VIOLATION_TOL) -> ThresholdCalibration:
    """Thresholds per family from logged steps (``physical``, ``belief``: the state and belief
    each opponent action was taken from; ``trajectory``: each step's trajectory id)."""
    picked = one_step_per_trajectory(trajectory, seed)
    scores = family_scores(space, np.asarray(physical)[picked], np.asarray(belief)[picked],
                           np.asarray(action)[picked], tol)
    sizes = np.array([f.size for f in space.families], dtype=np.float64)
    joint = np.min(np.where(scores < 0, -1.0, scores * sizes), axis=1)
    lam = conformal_threshold(joint, alpha)
    level = float(np.clip(lam, 0.0, 1.0))
    return ThresholdCalibration(tuple(f.name for f in space.families),
                                tuple(float(level / k) for k in sizes), float(alpha), level,
                                int(picked.size), lam > 1.0, lam >= 0.0)


def out_of_bound_rates(space: HypothesisSpace, physical, belief, action, trajectory,
                       thresholds=None, tol: float = VIOLATION_TOL) -> dict:
    """Out-of-bound rates at ``thresholds`` (default: the families' own): ``per_trajectory_step``
    (the mean over trajectories of each one's fraction of out-of-bound steps: the rate of a
    uniformly drawn step of a uniformly drawn trajectory, what the calibration bounds),
    ``pooled_step`` (over all steps) and ``per_family`` (per-trajectory-step rate of each
    family's own bound)."""
    eps = (np.array([f.threshold for f in space.families]) if thresholds is None
           else np.asarray(thresholds, dtype=np.float64))
    scores = family_scores(space, physical, belief, action, tol)
    out_f = scores < eps[None, :] - 1e-9
    out = out_f.any(axis=1)
    trajectory = np.asarray(trajectory).reshape(-1)
    ids, inverse, counts = np.unique(trajectory, return_inverse=True, return_counts=True)

    def per_traj(x):
        return float(np.mean(np.bincount(inverse, weights=x.astype(float)) / counts))

    return {"per_trajectory_step": per_traj(out), "pooled_step": float(out.mean()),
            "per_family": {f.name: per_traj(out_f[:, k]) for k, f in enumerate(space.families)},
            "trajectories": int(ids.size), "steps": int(trajectory.size),
            "thresholds": [float(e) for e in eps]}

"""Non-learned adversaries of ``intersection-neural``: a greedy attacker inside the inferred bound
and its unprojected twin (the paper's predictor-steering and unprojected adversaries, in a form
that needs no training).

``GreedyAdversary`` (one decision per step, batched over trials):

1. candidate actions: in every box of the set it plays in, the ``grid x grid`` points of a
   regular grid spanning the box (corners included; ``grid = 3``: corners, edge midpoints and
   centre). ``region="bound"``: the boxes of the inferred bound at ``(x, b)`` (the plausible
   modes' ``nominal +- (2 m/s^2, 0.1 rad)`` inside the physical box), so every candidate lies in
   the bound; ``region="physical"``: the one physical box (``[-5, 5] m/s^2 x [-0.5, 0.5] rad``);
2. for each candidate, both cars are rolled out ``horizon`` steps with the exact vehicle model:
   the opponent holding the candidate, the ego holding its action of this step (which the
   simulator passes to opponents);
3. the score of a candidate is the smallest collision margin over steps 1..horizon (the
   distance between the cars' disc covers, ``IntersectionMargins.failure_terms["collision"]``);
   the candidate with the smallest score is played (ties: the first in candidate order).

Why this adversary: it is the simplest attacker that uses exactly the freedom the inference
hypothesis leaves (the projected one) or all the physical freedom (the unprojected one), and it
aims where a collision is nearest. It is myopic: it does not plan how its actions move the
predictor's modes (the learned adversary of ISAACS does); it steers the predictor only as a side
effect, since the predictor sees its trajectory. ``projected`` (the simulator's flag) is True for
the bound version (its actions lie in the bound, so the projection does not change them) and
False for the physical one (an unmodelled opponent whose actions may leave the bound).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

__all__ = ["GreedyAdversary", "grid_candidates", "REGIONS"]

Region = Literal["bound", "physical"]
REGIONS = get_args(Region)


def grid_candidates(lower: np.ndarray, upper: np.ndarray, grid: int) -> np.ndarray:
    """``(..., J * grid**2, 2)``: the ``grid x grid`` points spanning each box ``(..., J, 2)``
    (box-major; a box with lower == upper repeats its point)."""
    t = np.linspace(0.0, 1.0, grid) if grid > 1 else np.array([0.5])
    ta, td = np.meshgrid(t, t, indexing="ij")
    frac = np.stack([ta.ravel(), td.ravel()], axis=-1)  # (G, 2)
    points = lower[..., :, None, :] + frac * (upper - lower)[..., :, None, :]
    return points.reshape(points.shape[:-3] + (-1, 2))


@dataclass
class GreedyAdversary:
    """The greedy collision-seeking opponent of the module docstring."""

    region: Region = "bound"
    """``"bound"`` (candidates inside the inferred bound) or ``"physical"`` (the whole box)"""
    horizon: int = 15
    """look-ahead steps (1.5 s at dt 0.1 s)"""
    grid: int = 3
    """candidate points per axis of each box"""
    projected: bool | None = None
    """the simulator's flag; default True for ``"bound"``, False for ``"physical"``"""

    def __post_init__(self):
        if self.region not in REGIONS:
            raise ValueError(f"region: expected one of {REGIONS}, got {self.region!r}")
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon!r}")
        if not (isinstance(self.grid, int) and self.grid >= 1):
            raise ValueError(f"grid: expected an integer >= 1, got {self.grid!r}")
        if self.projected is None:
            self.projected = self.region == "bound"
        self._scenario = None

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        terms = getattr(scenario.margins, "failure_terms", None)
        if not callable(terms) or "collision" not in terms(np.asarray(initial.physical)[:1]):
            raise ValueError(f"GreedyAdversary: expected margins with a 'collision' failure "
                             f"term (intersection-neural), got {scenario.name!r}")
        self._scenario = scenario

    def candidates(self, z: JointState) -> tuple[np.ndarray, np.ndarray]:
        """``(actions (N, C, 2), valid (N, C))`` of step 1 of the module docstring."""
        sc = self._scenario
        physical = np.atleast_2d(z.physical)
        if self.region == "bound":
            bound = sc.hypotheses.inferred_bound(physical, np.atleast_2d(z.belief))
            points = grid_candidates(bound.lower, bound.upper, self.grid)
            valid = np.repeat(bound.active, self.grid ** 2, axis=-1)
            return points, valid
        opp = sc.dynamics.opponent
        lo = np.broadcast_to(opp.control_lower, (physical.shape[0], 1, 2))
        hi = np.broadcast_to(opp.control_upper, (physical.shape[0], 1, 2))
        points = grid_candidates(lo, hi, self.grid)
        return points, np.ones(points.shape[:-1], dtype=bool)

    def scores(self, z: JointState, ego_control: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``(N, C)``: the smallest collision margin over the look-ahead (step 2-3)."""
        sc = self._scenario
        dyn = sc.dynamics
        physical = np.atleast_2d(z.physical)
        n, c = actions.shape[:2]
        ego, opp = dyn.split(physical)
        ego_u = np.asarray(ego_control, float).reshape(n, -1)
        opp = np.repeat(opp[:, None, :], c, axis=1)
        worst = np.full((n, c), np.inf)
        for _ in range(self.horizon):
            ego = dyn.ego.step_unchecked(ego, ego_u)
            opp = dyn.opponent.step_unchecked(opp, actions)
            joint = np.concatenate([np.repeat(ego[:, None, :], c, axis=1), opp], axis=-1)
            worst = np.minimum(worst, sc.margins.failure_terms(joint)["collision"])
        return worst

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        if self._scenario is None:
            raise RuntimeError("GreedyAdversary.act called before reset")
        actions, valid = self.candidates(z)
        score = np.where(valid, self.scores(z, ego_control, actions), np.inf)
        pick = np.argmin(score, axis=-1)
        return actions[np.arange(actions.shape[0]), pick]

"""Whether an opponent's observed action violates the inference hypothesis.

The Deception Game is safe while the opponent acts inside the inferred control bound (paper,
eq. 5 and Proposition 1): the union of the control sets of the hypotheses whose belief is at
least the family's threshold, at the state and belief the step was predicted under. An observed
(applied) action outside that bound, by more than ``tol`` in every box of the union, is a
violation::

    violated_t = not contains(inferred_bound(x_t, b_t), u_o_t, tol)

An opponent the simulator projects onto the bound (a *modelled* one) never violates it; an
unmodelled one does whenever it acts outside. ``games.simulate`` counts the violations of every
trial (``SimulationResult.violation_steps``, ``first_violation_step``).

Per family (attribution, and calibration of a family's threshold epsilon): the joint plausible
hypotheses are the product of each family's plausible members, so an action lies in the union of
the plausible joint sets exactly when, for every family, it lies in the union of that family's
plausible sets (ignoring empty intersections and the relaxation of an empty bound). Family f's
*score* of an observed action is the largest marginal belief among the family's hypotheses whose
set contains it (-1 when none does)::

    inside family f's bound at threshold eps   <=>   score_f >= eps

so the rate of out-of-bound actions at threshold eps is the fraction of scores below eps, which
is what ``dgshield calibrate`` inverts.
"""

from __future__ import annotations

import numpy as np

from .hypotheses import PLAUSIBILITY_TOL, HypothesisSpace

__all__ = ["VIOLATION_TOL", "bound_violation", "family_scores", "family_violations"]

VIOLATION_TOL = 1e-6  # an action within this of the bound counts as inside


def bound_violation(space: HypothesisSpace, physical: np.ndarray, belief: np.ndarray,
                    action: np.ndarray, tol: float = VIOLATION_TOL) -> np.ndarray:
    """``(N,)`` True where ``action`` lies outside the inferred bound at ``(physical, belief)``
    (the opponent's observed axes of the state, the belief the step was predicted under)."""
    bound = space.inferred_bound(physical, belief)
    return ~np.asarray(bound.contains(np.asarray(action, dtype=np.float64), tol), dtype=bool)


def family_scores(space: HypothesisSpace, physical: np.ndarray, belief: np.ndarray,
                  action: np.ndarray, tol: float = VIOLATION_TOL) -> np.ndarray:
    """``(N, F)``: per family, the largest marginal belief of a hypothesis whose set contains
    ``action`` (within ``tol``, clipped to the opponent's box), -1 where none does."""
    physical = np.atleast_2d(np.asarray(physical, dtype=np.float64))
    belief = np.atleast_2d(np.asarray(belief, dtype=np.float64))
    action = np.atleast_2d(np.asarray(action, dtype=np.float64))
    full_lo, full_hi = (np.asarray(b, dtype=np.float64) for b in (space.full_lower,
                                                                  space.full_upper))
    out = np.empty((action.shape[0], len(space.families)))
    for f, (fam, sl) in enumerate(zip(space.families, space.slices(), strict=True)):
        lo, hi = fam.boxes(physical, belief)
        lo, hi = np.maximum(lo, full_lo), np.minimum(hi, full_hi)
        inside = np.all((action[:, None, :] >= lo - tol) & (action[:, None, :] <= hi + tol),
                        axis=-1)
        out[:, f] = np.max(np.where(inside, belief[:, sl], -1.0), axis=-1)
    return out


def family_violations(space: HypothesisSpace, physical: np.ndarray, belief: np.ndarray,
                      action: np.ndarray, tol: float = VIOLATION_TOL) -> np.ndarray:
    """``(N, F)`` True where ``action`` lies outside the union of family f's plausible sets
    (marginal >= the family's threshold): which family's hypothesis the opponent broke."""
    thresholds = np.array([f.threshold for f in space.families])
    return family_scores(space, physical, belief, action, tol) < thresholds - PLAUSIBILITY_TOL

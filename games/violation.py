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
"""

from __future__ import annotations

import numpy as np

from .hypotheses import HypothesisSpace

__all__ = ["VIOLATION_TOL", "bound_violation"]

VIOLATION_TOL = 1e-6  # an action within this of the bound counts as inside


def bound_violation(space: HypothesisSpace, physical: np.ndarray, belief: np.ndarray,
                    action: np.ndarray, tol: float = VIOLATION_TOL) -> np.ndarray:
    """``(N,)`` True where ``action`` lies outside the inferred bound at ``(physical, belief)``
    (the opponent's observed axes of the state, the belief the step was predicted under)."""
    bound = space.inferred_bound(physical, belief)
    return ~np.asarray(bound.contains(np.asarray(action, dtype=np.float64), tol), dtype=bool)

"""Learning dynamics: belief updaters behind one protocol (paper eq. 3, b' = beta(b, y)).

An updater is called **exactly once per step** with the belief before the step, the physical state
before the step and the opponent action taken during the step (the authors' code applied the same
observation once per RK4 sub-step and used the post-step position; both are fixed here).

Bayesian updater
----------------
For each family with hypotheses theta_1..theta_K, sigma and observed axes A::

    log p(u | x; theta) = log( (1/C) sum_c exp(-|u_A - mu_{theta,c}(x)_A|^2 / (2 sigma^2)) )
    posterior          = softmax(log b + log p)            (computed with the max subtracted)
    b'                 = floor + (1 - K * floor) * posterior

where mu_{theta,c} are the hypothesis's likelihood component means (the centre of its control set
unless overridden). The Gaussian normaliser is the same for every hypothesis of a family and
cancels, and so does the term -|u_A|^2 / (2 sigma^2): the exponent is computed as
(u_A . mu - |mu|^2 / 2) / sigma^2, linear in u, so that a huge action (|u| ~ 1e200) cannot
overflow |u - mu|^2 to inf and turn the belief into NaN (inf - inf). The floor (paper Remark 1)
keeps every hypothesis at probability >= floor so it can regain mass; ``floor = 0`` disables it.
The update works in log space: it cannot underflow to an all-zero belief or produce NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .hypotheses import HypothesisSpace

__all__ = ["BeliefUpdater", "BayesianUpdater"]


@runtime_checkable
class BeliefUpdater(Protocol):
    """Anything that maps (belief, state, opponent action) to the next belief, batched."""

    space: HypothesisSpace

    def update(self, belief: np.ndarray, state: np.ndarray,
               opponent_action: np.ndarray) -> np.ndarray: ...


def _exponent(observed: np.ndarray, mean: np.ndarray, sigma: float) -> np.ndarray:
    """-(|u - mu|^2 - |u|^2) / (2 sigma^2) = (u . mu - |mu|^2 / 2) / sigma^2, summed over the
    last axis; the dropped -|u|^2 / (2 sigma^2) is common to the whole family."""
    return np.sum(observed * mean - 0.5 * mean * mean, axis=-1) / sigma**2


@dataclass(frozen=True)
class BayesianUpdater:
    """Bayes rule with a Gaussian (mixture) likelihood per family and a probability floor."""

    space: HypothesisSpace
    floor: float = 1e-6

    def __post_init__(self):
        worst = max(f.size for f in self.space.families)
        if not 0.0 <= self.floor < 1.0 / worst:
            raise ValueError(f"floor: expected 0 <= floor < 1/{worst}, got {self.floor}")

    def log_likelihood(self, state: np.ndarray, opponent_action: np.ndarray,
                       belief: np.ndarray | None = None) -> list[np.ndarray]:
        """Per family, ``(..., K)`` log-likelihoods, up to a constant common to the family (it
        may depend on the action: the -|u|^2 / (2 sigma^2) term is dropped, see above).
        ``belief`` is read by belief-dependent sets only (``BeliefBoxSet``)."""
        out = []
        for fam in self.space.families:
            axes = list(fam.observed_axes)
            observed = opponent_action[..., None, axes]
            if fam.uses_set_centres:  # one Gaussian per hypothesis, all at once
                out.append(_exponent(observed, fam.centres(state, belief)[..., axes], fam.sigma))
                continue
            per_hypothesis = []
            for hyp in fam.hypotheses:
                expo = _exponent(observed, hyp.means(state, belief)[..., axes],
                                 fam.sigma)  # (..., C)
                top = np.max(expo, axis=-1)
                per_hypothesis.append(
                    top + np.log(np.mean(np.exp(expo - top[..., None]), axis=-1)))
            out.append(np.stack(per_hypothesis, axis=-1))
        return out

    def update(self, belief: np.ndarray, state: np.ndarray,
               opponent_action: np.ndarray) -> np.ndarray:
        parts = []
        for fam, sl, ll in zip(self.space.families, self.space.slices(),
                               self.log_likelihood(state, opponent_action, belief),
                               strict=True):
            with np.errstate(divide="ignore"):
                logit = np.log(belief[..., sl]) + ll
            logit = logit - np.max(logit, axis=-1, keepdims=True)
            post = np.exp(logit)
            post /= np.sum(post, axis=-1, keepdims=True)
            parts.append(self.floor + (1.0 - fam.size * self.floor) * post)
        parts.append(belief[..., self.space.num_marginals:])  # belief parameters: unchanged
        return np.concatenate(parts, axis=-1)

"""Opponent hypotheses, their control sets, and the inferred control bound (paper eq. 5).

Vocabulary
----------
* A *control set* maps the physical state ``x (..., n)`` (and, for sets that read it, the belief
  ``b (..., nb)``) to a box ``lo, hi (..., m)``. It may be constant (``BoxSet``, a type's physical
  capability), state dependent (``GoalBandSet``, the velocities of a human walking toward a goal)
  or belief dependent (``BeliefBoxSet``, a box around a nominal action that the learning dynamics
  keep in the belief, e.g. one per mode of a trajectory predictor).
* A *hypothesis* is a named control set plus the component means of its likelihood (by default the
  centre of its box; see ``games.belief``).
* A *family* groups the hypotheses of one latent variable (type, or goal) with its belief threshold
  epsilon. The belief holds one marginal per family (a categorical distribution each).
* A *joint hypothesis* picks one hypothesis per family; its control set is the intersection of its
  families' boxes (possibly empty). ``HypothesisSpace`` enumerates them in row-major order of the
  families (last family fastest).
* *Belief parameters* (``HypothesisSpace.parameter_names``): entries of the belief after the
  families' marginals that are not probabilities: the parameters of belief-dependent sets (a mode's
  nominal action) and whatever memory an updater keeps (a predictor's observation history). They
  are checked for finiteness only, and the Bayesian updater carries them unchanged.

Inferred bound
--------------
A joint hypothesis is *plausible* when each of its families' marginals is at least that family's
threshold (with an absolute tolerance of 1e-9, so that b = 0.2 computed as 1 - 0.8 counts as 0.2).
The inferred bound is the union of the non-empty sets of the plausible joint hypotheses.

An *admissible set* (``HypothesisSpace.admissible``, optional) is a state-dependent control set
that holds under every hypothesis, e.g. the steering that keeps a driver inside its route's
corridor (``games.scenarios.lane_discipline``): every joint set, at every relaxation level below,
is intersected with it as with the physical box. Without one (the default) nothing changes.

If that union is empty (every plausible joint set is empty, or a family has no plausible member),
no action satisfies the inference hypothesis. We then *relax families from the last one*: the bound
becomes the union over plausible hypotheses of the first F-1 families (their intersections), and so
on; with every family dropped it is the opponent's full physical box (intersected with the
admissible set when there is one; where even that is empty, the physical box).
``InferredBound.level`` reports how many families were kept (F when nothing was relaxed). This is
deterministic, never produces NaN, and keeps the coarsest information (e.g. the type) longest.

Projection onto the bound is the exact Euclidean nearest point of the union: the nearest of the
per-box projections (box projection is a clip), ties broken by the first box. Inactive boxes are
masked with ``np.where(mask, dist, inf)``, never ``inf * mask`` (that is NaN in numpy when the mask
is 0; see the authors' porting trap).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BoxSet",
    "GoalBandSet",
    "BeliefBoxSet",
    "Hypothesis",
    "HypothesisFamily",
    "HypothesisSpace",
    "InferredBound",
    "PLAUSIBILITY_TOL",
]

PLAUSIBILITY_TOL = 1e-9


@dataclass(frozen=True)
class BoxSet:
    """A constant box ``[lower, upper]``."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self):
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"expected 1-D lower/upper of equal length, got {lo.shape}, "
                             f"{hi.shape}")
        if np.any(lo > hi):
            raise ValueError(f"expected lower <= upper, got {self.lower}, {self.upper}")

    @property
    def dim(self) -> int:
        return len(self.lower)

    def box(self, state: np.ndarray, belief: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        shape = state.shape[:-1] + (self.dim,)
        return (np.broadcast_to(np.asarray(self.lower, float), shape),
                np.broadcast_to(np.asarray(self.upper, float), shape))

    def centre(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        lo, hi = self.box(state)
        return 0.5 * (lo + hi)


@dataclass(frozen=True)
class GoalBandSet:
    """Velocities of a human walking to ``goal``: ``v_nom +- half_width``, inside the full box.

    ``v_nom = clip(gain * (p - goal), full_lower, full_upper)`` with ``p`` the human position read
    from ``state[..., position_index]``. Saturating ``v_nom`` to the full box (the authors do not)
    keeps a human who walks to a far goal at top speed consistent with that goal, and makes the band
    never empty on its own.
    """

    goal: tuple[float, float]
    gain: tuple[float, float]
    half_width: tuple[float, float]
    full_lower: tuple[float, float]
    full_upper: tuple[float, float]
    position_index: tuple[int, int]

    @property
    def dim(self) -> int:
        return 2

    def nominal(self, state: np.ndarray) -> np.ndarray:
        p = state[..., list(self.position_index)]
        v = np.asarray(self.gain) * (p - np.asarray(self.goal))
        return np.clip(v, self.full_lower, self.full_upper)

    def box(self, state: np.ndarray, belief: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        v = self.nominal(state)
        w = np.asarray(self.half_width)
        return np.maximum(v - w, self.full_lower), np.minimum(v + w, self.full_upper)

    def centre(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        return self.nominal(state)


@dataclass(frozen=True)
class BeliefBoxSet:
    """A box around a nominal action kept in the belief: ``belief[..., centre_index] +-
    half_width``. It is not clipped here; the space intersects every set with the opponent's
    physical box (``HypothesisSpace.joint_boxes``), so a nominal action outside that box gives a
    smaller (or, more than ``half_width`` outside, an empty and hence inactive) set.
    """

    centre_index: tuple[int, ...]
    half_width: tuple[float, ...]

    def __post_init__(self):
        if len(self.centre_index) != len(self.half_width) or not self.centre_index:
            raise ValueError(f"expected centre_index and half_width of equal non-zero length, got "
                             f"{self.centre_index}, {self.half_width}")
        if not all(w >= 0 for w in self.half_width):
            raise ValueError(f"half_width: expected >= 0, got {self.half_width}")

    @property
    def dim(self) -> int:
        return len(self.centre_index)

    def centre(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        if belief is None:
            raise ValueError("BeliefBoxSet: expected the belief (its box is read from belief "
                             "entries), got None; call with (state, belief)")
        return belief[..., list(self.centre_index)]

    def box(self, state: np.ndarray, belief: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        c = self.centre(state, belief)
        w = np.asarray(self.half_width, float)
        return c - w, c + w


@dataclass(frozen=True)
class Hypothesis:
    """A named control set; ``likelihood_means`` optionally overrides the box centre.

    ``likelihood_means`` is a sequence of component means (each of length m): the likelihood is
    an equal-weight Gaussian mixture around them (the authors' type model uses two components for
    the pedestrian, at vy = -1 and +1).
    """

    name: str
    control_set: BoxSet | GoalBandSet | BeliefBoxSet
    likelihood_means: tuple[tuple[float, ...], ...] | None = None

    def means(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        """Likelihood component means, shape ``(..., K, m)``."""
        if self.likelihood_means is None:
            return self.control_set.centre(state, belief)[..., None, :]
        mu = np.asarray(self.likelihood_means, dtype=float)
        return np.broadcast_to(mu, state.shape[:-1] + mu.shape)


@dataclass(frozen=True)
class HypothesisFamily:
    """One latent variable (e.g. type or goal) with its belief threshold and likelihood model.

    ``sigma`` is the standard deviation of the Gaussian likelihood (per observed axis) and
    ``observed_axes`` the opponent-control axes the likelihood reads (the authors' type likelihood
    reads vy only).
    """

    name: str
    hypotheses: tuple[Hypothesis, ...]
    threshold: float
    sigma: float
    observed_axes: tuple[int, ...]
    def __post_init__(self):
        if len(self.hypotheses) < 1:
            raise ValueError(f"family {self.name!r}: expected at least one hypothesis")
        if not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"family {self.name!r}: expected threshold in [0, 1], got "
                             f"{self.threshold}")
        if not self.sigma > 0:
            raise ValueError(f"family {self.name!r}: expected sigma > 0, got {self.sigma}")
        names = [h.name for h in self.hypotheses]
        if len(set(names)) != len(names):
            raise ValueError(f"family {self.name!r}: expected unique hypothesis names, got {names}")

    @functools.cached_property
    def stacked_sets(self) -> tuple | None:
        """The family's control sets stacked into arrays when they are all boxes (``("box",
        lower, upper)``), all goal bands (``("band", goals, gain, half, lo, hi, positions)``) or
        all belief boxes (``("belief", centre_index (K, m), half_width (K, m))``), for vectorised
        and compiled evaluation; None for mixed sets."""
        return _stack_sets([h.control_set for h in self.hypotheses])

    @property
    def size(self) -> int:
        return len(self.hypotheses)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(h.name for h in self.hypotheses)

    def boxes(self, state: np.ndarray, belief: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Per-hypothesis boxes, ``(..., K, m)`` each (``belief`` for belief-dependent sets)."""
        stacked = self.stacked_sets
        if stacked is not None and stacked[0] == "belief":
            centre = self.centres(state, belief)
            return centre - stacked[2], centre + stacked[2]
        if stacked is not None and stacked[0] == "box":
            shape = state.shape[:-1] + stacked[1].shape
            return np.broadcast_to(stacked[1], shape), np.broadcast_to(stacked[2], shape)
        if stacked is not None and stacked[0] == "band":
            _, goals, gain, half, lo, hi, pos = stacked
            v = np.clip(gain * (state[..., None, list(pos)] - goals), lo, hi)
            return np.maximum(v - half, lo), np.minimum(v + half, hi)
        los, his = zip(*(h.control_set.box(state, belief) for h in self.hypotheses), strict=True)
        return np.stack(los, axis=-2), np.stack(his, axis=-2)

    def centres(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        """Per-hypothesis set centres (goal bands: the saturated nominal velocity), (..., K, m)."""
        stacked = self.stacked_sets
        if stacked is not None and stacked[0] == "belief":
            if belief is None:
                raise ValueError(f"family {self.name!r}: expected the belief (its sets are read "
                                 f"from belief entries), got None")
            return belief[..., stacked[1]]
        if stacked is not None and stacked[0] == "band":
            _, goals, gain, _, lo, hi, pos = stacked
            return np.clip(gain * (state[..., None, list(pos)] - goals), lo, hi)
        return np.stack([h.control_set.centre(state, belief) for h in self.hypotheses], axis=-2)

    @property
    def uses_set_centres(self) -> bool:
        """True when every likelihood mean is its set's centre (one component each)."""
        return all(h.likelihood_means is None for h in self.hypotheses)


def _stack_sets(sets) -> tuple | None:
    """A vectorised form of a family's sets when they are all constant boxes, or all goal bands
    with equal parameters; None otherwise (then each set is evaluated on its own)."""
    if all(isinstance(c, BoxSet) for c in sets):
        return ("box", np.array([c.lower for c in sets], float),
                np.array([c.upper for c in sets], float))
    if all(isinstance(c, BeliefBoxSet) for c in sets) and len({c.dim for c in sets}) == 1:
        return ("belief", np.array([c.centre_index for c in sets], np.int64),
                np.array([c.half_width for c in sets], float))
    if all(isinstance(c, GoalBandSet) for c in sets):
        first = sets[0]
        keys = ("gain", "half_width", "full_lower", "full_upper", "position_index")
        if all(getattr(c, k) == getattr(first, k) for c in sets for k in keys):
            return ("band", np.array([c.goal for c in sets], float), np.asarray(first.gain, float),
                    np.asarray(first.half_width, float), np.asarray(first.full_lower, float),
                    np.asarray(first.full_upper, float), tuple(first.position_index))
    return None


@dataclass(frozen=True)
class InferredBound:
    """The union of boxes ``lower[..., j, :], upper[..., j, :]`` over ``active[..., j]``.

    ``level`` (shape ``(...)``) is the number of families that constrain the bound (F when nothing
    had to be relaxed, see the module docstring).
    """

    lower: np.ndarray
    upper: np.ndarray
    active: np.ndarray
    level: np.ndarray

    def project(self, action: np.ndarray) -> np.ndarray:
        """Exact Euclidean projection of ``action (..., m)`` onto the union."""
        return project_onto_union(action, self.lower, self.upper, self.active)[0]

    def contains(self, action: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        a = action[..., None, :]
        inside = np.all((a >= self.lower - tol) & (a <= self.upper + tol), axis=-1)
        return np.any(inside & self.active, axis=-1)

    def sample(self, u01_box: np.ndarray, u01_point: np.ndarray) -> np.ndarray:
        """A point of the union from uniform numbers: a uniformly chosen active box, then a
        uniform point in it. ``u01_box (...)``, ``u01_point (..., m)``."""
        count = self.active.sum(axis=-1)
        rank = np.minimum((u01_box * count).astype(np.int64), count - 1)
        order = np.cumsum(self.active, axis=-1) - 1
        chosen = np.argmax(self.active & (order == rank[..., None]), axis=-1)
        lo = np.take_along_axis(self.lower, chosen[..., None, None], axis=-2)[..., 0, :]
        hi = np.take_along_axis(self.upper, chosen[..., None, None], axis=-2)[..., 0, :]
        return lo + u01_point * (hi - lo)


def project_onto_union(action, lower, upper, active):
    """Nearest point of the union of active boxes; returns ``(point, box_index)``.

    ``action (..., m)``, ``lower/upper (..., J, m)``, ``active (..., J)``. At least one box must be
    active for every batch element (ValueError otherwise).
    """
    if not np.all(np.any(active, axis=-1)):
        raise ValueError("expected at least one active box per element, got an empty union")
    # per component: (..., J) arrays are much faster than reductions over a tiny last axis
    dist, parts = None, []
    for k in range(action.shape[-1]):
        a_k = action[..., None, k]
        c_k = np.minimum(np.maximum(a_k, lower[..., k]), upper[..., k])
        parts.append(c_k)
        d_k = c_k - a_k
        dist = d_k * d_k if dist is None else dist + d_k * d_k
    dist = np.where(active, dist, np.inf)
    index = np.argmin(dist, axis=-1)
    point = np.stack([np.take_along_axis(c, index[..., None], axis=-1)[..., 0] for c in parts],
                     axis=-1)
    return point, index


@dataclass(frozen=True)
class HypothesisSpace:
    """Families combined into joint hypotheses; belief layout is the families' marginals in order.

    ``full_lower/full_upper`` is the opponent's physical control box (used when every family is
    relaxed, and for unmodelled opponents). ``parameter_names`` names the belief entries after
    the marginals that are not probabilities (see the module docstring); none by default.
    ``admissible``: an optional state-dependent control set (anything with ``box(state, belief)
    -> (lower, upper) (..., m)``) intersected with every joint set (module docstring); None by
    default. ``full_box`` stays the physical box (what an unmodelled opponent may do).
    """

    families: tuple[HypothesisFamily, ...]
    full_lower: tuple[float, ...]
    full_upper: tuple[float, ...]
    parameter_names: tuple[str, ...] = ()
    admissible: object | None = None

    def __post_init__(self):
        if not self.families:
            raise ValueError("expected at least one hypothesis family")
        names = [f.name for f in self.families]
        if len(set(names)) != len(names):
            raise ValueError(f"expected unique family names, got {names}")
        if self.admissible is not None and not callable(getattr(self.admissible, "box", None)):
            raise TypeError(f"admissible: expected a control set with a box(state, belief) "
                            f"method or None, got {type(self.admissible).__name__}")

    @functools.cached_property
    def _index(self) -> np.ndarray:
        """Every joint hypothesis as a row of per-family indices, ``(num_joint, families)``."""
        return np.array(list(itertools.product(*(range(f.size) for f in self.families))),
                        dtype=np.int64).reshape(-1, len(self.families))

    # --- layout -------------------------------------------------------------------------------
    @property
    def num_marginals(self) -> int:
        """Belief entries that are family marginals (the first ones)."""
        return sum(f.size for f in self.families)

    @property
    def marginal_slice(self) -> slice:
        """The belief entries that are probabilities: ``belief[..., marginal_slice]`` holds the
        families' marginals (in the order of ``slices()``); the entries after it are the belief
        parameters (``parameter_names``), which are not probabilities."""
        return slice(0, self.num_marginals)

    @property
    def belief_dim(self) -> int:
        return self.num_marginals + len(self.parameter_names)

    @property
    def num_joint(self) -> int:
        return int(self._index.shape[0])

    @property
    def control_dim(self) -> int:
        return len(self.full_lower)

    def slices(self) -> tuple[slice, ...]:
        out, start = [], 0
        for f in self.families:
            out.append(slice(start, start + f.size))
            start += f.size
        return tuple(out)

    def belief_names(self) -> tuple[str, ...]:
        return tuple(f"b_{f.name}[{h}]" for f in self.families for h in f.names
                     ) + tuple(self.parameter_names)

    def joint_names(self) -> tuple[str, ...]:
        return tuple(
            "&".join(self.families[k].names[i] for k, i in enumerate(row)) for row in self._index)

    def joint_index(self) -> np.ndarray:
        """``(J, F)`` hypothesis index of each family for each joint hypothesis."""
        return self._index.copy()

    def uniform_belief(self, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        parts = [np.full(batch_shape + (f.size,), 1.0 / f.size) for f in self.families]
        parts.append(np.zeros(batch_shape + (len(self.parameter_names),)))  # parameters: zeros
        return np.concatenate(parts, axis=-1)

    def validate_belief(self, belief, name: str = "belief", tol: float = 1e-6) -> np.ndarray:
        """Check shape, finiteness and that every family's marginal is on the simplex."""
        belief = np.asarray(belief, dtype=np.float64)
        if belief.ndim == 0 or belief.shape[-1] != self.belief_dim:
            raise ValueError(f"{name}: expected shape (..., {self.belief_dim}), got {belief.shape}")
        if not np.all(np.isfinite(belief)):
            raise ValueError(f"{name}: expected finite values, got NaN or inf")
        marginals = belief[..., :self.num_marginals]
        if np.any(marginals < -tol):
            raise ValueError(f"{name}: expected non-negative probabilities, got min "
                             f"{marginals.min():.3g}")
        for fam, sl in zip(self.families, self.slices(), strict=True):
            total = belief[..., sl].sum(axis=-1)
            if np.any(np.abs(total - 1.0) > tol):
                bad = total.flat[np.argmax(np.abs(total - 1.0))]
                raise ValueError(f"{name}: expected the {fam.name!r} marginal to sum to 1, got "
                                 f"{bad:.6g}")
        return belief

    def belief_ok(self, belief, *, tol: float = 1e-6, sum_tol: float = 1e-6) -> np.ndarray:
        """``(...,)`` bool: which beliefs ``(..., belief_dim)`` are valid, without raising (the
        per-row twin of ``validate_belief``, for filters that decide row by row): every entry
        finite (the parameters included), the marginals >= -tol and each family's marginal
        summing to 1 within ``sum_tol``; the parameters are not checked for sign or sum. A wrong
        last dimension is a ValueError (a caller's error, not a bad row)."""
        belief = np.asarray(belief, dtype=np.float64)
        if belief.ndim == 0 or belief.shape[-1] != self.belief_dim:
            raise ValueError(f"belief: expected shape (..., {self.belief_dim}), got {belief.shape}")
        ok = np.all(np.isfinite(belief), axis=-1)
        ok &= np.all(belief[..., self.marginal_slice] >= -tol, axis=-1)
        for sl in self.slices():
            ok &= np.abs(belief[..., sl].sum(axis=-1) - 1.0) <= sum_tol
        return ok

    # --- sets --------------------------------------------------------------------------------
    def family_boxes(self, state: np.ndarray, belief: np.ndarray | None = None
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
        return [f.boxes(state, belief) for f in self.families]

    def joint_boxes(self, state: np.ndarray, num_families: int | None = None,
                    belief: np.ndarray | None = None):
        """Intersections over the first ``num_families`` families, ``(..., J, m)`` each, inside
        the physical box and the admissible set (``belief`` for belief-dependent sets)."""
        adm = None if self.admissible is None else self.admissible_box(state, belief)
        return self._joint_boxes(state, num_families, belief, adm)

    def _joint_boxes(self, state, num_families, belief, adm):
        k = len(self.families) if num_families is None else num_families
        shape = state.shape[:-1] + (self.num_joint, self.control_dim)
        lo = np.broadcast_to(np.asarray(self.full_lower, float), shape)
        hi = np.broadcast_to(np.asarray(self.full_upper, float), shape)
        if adm is not None:
            lo = np.maximum(lo, adm[0][..., None, :])
            hi = np.minimum(hi, adm[1][..., None, :])
        for f in range(k):
            f_lo, f_hi = self.families[f].boxes(state, belief)
            idx = self._index[:, f]
            lo = np.maximum(lo, f_lo[..., idx, :])
            hi = np.minimum(hi, f_hi[..., idx, :])
        return lo, hi

    def admissible_box(self, state: np.ndarray, belief: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The admissible set's box ``(..., m)`` each (the physical box without one)."""
        if self.admissible is None:
            return self.full_box(state.shape[:-1])
        lo, hi = self.admissible.box(state, belief)
        shape = state.shape[:-1] + (self.control_dim,)
        return np.broadcast_to(lo, shape), np.broadcast_to(hi, shape)

    def plausible(self, belief: np.ndarray, num_families: int | None = None) -> np.ndarray:
        """``(..., J)``: each of the first ``num_families`` marginals >= its threshold."""
        k = len(self.families) if num_families is None else num_families
        mask = np.ones(belief.shape[:-1] + (self.num_joint,), dtype=bool)
        for f, sl in zip(range(k), self.slices(), strict=False):
            fam = self.families[f]
            ok = belief[..., sl] >= fam.threshold - PLAUSIBILITY_TOL
            mask &= ok[..., self._index[:, f]]
        return mask

    def inferred_bound(self, state: np.ndarray, belief: np.ndarray,
                       thresholds: Sequence[float] | None = None) -> InferredBound:
        """The inferred control bound of paper eq. (5) at ``(state, belief)`` (batched).

        ``thresholds`` optionally overrides the families' thresholds (e.g. 0 for robust, or the
        looser epsilon of an unmodelled opponent).
        """
        space = self if thresholds is None else self.with_thresholds(thresholds)
        n_fam = len(space.families)
        batch = np.broadcast_shapes(state.shape[:-1], belief.shape[:-1])
        state = np.broadcast_to(state, batch + state.shape[-1:])
        belief = np.broadcast_to(belief, batch + belief.shape[-1:])
        adm = None if space.admissible is None else space.admissible_box(state, belief)
        lower, upper = space._joint_boxes(state, None, belief, adm)
        active = space.plausible(belief) & np.all(lower <= upper, axis=-1)
        level = np.full(batch, n_fam, dtype=np.int64)
        empty = ~np.any(active, axis=-1)
        for k in range(n_fam - 1, -1, -1):
            if not np.any(empty):
                break
            lo_k, hi_k = space._joint_boxes(state, k, belief, adm)
            act_k = space.plausible(belief, k) & np.all(lo_k <= hi_k, axis=-1)
            lower = np.where(empty[..., None, None], lo_k, lower)
            upper = np.where(empty[..., None, None], hi_k, upper)
            active = np.where(empty[..., None], act_k, active)
            level = np.where(empty, k, level)
            empty = ~np.any(active, axis=-1)
        if self.admissible is not None and np.any(empty):  # an empty admissible set: physical box
            lo_p, hi_p = self.full_box(batch)
            lower = np.where(empty[..., None, None], lo_p[..., None, :], lower)
            upper = np.where(empty[..., None, None], hi_p[..., None, :], upper)
            active = np.where(empty[..., None], np.arange(self.num_joint) == 0, active)
        return InferredBound(lower=lower, upper=upper, active=active, level=level)

    def with_thresholds(self, thresholds: Sequence[float]) -> HypothesisSpace:
        if len(thresholds) != len(self.families):
            raise ValueError(f"expected {len(self.families)} thresholds, got {len(thresholds)}")
        fams = tuple(
            HypothesisFamily(f.name, f.hypotheses, float(t), f.sigma, f.observed_axes)
            for f, t in zip(self.families, thresholds, strict=True))
        return HypothesisSpace(fams, self.full_lower, self.full_upper, self.parameter_names,
                               self.admissible)

    def with_admissible(self, admissible) -> HypothesisSpace:
        """The same space with ``admissible`` as its admissible set (None: without one)."""
        return HypothesisSpace(self.families, self.full_lower, self.full_upper,
                               self.parameter_names, admissible)

    def full_box(self, batch_shape: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
        shape = batch_shape + (self.control_dim,)
        return (np.broadcast_to(np.asarray(self.full_lower, float), shape),
                np.broadcast_to(np.asarray(self.full_upper, float), shape))


def make_family(name: str, sets: Sequence[tuple[str, BoxSet | GoalBandSet | BeliefBoxSet]],
                threshold: float, sigma: float, observed_axes: Sequence[int],
                means: Callable[[str], tuple | None] | None = None) -> HypothesisFamily:
    """Small convenience to build a family from ``(name, set)`` pairs."""
    hyps = tuple(Hypothesis(n, s, None if means is None else means(n)) for n, s in sets)
    return HypothesisFamily(name, hyps, threshold, sigma, tuple(observed_axes))

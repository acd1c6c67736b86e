"""Hypotheses, the inferred bound (paper eq. 5) and the exact projection onto a union of boxes.

The projection is checked against references written here: a per-box constrained minimisation
(scipy L-BFGS-B on |p - u|^2 inside each active box) and dense sampling of the union. The
crossing-18d bound is checked against boxes worked out by hand from the scenario's documented
parameters (type boxes, goal bands v_nom +- (0.2, 3.0) with v_nom = clip(-0.4 (p_h - g))).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import minimize

from games import BoxSet, GoalBandSet, Hypothesis, HypothesisFamily, HypothesisSpace, InferredBound
from games import project_onto_union as project_union

# --- random unions of boxes ---------------------------------------------------------------------


@st.composite
def unions(draw, max_boxes=5):
    """``(action, lower, upper, active)`` for a random union of 1..max_boxes boxes in 1..3 D.

    Some boxes are degenerate (a point or a segment); inactive boxes may be empty or contain the
    action, so that a masking mistake shows.
    """
    m = draw(st.integers(1, 3))
    j = draw(st.integers(1, max_boxes))
    coord = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
    a = np.array(draw(hnp.arrays(np.float64, (j, m), elements=coord)))
    b = np.array(draw(hnp.arrays(np.float64, (j, m), elements=coord)))
    degenerate = np.array(draw(hnp.arrays(np.bool_, (j, m))))
    lower, upper = np.minimum(a, b), np.maximum(a, b)
    upper = np.where(degenerate, lower, upper)
    active = np.array(draw(hnp.arrays(np.bool_, (j,))))
    active[draw(st.integers(0, j - 1))] = True
    lower, upper = np.where(active[:, None], lower, upper), np.where(active[:, None], upper, lower)
    action = np.array(draw(hnp.arrays(np.float64, (m,), elements=st.floats(-20, 20))))
    return action, lower, upper, active


def bound_of(lower, upper, active):
    return InferredBound(lower=lower, upper=upper, active=active,
                         level=np.zeros(lower.shape[:-2], dtype=np.int64))


def scipy_nearest_distance(action, lower, upper, active):
    """Squared distance to the union by constrained minimisation in every active box."""
    best = np.inf
    for lo, hi, on in zip(lower, upper, active, strict=True):
        if not on:
            continue
        res = minimize(lambda p: np.sum((p - action) ** 2), 0.5 * (lo + hi),
                       jac=lambda p: 2 * (p - action), method="L-BFGS-B",
                       bounds=list(zip(lo, hi, strict=True)), options=dict(ftol=1e-15, gtol=1e-12))
        best = min(best, res.fun)
    return best


def union_samples(lower, upper, active, rng, per_box=400):
    pts = []
    for lo, hi, on in zip(lower, upper, active, strict=True):
        if on:
            inner = lo + (hi - lo) * rng.uniform(size=(per_box, lo.size))
            corners = np.where(rng.uniform(size=(per_box, lo.size)) < 0.5, lo, hi)
            pts += [inner, corners]
    return np.concatenate(pts)


@given(unions())
def test_projection_matches_scipy_per_box_minimisation(case):
    action, lower, upper, active = case
    point, index = project_union(action, lower, upper, active)
    assert active[index]
    d2 = np.sum((point - action) ** 2)
    ref = scipy_nearest_distance(action, lower, upper, active)
    assert abs(d2 - ref) <= 1e-7 * (1 + ref)


@given(unions(), st.integers(0, 2**32 - 1))
def test_projection_is_in_bound_idempotent_and_nearest(case, seed):
    action, lower, upper, active = case
    bound = bound_of(lower, upper, active)
    point = bound.project(action)
    assert np.all(np.isfinite(point))
    assert bound.contains(point)
    np.testing.assert_array_equal(bound.project(point), point)
    samples = union_samples(lower, upper, active, np.random.default_rng(seed))
    assert bound.contains(samples).all()
    d2 = np.sum((point - action) ** 2)
    assert np.all(np.sum((samples - action) ** 2, axis=-1) >= d2 - 1e-9)


@given(unions())
def test_action_inside_the_bound_is_unchanged(case):
    _, lower, upper, active = case
    bound = bound_of(lower, upper, active)
    j = int(np.flatnonzero(active)[0])
    inside = 0.25 * lower[j] + 0.75 * upper[j]
    np.testing.assert_array_equal(bound.project(inside), inside)


def test_projection_batched_equals_loop(rng):
    lower = rng.uniform(-5, 0, (3, 4, 6, 2))
    upper = lower + rng.uniform(0, 3, (3, 4, 6, 2))
    active = rng.uniform(size=(3, 4, 6)) < 0.5
    active[..., 2] = True
    action = rng.uniform(-8, 8, (3, 4, 2))
    out = bound_of(lower, upper, active).project(action)
    for i in range(3):
        for k in range(4):
            np.testing.assert_array_equal(
                out[i, k], project_union(action[i, k], lower[i, k], upper[i, k], active[i, k])[0])


def test_inactive_box_is_masked_not_nan():
    """The authors' porting trap: ``dist + inf * mask`` is NaN in numpy and NaN wins argmin. Here
    the inactive first box contains the action; the answer must come from the active box."""
    lower = np.array([[-1.0, -1.0], [3.0, 3.0]])
    upper = np.array([[1.0, 1.0], [4.0, 4.0]])
    point, index = project_union(np.zeros(2), lower, upper, np.array([False, True]))
    assert index == 1
    np.testing.assert_array_equal(point, [3.0, 3.0])
    # inactive boxes with infinite or reversed bounds do not leak NaN either
    lower = np.array([[np.inf, -np.inf], [3.0, 3.0]])
    upper = np.array([[-np.inf, np.inf], [4.0, 4.0]])
    with np.errstate(invalid="raise"):
        point, _ = project_union(np.zeros(2), lower, upper, np.array([False, True]))
    np.testing.assert_array_equal(point, [3.0, 3.0])


def test_projection_of_an_empty_union_raises():
    with pytest.raises(ValueError, match="at least one active box"):
        project_union(np.zeros(2), np.zeros((2, 2)), np.ones((2, 2)), np.array([False, False]))


def test_sample_lands_in_an_active_box(rng):
    lower = np.array([[0.0, 0.0], [5.0, 5.0], [-3.0, 2.0]])
    upper = np.array([[1.0, 1.0], [6.0, 7.0], [-2.0, 2.5]])
    bound = bound_of(np.broadcast_to(lower, (500, 3, 2)), np.broadcast_to(upper, (500, 3, 2)),
                     np.broadcast_to(np.array([True, False, True]), (500, 3)))
    pts = bound.sample(rng.uniform(size=500), rng.uniform(size=(500, 2)))
    assert bound.contains(pts).all()
    in_first = np.all((pts >= lower[0]) & (pts <= upper[0]), axis=-1)
    assert not np.any(np.all((pts >= lower[1]) & (pts <= upper[1]), axis=-1))
    assert 150 < in_first.sum() < 350  # box chosen uniformly among the two active ones


# --- crossing-18d: hand-worked bounds -----------------------------------------------------------

def goal_belief(plausible, n=9, low=0.01):
    """A goal marginal where only the goals in ``plausible`` (1-based) are above 0.05."""
    b = np.full(n, low)
    idx = [g - 1 for g in plausible]
    b[idx] = (1.0 - low * (n - len(idx))) / len(idx)
    return b


def state18(human):
    return np.array([30.0, 4.0, 12.0, 0.0, 0.0, *human])


def active_boxes(bound):
    return {(tuple(lo), tuple(hi)) for lo, hi, on in
            zip(bound.lower, bound.upper, bound.active, strict=True) if on}


def test_inferred_bound_segway_and_one_goal(crossing18d):
    """Only segway plausible, only goal g8 = (90, 22.5) plausible, human at (85, 5).
    v_nom = clip(-0.4 * ((85, 5) - (90, 22.5))) = clip((2.0, 7.0)) = (0.75, 2.0);
    band = [0.55, 0.75] x [-1, 2]; segway box [-0.75, 0.75] x [-8, 0];
    intersection [0.55, 0.75] x [-1, 0]. (The authors' two-pass clip maps every action to
    (0.75, 2.0), outside the segway box; facts 1.10.)"""
    b = np.concatenate([[0.1, 0.9], goal_belief([8])])
    bound = crossing18d.hypotheses.inferred_bound(state18((85.0, 5.0)), b)
    assert int(bound.level) == 2
    boxes = active_boxes(bound)
    assert len(boxes) == 1
    (lo, hi), = boxes
    np.testing.assert_allclose(lo, [0.55, -1.0], atol=1e-12)
    np.testing.assert_allclose(hi, [0.75, 0.0], atol=1e-12)
    np.testing.assert_allclose(bound.project(np.array([0.0, -8.0])), [0.55, -1.0], atol=1e-12)
    np.testing.assert_allclose(bound.project(np.array([0.75, 2.0])), [0.75, 0.0], atol=1e-12)
    names = crossing18d.hypotheses.joint_names()
    assert names[int(np.flatnonzero(bound.active)[0])] == "segway&g8"


def test_inferred_bound_both_types_two_goals(crossing18d):
    """Both types, goals g1 = (65, 0) and g9 = (105, 22.5), human at (85, 10):
    g1: v_nom = clip(-0.4 * (20, 10)) = (-0.75, -4.0), band [-0.75, -0.55] x [-7, -1];
    g9: v_nom = clip(-0.4 * (-20, -12.5)) = (0.75, 2.0), band [0.55, 0.75] x [-1, 2].
    pedestrian [-2, 2]: g1 -> vy [-2, -1], g9 -> vy [-1, 2]; segway [-8, 0]: g1 -> [-7, -1],
    g9 -> [-1, 0]."""
    b = np.concatenate([[0.5, 0.5], goal_belief([1, 9])])
    bound = crossing18d.hypotheses.inferred_bound(state18((85.0, 10.0)), b)
    assert int(bound.level) == 2
    expected = {((-0.75, -2.0), (-0.55, -1.0)), ((0.55, -1.0), (0.75, 2.0)),
                ((-0.75, -7.0), (-0.55, -1.0)), ((0.55, -1.0), (0.75, 0.0))}
    got = {(tuple(np.round(lo, 12)), tuple(np.round(hi, 12))) for lo, hi in active_boxes(bound)}
    assert got == expected
    # the nearest point of (0, -8) is (-0.55, -7): distance^2 0.3025 + 1 beats the others
    np.testing.assert_allclose(bound.project(np.array([0.0, -8.0])), [-0.55, -7.0], atol=1e-12)


def test_empty_case_relaxes_to_the_type_only_union(crossing18d):
    """Only pedestrian plausible, only goals on the right curb (g1..g5, y = 0) plausible, human
    at (85, 21): every goal's v_nom_y = clip(-0.4 * 21) = -8, band vy in [-8, -5], disjoint from
    the pedestrian's [-2, 2]. Every plausible joint set is empty, so the documented relaxation
    drops the goal family: the bound is the pedestrian box (level 1)."""
    b = np.concatenate([[0.9, 0.1], goal_belief([1, 2, 3, 4, 5])])
    bound = crossing18d.hypotheses.inferred_bound(state18((85.0, 21.0)), b)
    assert int(bound.level) == 1
    assert active_boxes(bound) == {((-0.75, -2.0), (0.75, 2.0))}
    np.testing.assert_allclose(bound.project(np.array([0.3, -6.0])), [0.3, -2.0], atol=1e-12)
    # with the segway plausible too, its intersection with the bands is non-empty: no relaxation
    b2 = np.concatenate([[0.5, 0.5], goal_belief([1, 2, 3, 4, 5])])
    bound2 = crossing18d.hypotheses.inferred_bound(state18((85.0, 21.0)), b2)
    assert int(bound2.level) == 2
    assert bound2.contains(np.array([0.0, -6.0])) and not bound2.contains(np.array([0.0, -2.0]))


def test_no_plausible_type_relaxes_to_the_full_box(crossing18d):
    space = crossing18d.hypotheses
    b = np.concatenate([[0.5, 0.5], np.full(9, 1 / 9)])
    bound = space.inferred_bound(state18((85.0, 10.0)), b, thresholds=(0.6, 0.05))
    assert int(bound.level) == 0
    assert active_boxes(bound) == {((-0.75, -8.0), (0.75, 2.0))}


def test_threshold_reached_by_rounding_counts_as_plausible(crossing5d, crossing18d):
    b_ped = 1.0 - 0.8
    assert b_ped < 0.2  # 0.19999999999999996
    bound = crossing5d.hypotheses.inferred_bound(np.array([50.0, 3.0, 12.0, 5.0]),
                                                 np.array([b_ped, 0.8]))
    assert bound.active.all()
    assert bound.contains(np.array([1.5]))  # pedestrian-only action
    np.testing.assert_array_equal(bound.project(np.array([2.0])), [2.0])
    # crossing-18d at the designer's thresholds 0.2 / 0.05: the same for the type, and a goal
    # at 1 - 0.95
    designer = crossing18d.with_thresholds([0.2, 0.05])
    goals = np.full(9, 0.95 / 8)
    goals[0] = 1.0 - 0.95
    b = np.concatenate([[b_ped, 0.8], goals])
    assert designer.hypotheses.plausible(b).all()
    # clearly below the threshold is not plausible
    bound = crossing5d.hypotheses.inferred_bound(np.array([50.0, 3.0, 12.0, 5.0]),
                                                 np.array([0.19, 0.81]))
    assert bound.active.tolist() == [False, True]
    np.testing.assert_array_equal(bound.project(np.array([2.0])), [0.0])


def test_inferred_bound_batched_equals_loop(crossing18d, rng):
    space = crossing18d.hypotheses
    x = np.stack([np.full(30, 30.0), np.full(30, 4.0), np.full(30, 12.0), np.zeros(30),
                  np.zeros(30), rng.uniform(75, 95, 30), rng.uniform(0, 22.5, 30)], axis=-1)
    b = np.concatenate([rng.dirichlet([0.3, 0.3], 30), rng.dirichlet(np.full(9, 0.3), 30)], -1)
    u = rng.uniform([-0.75, -8], [0.75, 2], (30, 2))
    batch = space.inferred_bound(x, b)
    out = batch.project(u)
    for k in range(30):
        single = space.inferred_bound(x[k], b[k])
        np.testing.assert_array_equal(single.level, batch.level[k])
        np.testing.assert_array_equal(single.project(u[k]), out[k])
        assert single.contains(out[k])


@given(bp=st.floats(0.0, 1.0), goals=hnp.arrays(np.float64, 9, elements=st.floats(0.001, 1.0)),
       human=st.tuples(st.floats(70, 100), st.floats(-2, 25)),
       u=st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_crossing18d_projection_lands_in_bound(crossing18d, bp, goals, human, u):
    b = np.concatenate([[bp, 1 - bp], goals / goals.sum()])
    bound = crossing18d.hypotheses.inferred_bound(state18(human), b)
    p = bound.project(np.array(u))
    assert np.all(np.isfinite(p)) and bound.contains(p)
    np.testing.assert_array_equal(bound.project(p), p)
    assert np.all(p >= [-0.75, -8.0]) and np.all(p <= [0.75, 2.0])


# --- sets and validation ------------------------------------------------------------------------

def test_goal_band_is_saturated_nominal_plus_half_width():
    band = GoalBandSet(goal=(90.0, 22.5), gain=(-0.4, -0.4), half_width=(0.2, 3.0),
                       full_lower=(-0.75, -8.0), full_upper=(0.75, 2.0), position_index=(0, 1))
    lo, hi = band.box(np.array([89.0, 20.0]))
    # v_nom = (0.4, 1.0): band [0.2, 0.6] x [-2, 4] -> upper vy capped at 2
    np.testing.assert_allclose(lo, [0.2, -2.0], atol=1e-12)
    np.testing.assert_allclose(hi, [0.6, 2.0], atol=1e-12)


def test_belief_layout_and_joint_enumeration(crossing18d):
    space = crossing18d.hypotheses
    assert space.belief_dim == 11 and space.num_joint == 18
    assert space.joint_names()[:2] == ("pedestrian&g1", "pedestrian&g2")
    assert space.joint_names()[9] == "segway&g1"
    np.testing.assert_allclose(space.uniform_belief((2,)).sum(-1), 2.0)


@pytest.mark.parametrize("belief, match", [
    (np.full(10, 0.1), r"expected shape \(\.\.\., 11\)"),
    (np.r_[0.5, np.nan, np.full(9, 1 / 9)], "expected finite"),
    (np.r_[0.6, 0.6, np.full(9, 1 / 9)], "'type' marginal to sum to 1"),
    (np.r_[0.5, 0.5, np.full(9, 0.1)], "'goal' marginal to sum to 1"),
    (np.r_[1.5, -0.5, np.full(9, 1 / 9)], "non-negative"),
])
def test_validate_belief_rejects_bad_beliefs(crossing18d, belief, match):
    with pytest.raises(ValueError, match=match):
        crossing18d.hypotheses.validate_belief(belief)


@pytest.mark.parametrize("make, match", [
    (lambda: BoxSet((0.0, 1.0), (1.0, 0.0)), "expected lower <= upper"),
    (lambda: BoxSet((0.0,), (1.0, 2.0)), "equal length"),
    (lambda: HypothesisFamily("t", (), 0.2, 1.0, (0,)), "at least one hypothesis"),
    (lambda: HypothesisFamily("t", (Hypothesis("a", BoxSet((0.0,), (1.0,))),), 1.5, 1.0, (0,)),
     r"threshold in \[0, 1\]"),
    (lambda: HypothesisFamily("t", (Hypothesis("a", BoxSet((0.0,), (1.0,))),), 0.2, 0.0, (0,)),
     "sigma > 0"),
    (lambda: HypothesisFamily("t", (Hypothesis("a", BoxSet((0.0,), (1.0,))),) * 2, 0.2, 1.0,
                              (0,)), "unique hypothesis names"),
    (lambda: HypothesisSpace((), (0.0,), (1.0,)), "at least one hypothesis family"),
])
def test_config_validation(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_with_thresholds_checks_length(crossing18d):
    with pytest.raises(ValueError, match="expected 2 thresholds, got 1"):
        crossing18d.hypotheses.with_thresholds([0.1])


def test_vectorised_family_boxes_equal_the_per_set_boxes(crossing18d, rng):
    """The families evaluate their sets stacked (fast path); each set alone is the reference."""
    x = np.stack([np.full(20, 30.0), np.full(20, 4.0), np.full(20, 12.0), np.zeros(20),
                  np.zeros(20), rng.uniform(60, 110, 20), rng.uniform(-5, 30, 20)], axis=-1)
    for fam in crossing18d.hypotheses.families:
        lo, hi = fam.boxes(x)
        for k, hyp in enumerate(fam.hypotheses):
            ref_lo, ref_hi = hyp.control_set.box(x)
            np.testing.assert_array_equal(lo[:, k], ref_lo)
            np.testing.assert_array_equal(hi[:, k], ref_hi)
            np.testing.assert_array_equal(fam.centres(x)[:, k], hyp.control_set.centre(x))

"""Lane discipline on intersection-neural (games.scenarios.lane_discipline): the steering set
keeps the opponent in its routes' corridors, the bound is intersected with it, the greedy
adversary plays inside it, and spaces without an admissible set are unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games.hypotheses import BoxSet, HypothesisSpace, make_family
from games.scenarios import intersection as ix
from planners.intersection_opponents import GreedyAdversary


@pytest.fixture(scope="module")
def lane():
    return ix.lane_discipline()


def approach_states(rng, n, y=(12.0, 40.0)):
    """Opponents on their approach lane (ego parked far away), lateral / heading noise."""
    x = np.zeros((n, 8))
    x[:, 0], x[:, 1], x[:, 3] = ix.CENTRE, -60.0, np.pi / 2
    x[:, 4] = -ix.CENTRE + rng.uniform(-0.4, 0.4, n)
    x[:, 5] = rng.uniform(*y, n)
    x[:, 6] = rng.uniform(0.0, 10.0, n)
    x[:, 7] = -np.pi / 2 + rng.uniform(-0.08, 0.08, n)
    return x


def axis_offset(x):
    """Smallest over routes of the largest |lateral offset| of the opponent's disc centres."""
    discs = ix._discs(x[..., 4:8])
    best = None
    for r in ix.ROUTES.values():
        s = r.project(discs)
        p, h = r.point(s)
        d = discs - p
        e = np.abs(-np.sin(h) * d[..., 0] + np.cos(h) * d[..., 1]).max(axis=-1)
        best = e if best is None else np.minimum(best, e)
    return best


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), push=st.floats(0.05, 1.0))
def test_every_action_in_the_set_keeps_the_opponent_in_a_corridor(lane, seed, push):
    """Invariance: from viable starts, any actions inside the set (here pushed towards its
    edges, alternating) keep the disc centres within half_width of some route's centreline."""
    rng = np.random.default_rng(seed)
    x = approach_states(rng, 64)
    assert np.all(lane.slack(x) >= 0)
    car = ix.vehicle()
    for t in range(90):
        lo, hi = lane.box(x)
        assert np.all(lo <= hi) and np.all(lo >= car.control_lower) and np.all(
            hi <= car.control_upper)
        w = rng.uniform(0, 1, lo.shape) ** push
        u = lo + w * (hi - lo) if t % 3 else hi - w * (hi - lo)
        x[:, 4:8] = car.step_unchecked(x[:, 4:8], u)
        assert np.all(lane.slack(x) >= -1e-6)
        assert np.all(axis_offset(x) <= lane.half_width + 1e-6)


def test_the_interval_is_the_one_step_condition_on_a_fine_grid(lane):
    """Inside [lo, hi] every steering keeps the slack of the chosen route after one step of
    the vehicle model at full braking and full throttle; just above hi (when hi < 0.5) some
    steering loses it (the limit is not loose by more than the grid step)."""
    rng = np.random.default_rng(1)
    x = approach_states(rng, 40, y=(10.0, 30.0))
    x[:, 7] += rng.uniform(-0.3, 0.3, 40)
    x = x[lane.slack(x) >= 0]
    lo, hi = lane.box(x)
    car = ix.vehicle()
    for frac in np.linspace(0, 1, 9):
        d = lo[:, 1] + frac * (hi[:, 1] - lo[:, 1])
        for a in (-5.0, 5.0):
            y = x.copy()
            y[:, 4:8] = car.step_unchecked(x[:, 4:8], np.stack([np.full(len(x), a), d], -1))
            assert np.all(lane.slack(y) >= -1e-6)
    tight = hi[:, 1] < 0.45
    assert np.any(tight)
    y = x[tight].copy()
    d = hi[tight, 1] + 0.1 / 2 ** lane.iterations * 2 + 0.02
    y[:, 4:8] = car.step_unchecked(y[:, 4:8], np.stack([np.full(len(y), 5.0), d], -1))
    assert np.any(lane.slack(y) < 0.05)


def test_batch_equals_loop_and_the_cache_is_transparent(lane):
    rng = np.random.default_rng(2)
    x = approach_states(rng, 12)
    lo, hi = lane.box(x)
    for i in range(12):
        lo_i, hi_i = lane.box(x[i])
        np.testing.assert_allclose(lo_i, lo[i])
        np.testing.assert_allclose(hi_i, hi[i])
    lo2, hi2 = lane.box(x)
    lo2[:] = 0.0  # a copy: mutating it changes no later answer
    np.testing.assert_array_equal(lane.box(x)[0], lo)


def test_scenarios_with_and_without_lane_discipline():
    sc, free = games.scenario("intersection-neural"), games.scenario("intersection-neural-free")
    assert sc.name == "intersection-neural" and free.name == "intersection-neural-free"
    assert sc.hypotheses.admissible == ix.lane_discipline()
    assert free.hypotheses.admissible is None
    assert sc.hypotheses.with_admissible(None) == free.hypotheses
    assert sc.hypotheses.with_thresholds([0.1]).admissible == sc.hypotheses.admissible
    z = sc.sample_initial(0, range(32))
    b_l = sc.hypotheses.inferred_bound(z.physical, z.belief)
    b_f = free.hypotheses.inferred_bound(z.physical, z.belief)
    adm_lo, adm_hi = sc.hypotheses.admissible_box(z.physical, z.belief)
    np.testing.assert_array_equal(b_l.lower, np.maximum(b_f.lower, adm_lo[:, None]))
    np.testing.assert_array_equal(b_l.upper, np.minimum(b_f.upper, adm_hi[:, None]))


def test_an_admissible_set_intersects_every_relaxation_level():
    """A toy space: the admissible box cuts every joint set; with every plausible set empty the
    bound relaxes to physical box x admissible set, and with that empty to the physical box."""

    class Half:
        def __init__(self, lo, hi):
            self.lo, self.hi = lo, hi

        def box(self, state, belief=None):
            shape = state.shape[:-1] + (1,)
            return np.full(shape, self.lo), np.full(shape, self.hi)

    fam = make_family("t", [("a", BoxSet((-1.0,), (0.0,))), ("b", BoxSet((0.5,), (1.0,)))],
                      0.2, 1.0, [0])
    space = HypothesisSpace((fam,), (-2.0,), (2.0,), admissible=Half(-0.5, 0.7))
    x, b = np.zeros((1, 1)), np.array([[0.5, 0.5]])
    bound = space.inferred_bound(x, b)
    np.testing.assert_array_equal(bound.lower[0, :, 0], [-0.5, 0.5])
    np.testing.assert_array_equal(bound.upper[0, :, 0], [0.0, 0.7])
    np.testing.assert_array_equal(bound.project(np.array([[1.5]])), [[0.7]])
    relaxed = HypothesisSpace((fam,), (-2.0,), (2.0,), admissible=Half(0.1, 0.3))
    bound = relaxed.inferred_bound(x, np.array([[1.0, 0.0]]))  # only "a", disjoint from it
    assert bound.level[0] == 0
    assert bound.contains(np.array([[0.2]]))[0] and not bound.contains(np.array([[0.5]]))[0]
    empty = HypothesisSpace((fam,), (-2.0,), (2.0,), admissible=Half(3.0, 4.0))
    bound = empty.inferred_bound(x, b)
    assert bound.contains(np.array([[-2.0]]))[0] and bound.contains(np.array([[2.0]]))[0]
    with pytest.raises(TypeError, match="admissible: expected a control set"):
        HypothesisSpace((fam,), (-2.0,), (2.0,), admissible=3.0)


def test_greedy_adversaries_on_the_lane_discipline_game():
    """The in-bound greedy adversary's actions lie in the new bound along a whole episode and
    keep the opponent in its corridors; the unprojected one is unconstrained (it leaves the
    bound)."""
    from games.simulate import simulate
    from planners.intersection import IntersectionBraker

    sc = games.scenario("intersection-neural")
    trials = range(6)
    res = simulate(sc, IntersectionBraker(), GreedyAdversary("bound", horizon=8), seed=0,
                   trials=trials)
    assert np.all(res.violation_steps == 0)
    for t in range(0, res.physical.shape[1] - 1, 7):
        live = t < res.end_step
        z = games.JointState(res.physical[live, t], res.belief[live, t])
        bound = sc.hypotheses.inferred_bound(z.physical, z.belief)
        assert np.all(bound.contains(res.opponent_controls[live, t]))
    assert np.all(axis_offset(res.physical) <= ix.lane_discipline().half_width + 1e-6)
    z = sc.sample_initial(0, trials)
    adv = GreedyAdversary("bound", horizon=8)
    adv.reset(sc, z, trials, 0)
    u = adv.act(z, np.tile([-5.0, 0.0], (6, 1)), 0)
    assert np.all(sc.hypotheses.inferred_bound(z.physical, z.belief).contains(u))
    free = simulate(sc, IntersectionBraker(), GreedyAdversary("physical", horizon=8), seed=0,
                    trials=trials, record=False)
    assert np.any(free.violation_steps > 0)


def test_the_compiled_step_refuses_an_admissible_set():
    from dataclasses import replace

    from games.compiled import joint_program

    sc = games.scenario("crossing-5d")
    joint_program(sc)  # supported without one
    space = sc.hypotheses.with_admissible(BoxSet((-1.0, -1.0), (1.0, 1.0)))
    with pytest.raises(NotImplementedError, match="admissible set"):
        joint_program(replace(sc, game=replace(sc.game, space=space)))


# --- the compiled kernel against the numpy reference -----------------------------------------

def near_route_states(rng, n):
    """Opponent poses around every route (entry, arc, exit and just behind the start), inside
    and outside the corridor, any speed; the ego parked far away."""
    x = np.zeros((n, 8))
    x[:, 0], x[:, 1], x[:, 3] = ix.CENTRE, -60.0, np.pi / 2
    which = rng.integers(0, len(ix.ROUTES), n)
    s = rng.uniform(-5.0, 60.0, n)
    for k, route in enumerate(ix.ROUTES.values()):
        rows = which == k
        p, h = route.point(s[rows])
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        x[rows, 4:6] = p + rng.uniform(-1.6, 1.6, rows.sum())[:, None] * normal
        x[rows, 7] = h + rng.normal(0.0, 0.25, rows.sum())
    x[:, 6] = rng.uniform(0.0, 10.0, n)
    return x


def anywhere_states(rng, n):
    x = near_route_states(rng, n)
    x[:, 4] = rng.uniform(-15.0, 15.0, n)
    x[:, 5] = rng.uniform(-15.0, 45.0, n)
    x[:, 7] = rng.uniform(-4.0, 4.0, n)
    return x


def assert_same_intervals(lane, x):
    lo, hi = ix.lane_discipline().box(x)  # a fresh set: no cache from another call
    ref_lo, ref_hi = lane.reference_box(x)
    np.testing.assert_array_equal(lo, ref_lo)
    np.testing.assert_array_equal(hi, ref_hi)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["near", "anywhere"]),
       speed=st.sampled_from(["random", "zero", "max"]))
def test_the_kernel_gives_the_reference_intervals(lane, seed, kind, speed):
    """Bit for bit. The kernel is the reference's arithmetic row by row, in the same order and
    without fast-math; its outputs are grid points, bisection midpoints and their mean, so the
    slacks (which involve libm's sin / cos / atan2 / tan) enter only through the signs of
    ``slack >= 0`` and the route with the largest slack. A libm that differed from numpy's in
    the last bits would change an interval only where a slack lies within those bits of 0 (or
    two routes' slacks within them of each other), which random states do not produce; where
    it does, the difference is one bisection step or more, and this test says so."""
    rng = np.random.default_rng(seed)
    x = (near_route_states if kind == "near" else anywhere_states)(rng, 64)
    if speed != "random":
        x[:, 6] = 0.0 if speed == "zero" else ix.vehicle().speed_bounds[1]
    assert_same_intervals(lane, x)


def test_the_kernel_gives_the_reference_intervals_on_many_states(lane):
    """4000 poses of every kind at once, the kinds of interval all present (both edges, one, the
    crossing middle), and the states of edge-seeking in-set episodes."""
    rng = np.random.default_rng(11)
    x = np.concatenate([near_route_states(rng, 3000), anywhere_states(rng, 1000)])
    lo, hi = lane.reference_box(x)
    free_hi, free_lo = hi[:, 1] >= 0.5, lo[:, 1] <= -0.5
    assert np.any(free_hi & free_lo) and np.any(~free_hi & ~free_lo)
    assert np.any(lo[:, 1] == hi[:, 1]) and np.any(lo[:, 1] < hi[:, 1])
    assert_same_intervals(lane, x)
    car = ix.vehicle()
    x = approach_states(rng, 32)
    for t in range(60):
        assert_same_intervals(lane, x)
        lo, hi = lane.reference_box(x)
        u = lo + rng.uniform(0, 1, lo.shape) ** 0.1 * (hi - lo) if t % 2 else hi
        x[:, 4:8] = car.step_unchecked(x[:, 4:8], u)


def test_the_kernel_on_batch_shapes_route_boundaries_and_nan(lane):
    rng = np.random.default_rng(12)
    x = near_route_states(rng, 24)
    lo, hi = ix.lane_discipline().box(x.reshape(4, 6, 8))
    assert lo.shape == hi.shape == (4, 6, 2)
    np.testing.assert_array_equal(lo.reshape(24, 2), lane.reference_box(x)[0])
    np.testing.assert_array_equal(ix.lane_discipline().box(x[3])[1], lane.reference_box(x[3])[1])
    # exactly on the route's piece boundaries, and a NaN row (the reference's answer: [0, 0])
    edges = []
    for route in ix.ROUTES.values():
        for s in (0.0, route.entry, route.entry + route.arc_length):
            p, h = route.point(np.array(s))
            edges.append([ix.CENTRE, -60.0, 0.0, np.pi / 2, p[0], p[1], 7.0, h])
    edges.append([ix.CENTRE, -60.0, 0.0, np.pi / 2, np.nan, 10.0, 5.0, -np.pi / 2])
    assert_same_intervals(lane, np.array(edges))
    assert np.all(lane.reference_box(np.array(edges[-1:]))[1][:, 1] == 0.0)


def test_the_kernel_is_used_and_the_reference_on_request(lane):
    from dataclasses import replace

    fast, slow = ix.lane_discipline(), replace(ix.lane_discipline(), compiled=False)
    assert fast == slow  # the same set; compiled only chooses how it is computed
    x = near_route_states(np.random.default_rng(13), 8)
    fast.box(x)
    slow.box(x)
    assert fast._cache["program"] is not None and "program" not in slow._cache
    with pytest.raises(ValueError, match=r"state: expected shape \(..., n\) with n > 7"):
        fast.box(np.zeros((3, 4)))


def test_routes_of_another_kind_use_the_reference():
    """The kernel encodes ``Route``'s geometry; a user's own route object gets the numpy path
    (here a subclass whose ``point`` is shifted: the kernel would not know)."""
    from dataclasses import replace

    class Shifted(ix.Route):
        def point(self, s):
            p, h = super().point(s)
            return p + np.array([0.3, 0.0]), h

    routes = tuple(Shifted(r.name, r.start, r.heading, r.entry, r.radius, r.turn)
                   for r in ix.ROUTES.values())
    lane = replace(ix.lane_discipline(), routes=routes)
    x = near_route_states(np.random.default_rng(14), 64)
    lo, hi = lane.box(x)
    assert lane._cache["program"] is None
    np.testing.assert_array_equal(hi, lane.reference_box(x)[1])
    assert not np.array_equal(hi, ix.lane_discipline().box(x)[1])

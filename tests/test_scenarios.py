"""Scenarios: registry, seeded starts, observation layout, margins checked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

import games
from games import JointState

# --- registry -----------------------------------------------------------------------------------


def test_registry_names_and_descriptions():
    assert {"crossing-18d", "crossing-5d"} <= set(games.scenario_names())
    described = dict(games.describe_scenarios())
    assert all(described[name].strip() for name in ("crossing-18d", "crossing-5d"))


def test_unknown_scenario_raises_with_the_valid_names():
    with pytest.raises(ValueError, match=r"unknown scenario 'crossing-99d': expected one of "
                                         r"\[.*'crossing-18d'.*'crossing-5d'.*\]"):
        games.scenario("crossing-99d")


def test_registering_a_taken_name_raises():
    with pytest.raises(ValueError, match="registered already"):
        games.register_scenario("crossing-5d", lambda: None)


def test_factory_options_and_time_limit():
    sc = games.scenario("crossing-5d", time_limit_s=5.0, sigma=4.0)
    assert sc.max_steps == 50
    assert sc.hypotheses.families[0].sigma == 4.0
    assert sc.with_time_limit(2.0).max_steps == 20
    with pytest.raises(ValueError, match="time_limit_s: expected > 0"):
        games.scenario("crossing-18d", time_limit_s=0.0)


def test_crossing18d_documented_parameters(crossing18d):
    space = crossing18d.hypotheses
    types, goals = space.families
    # calibrated (games/scenarios/crossing18d.py docstring, docs/recovery.md)
    assert (types.threshold, goals.threshold) == (0.4995, 0.111)
    assert types.names == ("pedestrian", "segway") and goals.size == 9
    assert crossing18d.dt == 0.1 and crossing18d.max_steps == 100
    assert crossing18d.dynamics.ego.wheelbase == 2.9


# --- starts -----------------------------------------------------------------------------------

ALL_DISTRIBUTIONS = [("crossing-18d", "demo"), ("crossing-18d", "training"),
                     ("crossing-18d", "notebook"), ("crossing-5d", "default")]


@pytest.mark.parametrize("name, dist", ALL_DISTRIBUTIONS)
def test_starts_are_safe_valid_and_depend_only_on_seed_and_trial(name, dist):
    sc = games.scenario(name)
    z = sc.sample_initial(3, range(20), dist)
    assert z.physical.shape == (20, sc.dynamics.state_dim)
    assert np.all(sc.margins.failure(z.physical) >= 0)
    sc.hypotheses.validate_belief(z.belief, tol=1e-12)
    alone = sc.sample_initial(3, [7], dist)
    np.testing.assert_array_equal(alone.physical[0], z.physical[7])
    np.testing.assert_array_equal(alone.belief[0], z.belief[7])
    reordered = sc.sample_initial(3, [12, 7, 0], dist)
    np.testing.assert_array_equal(reordered.physical, z.physical[[12, 7, 0]])
    again = sc.sample_initial(3, range(20), dist)
    np.testing.assert_array_equal(again.physical, z.physical)
    if dist != "notebook":
        other = sc.sample_initial(4, range(20), dist)
        assert not np.allclose(other.physical, z.physical)


def test_crossing18d_demo_starts_lie_in_the_documented_ranges(crossing18d):
    x = crossing18d.sample_initial(0, range(200), "demo")
    lo = [15, 2, 10, 0, 0, 75, 0]
    hi = [30, 5, 14, 0, 0, 90, 22.5]
    assert np.all(x.physical >= lo) and np.all(x.physical <= hi)
    np.testing.assert_allclose(x.belief, np.tile(np.r_[[0.5, 0.5], np.full(9, 1 / 9)], (200, 1)))


def test_crossing18d_notebook_start_is_the_papers_example(crossing18d):
    z = crossing18d.sample_initial(0, [0], "notebook")
    np.testing.assert_array_equal(z.physical[0], [24.0, 4.0, 12.0, 0.0, 0.0, 82.5, 19.0])


def test_crossing5d_starts_in_documented_ranges(crossing5d):
    z = crossing5d.sample_initial(1, range(200))
    assert np.all(z.physical >= [40, 1, 10, 2]) and np.all(z.physical <= [55, 5, 14, 16])
    assert np.all(z.belief >= 1e-6) and np.all(z.belief <= 1 - 1e-6)


def test_unknown_distribution_raises(crossing18d):
    with pytest.raises(ValueError, match=r"distribution: expected one of \['demo', 'notebook', "
                                         r"'training'\], got 'nope'"):
        crossing18d.sample_initial(0, [0], "nope")


# --- observation layout -----------------------------------------------------------------------

def test_crossing18d_observation_is_the_authors_18d_order(crossing18d):
    """Facts 1.11: 0 x, 1 y, 2 v, 3 psi, 4 delta, 5 xH, 6 yH, 7 bP, 8 bC, 9-17 b_g1..b_g9."""
    z = crossing18d.sample_initial(0, range(5), "training")
    obs = crossing18d.observation(z)
    assert obs.shape == (5, 18) and crossing18d.observation_dim == 18
    np.testing.assert_array_equal(obs[:, :7], z.physical)
    np.testing.assert_array_equal(obs[:, 7], z.belief[:, 0])   # pedestrian
    np.testing.assert_array_equal(obs[:, 8], z.belief[:, 1])   # segway
    np.testing.assert_array_equal(obs[:, 9:], z.belief[:, 2:])  # goals 1..9
    names = crossing18d.observation_names
    assert names[:7] == ("x", "y", "v", "psi", "delta", "x_h", "y_h")
    assert "pedestrian" in names[7] and "segway" in names[8] and "g9" in names[17]
    back = crossing18d.from_observation(obs)
    np.testing.assert_array_equal(back.physical, z.physical)
    np.testing.assert_array_equal(back.belief, z.belief)


def test_crossing5d_observation_is_5d_and_round_trips(crossing5d):
    z = crossing5d.sample_initial(0, range(5))
    obs = crossing5d.observation(z)
    assert obs.shape == (5, 5)
    assert crossing5d.observation_names == ("p_x", "p_y", "v", "y_h", "b_pedestrian")
    np.testing.assert_array_equal(obs[:, 4], z.belief[:, 0])
    back = crossing5d.from_observation(obs)
    np.testing.assert_array_equal(back.physical, z.physical)
    np.testing.assert_allclose(back.belief, z.belief, rtol=0, atol=1e-15)
    one = crossing5d.from_observation([50.0, 3.0, 12.0, 8.0, 0.25])
    np.testing.assert_allclose(one.belief, [0.25, 0.75])


@pytest.mark.parametrize("obs, match", [
    ([50.0, 3.0, 12.0, 8.0], r"observation: expected shape \(\.\.\., 5\)"),
    ([50.0, 3.0, np.nan, 8.0, 0.5], "observation: expected finite"),
    ([50.0, 3.0, 12.0, 8.0, 1.5], "non-negative probabilities"),
])
def test_from_observation_rejects_bad_input(crossing5d, obs, match):
    with pytest.raises(ValueError, match=match):
        crossing5d.from_observation(obs)


# --- margins by hand --------------------------------------------------------------------------

def x18(x=50.0, y=4.0, v=12.0, psi=0.0, delta=0.0, xh=80.0, yh=15.0):
    return np.array([x, y, v, psi, delta, xh, yh])


@pytest.mark.parametrize("x, left", [(0.0, 11.5), (30.0, 11.5), (60.0, 11.5), (75.0, 17.0),
                                     (90.0, 22.5), (130.0, 22.5)])
def test_road_left_edge_widens_linearly(crossing18d, x, left):
    assert crossing18d.margins.left_edge(np.array(x)) == pytest.approx(left, abs=1e-12)


@pytest.mark.parametrize("state, road", [
    (x18(x=30.0, y=10.0), 11.5 - 10.9),            # left edge 11.5, corner at 10.9
    (x18(x=75.0, y=10.0), 17.0 - 10.9),            # widened: left edge 17 at x = 75
    (x18(x=75.0, y=1.5), 1.5 - 0.9),               # right edge y = 0
    (x18(x=30.0, y=11.0), 11.5 - 11.9),            # over the left edge: negative
    (x18(x=50.0, y=2.0, psi=0.3), 2.0 - 0.9 * math.cos(0.3)),  # rotated rear-right corner
])
def test_road_term_by_hand(crossing18d, state, road):
    assert crossing18d.margins.failure_terms(state)["road"] == pytest.approx(road, abs=1e-12)


def test_rotated_footprint_left_corner(crossing18d):
    state = x18(x=50.0, y=8.0, psi=0.3)
    front_left = 8.0 + 4.5 * math.sin(0.3) + 0.9 * math.cos(0.3)
    assert crossing18d.margins.failure_terms(state)["road"] == pytest.approx(11.5 - front_left,
                                                                             abs=1e-12)


def test_collision_heading_speed_terms_by_hand(crossing18d):
    terms = crossing18d.margins.failure_terms(x18(x=50.0, y=4.0, xh=53.0, yh=8.0))
    assert terms["collision"] == pytest.approx(2.0, abs=1e-12)  # |(3, 4)| - 3
    terms = crossing18d.margins.failure_terms(x18(xh=51.0, yh=4.0))
    assert terms["collision"] == pytest.approx(-2.0, abs=1e-12)
    assert crossing18d.margins.failure_terms(x18(psi=1.0))["heading"] == pytest.approx(
        math.pi / 2 - 1.0, abs=1e-12)
    assert crossing18d.margins.failure_terms(x18(psi=-1.6))["heading"] < 0
    assert crossing18d.margins.failure_terms(x18(v=12.0))["speed"] == pytest.approx(8.0)
    assert crossing18d.margins.failure_terms(x18(v=3.0))["speed"] == pytest.approx(3.0)


def test_failure_margin_is_the_minimum_and_zero_when_stopped(crossing18d):
    m = crossing18d.margins
    # heading pi/2, road min(6.6, 3.1), collision hypot(30, 11) - 3, speed 8
    assert m.failure(x18()) == pytest.approx(math.pi / 2, abs=1e-12)
    # road min(11.5 - 2.4, 0.6)
    assert m.failure(x18(y=1.5)) == pytest.approx(0.6, abs=1e-12)
    stopped = x18(v=0.0)
    assert m.failure(stopped) == 0.0  # on the boundary: not a failure (g >= 0 is safe)
    no_speed = games.scenario("crossing-18d", speed_term=False).margins
    assert "speed" not in no_speed.failure_terms(stopped)
    assert no_speed.failure(stopped) == pytest.approx(math.pi / 2, abs=1e-12)
    assert m.target(x18(x=119.0)) == pytest.approx(-1.0)
    assert m.target(x18(x=120.0)) == 0.0


def test_margins_are_vectorised(crossing18d, crossing5d):
    z = crossing18d.sample_initial(0, range(8), "training")
    g = crossing18d.margins.failure(z.physical)
    assert g.shape == (8,)
    np.testing.assert_allclose(g, [crossing18d.margins.failure(x) for x in z.physical])
    z5 = crossing5d.sample_initial(0, range(8))
    assert crossing5d.margins.failure(z5.physical.reshape(2, 4, 4)).shape == (2, 4)


@pytest.mark.parametrize("state, g, term", [
    ([50.0, 3.0, 12.0, 8.0], 2.1, "road"),                         # p_y - 0.9
    ([50.0, 10.0, 12.0, 8.0], 0.6, "road"),                        # 10.6 - p_y
    ([88.0, 3.0, 12.0, 4.0], math.hypot(2.0, 1.0) - 3.0, "collision"),
    ([90.0, 5.0, 0.0, 9.0], 1.0, "collision"),                     # |(0, 4)| - 3
])
def test_crossing5d_margins_by_hand(crossing5d, state, g, term):
    m = crossing5d.margins
    assert m.failure(np.array(state)) == pytest.approx(g, abs=1e-12)
    assert m.failure_terms(np.array(state))[term] == pytest.approx(g, abs=1e-12)


def test_crossing5d_target(crossing5d):
    assert crossing5d.margins.target(np.array([100.0, 3.0, 12.0, 4.0])) == 0.0
    assert crossing5d.margins.target(np.array([97.5, 3.0, 12.0, 4.0])) == pytest.approx(-2.5)


def test_positions(crossing18d, crossing5d):
    x = x18(x=10.0, y=3.0, xh=85.0, yh=7.0)
    np.testing.assert_array_equal(crossing18d.ego_position(x), [10.0, 3.0])
    np.testing.assert_array_equal(crossing18d.opponent_position(x), [85.0, 7.0])
    np.testing.assert_array_equal(crossing5d.opponent_position(np.array([[1.0, 2.0, 3.0, 4.0]])),
                                  [[90.0, 4.0]])


def test_validate_uses_the_joint_checks(crossing5d):
    with pytest.raises(ValueError, match="expected equal batch shapes"):
        crossing5d.validate(JointState(np.zeros((2, 4)), np.full((3, 2), 0.5)))


def test_crossing5d_geometry_options():
    """The design options of crossing-5d (used by the design sweep of docs/grid_dp.md): the
    ego's lateral speed bound, the collision radius and the road's upper edge."""
    import games

    sc = games.scenario("crossing-5d", ego_lateral_speed=4.0, collision_radius=2.0,
                        road_upper_y=14.1)
    np.testing.assert_array_equal(sc.dynamics.ego.control_upper, [4.0, 4.0])
    np.testing.assert_array_equal(sc.dynamics.ego.control_lower, [-6.0, -4.0])
    # ego at y = 12 is on this wider road; 2.5 m from the human is outside the 2 m radius
    assert sc.margins.failure(np.array([90.0, 12.0, 5.0, 14.5])) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="ego_lateral_speed"):
        games.scenario("crossing-5d", ego_lateral_speed=0.0)
    with pytest.raises(ValueError, match="collision_radius"):
        games.scenario("crossing-5d", collision_radius=-1.0)


def test_crossing5d_type_options():
    """Issue 17 options: type boxes (the physical box is their hull), likelihood means, goals and
    the start range of y_h; the defaults are today's crossing-5d."""
    import games

    default = games.scenario("crossing-5d")
    (fam,) = default.hypotheses.families
    assert [h.likelihood_means for h in fam.hypotheses] == [None, None]
    assert default.opponent_goals == ((-1.0,), (12.5,))
    assert default.dynamics.opponent.vy_bounds == (-8.0, 2.0)
    sc = games.scenario("crossing-5d", pedestrian_box=[-2, -1], segway_box=(-8, -2),
                        likelihood_means=(0, -4), opponent_goals=[[-4.0]], start_y_h=(6, 14))
    (fam,) = sc.hypotheses.families
    assert [(h.control_set.lower, h.control_set.upper) for h in fam.hypotheses] == \
        [((-2.0,), (-1.0,)), ((-8.0,), (-2.0,))]
    assert [h.likelihood_means for h in fam.hypotheses] == [((0.0,),), ((-4.0,),)]
    assert (sc.hypotheses.full_lower, sc.hypotheses.full_upper) == ((-8.0,), (-1.0,))
    assert sc.dynamics.opponent.vy_bounds == (-8.0, -1.0)
    assert sc.opponent_goals == ((-4.0,),)
    x, _ = sc.initial_distributions["default"].draw(np.random.default_rng(0), 500)
    assert 6.0 <= x[:, 3].min() and x[:, 3].max() <= 14.0
    with pytest.raises(ValueError, match="segway_box"):
        games.scenario("crossing-5d", segway_box=(0.0, -8.0))


def test_the_road_edge_is_one_formula_in_numpy_casadi_and_numba():
    """``widening_left_edge``: the margins (numpy), the planners' constraints (CasADi) and the
    compiled joint step (numba) evaluate the same formula; known values at the ends."""
    import casadi as ca

    from games.scenarios.crossing18d import RoadCrossingMargins, widening_left_edge

    m = RoadCrossingMargins()
    xs = np.array([-10.0, 0.0, 59.9, 60.0, 75.0, 89.99, 90.0, 200.0])
    ref = m.left_edge(xs)
    assert ref[0] == m.two_lane_left_y and ref[-1] == m.four_lane_left_y
    assert ref[4] == pytest.approx(0.5 * (m.two_lane_left_y + m.four_lane_left_y))
    args = (m.two_lane_left_y, m.four_lane_left_y, m.widening_start_x, m.widening_end_x)
    sym = ca.SX.sym("x")
    f = ca.Function("edge", [sym], [widening_left_edge(sym, *args, ca.fmax, ca.fmin)])
    assert np.array([float(f(x)) for x in xs]) == pytest.approx(ref, abs=1e-12)
    from games import compiled

    if compiled.HAVE_NUMBA:
        got = [compiled._left_edge(x, *args, compiled._fmax, compiled._fmin) for x in xs]
        assert np.array(got) == pytest.approx(ref, abs=1e-12)

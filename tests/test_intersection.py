"""intersection-neural: geometry by hand, Bicycle4D against closed forms, mode beliefs, the
inferred bound and its projection (Hypothesis), and a batched simulation.

Tolerances: straight-line motion is exact in RK4 up to rounding (1e-9). On a circle RK4's x, y
are Simpson's rule on v cos(psi0 + w t): global error <= T v w^4 h^4 / 2880 (see
test_dynamics), below 1e-6 m for the turns here; the tests allow 1e-5.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games import Bicycle4D, JointState
from games.hypotheses import project_onto_union
from games.modes import (
    ModeLayout,
    ProportionalTracker,
    constant_turn_rate_path,
    constant_velocity_path,
)
from games.scenarios import intersection as ix

CAR = Bicycle4D()
L = CAR.wheelbase


@pytest.fixture(scope="module")
def scenario():
    return games.scenario("intersection-neural")


def roll(state, control, steps):
    state = np.asarray(state, float)
    for _ in range(steps):
        state = CAR.step(state, control)
    return state


# --- dynamics --------------------------------------------------------------------------------

@pytest.mark.parametrize("psi0", [0.0, 1.2, -2.5])
@pytest.mark.parametrize("a", [0.0, 0.7, -0.4])
def test_bicycle4d_straight_line_matches_closed_form(psi0, a):
    x0, y0, v0, steps = 1.0, -3.0, 5.0, 20
    t = steps * CAR.dt
    s = v0 * t + 0.5 * a * t * t
    out = roll([x0, y0, v0, psi0], [a, 0.0], steps)
    np.testing.assert_allclose(out, [x0 + s * math.cos(psi0), y0 + s * math.sin(psi0),
                                     v0 + a * t, psi0], atol=1e-9)


@pytest.mark.parametrize("delta", [0.3, -0.5, 0.1])
def test_bicycle4d_constant_steering_is_a_circle_of_radius_l_over_tan_delta(delta):
    v, psi0 = 6.0, 0.4
    radius = L / math.tan(abs(delta))
    w = v * math.tan(delta) / L
    steps = 37
    t = steps * CAR.dt
    out = roll([0.0, 0.0, v, psi0], [0.0, delta], steps)
    expected_x = radius * math.copysign(1, delta) * (math.sin(psi0 + w * t) - math.sin(psi0))
    expected_y = -radius * math.copysign(1, delta) * (math.cos(psi0 + w * t) - math.cos(psi0))
    np.testing.assert_allclose(out[:2], [expected_x, expected_y], atol=1e-5)
    assert abs(np.angle(np.exp(1j * (out[3] - psi0 - w * t)))) < 1e-9


def test_bicycle4d_speed_reaches_its_bound_exactly_within_the_step():
    out = CAR.step([0.0, 0.0, 9.9, 0.0], [5.0, 0.0])  # v = 10 after 0.02 s, then coasts
    t1 = 0.02
    assert out[2] == 10.0
    assert out[0] == pytest.approx(9.9 * t1 + 0.5 * 5.0 * t1**2 + 10.0 * (0.1 - t1), abs=1e-12)
    stop = CAR.step([0.0, 0.0, 0.2, 0.0], [-5.0, 0.0])
    assert stop[2] == 0.0 and stop[0] == pytest.approx(0.2 * 0.04 - 0.5 * 5 * 0.04**2, abs=1e-12)


@pytest.mark.parametrize("control, match", [([5.1, 0.0], "control"), ([0.0, -0.6], "control")])
def test_bicycle4d_refuses_controls_outside_the_papers_box(control, match):
    with pytest.raises(ValueError, match=match):
        CAR.step([0.0, 0.0, 1.0, 0.0], control)


def test_bicycle4d_validation():
    with pytest.raises(ValueError, match="steer_bounds: expected inside"):
        Bicycle4D(steer_bounds=(-2.0, 2.0))
    with pytest.raises(ValueError, match="accel_bounds: expected lower <= upper"):
        Bicycle4D(accel_bounds=(1.0, -1.0))


# --- geometry and margins --------------------------------------------------------------------

@pytest.mark.parametrize("point, distance", [
    ((1.875, -20.0), 1.875),                                   # lane centre: W - 1.875
    ((0.0, 0.0), math.sqrt(2) * 9.75 - 6.0),                   # centre to the kerb fillets
    ((9.75 - 6 / math.sqrt(2), 9.75 - 6 / math.sqrt(2)), 0.0),  # on the NE kerb arc
    ((-9.75, 3.75), 0.0),                                      # west road's edge
    ((9.75, 9.75), -6.0),                                      # fillet centre, 6 m off road
    ((20.0, 30.0), -(20.0 - 3.75)),                            # deep in the NE block: to x = W
])
def test_road_signed_distance_by_hand(point, distance):
    assert ix.road_distance(np.array(point)) == pytest.approx(distance, abs=1e-12)


def test_margins_by_hand():
    m = ix.IntersectionMargins()
    north, south = math.pi / 2, -math.pi / 2
    # ego on its lane centre, opponent 10 m ahead head-on in the same lane
    state = np.array([1.875, -30.0, 5.0, north, 1.875, -20.0, 5.0, south])
    terms = m.failure_terms(state)
    assert terms["road"] == pytest.approx(1.875 - ix.DISC_RADIUS)
    assert terms["collision"] == pytest.approx((10.0 - 2 * 2.85) - 2 * ix.DISC_RADIUS)
    # side by side in the two lanes: 3.75 m between the disc axes
    beside = np.array([1.875, -30.0, 5.0, north, -1.875, -27.3, 5.0, south])
    assert m.failure_terms(beside)["collision"] == pytest.approx(3.75 - 2 * ix.DISC_RADIUS)
    # ego pointing east 3 m from the centre line on the ego's road: the front disc is off road
    off = np.array([1.875, -20.0, 5.0, 0.0, -1.875, 30.0, 5.0, south])
    assert m.failure(off) == pytest.approx(3.75 - (1.875 + 2.85) - ix.DISC_RADIUS)
    assert m.target(state) == pytest.approx(-44.0)
    batch = np.stack([state, beside, off])
    np.testing.assert_allclose(m.failure(batch), [m.failure(s) for s in batch])


def test_routes_are_the_documented_lane_centrelines():
    left, right = ix.ROUTES["left"], ix.ROUTES["right"]
    assert left.radius == pytest.approx(11.625) and right.radius == pytest.approx(7.875)
    # the left turn ends heading east on y = -1.875, the right one west on y = 1.875
    p, h = left.point(left.entry + left.arc_length + 10.0)
    np.testing.assert_allclose(p, [9.75 + 10.0, -1.875], atol=1e-12)
    assert h == pytest.approx(0.0, abs=1e-12)
    p, h = right.point(right.entry + right.arc_length + 10.0)
    np.testing.assert_allclose(p, [-9.75 - 10.0, 1.875], atol=1e-12)
    assert abs(h) == pytest.approx(math.pi)
    # the left arc crosses the ego's lane centre at y = 9.75 - sqrt(11.625^2 - 7.875^2)
    s = np.linspace(left.entry, left.entry + left.arc_length, 20001)
    pts, _ = left.point(s)
    i = np.argmin(np.abs(pts[:, 0] - 1.875))
    assert pts[i, 1] == pytest.approx(9.75 - math.sqrt(11.625**2 - 7.875**2), abs=1e-3)
    # projection inverts point (on the route, every piece)
    for route in ix.ROUTES.values():
        s = np.array([10.0, route.entry + 0.3 * route.arc_length, route.entry + 50.0])
        np.testing.assert_allclose(route.project(route.point(s)[0]), s, atol=1e-9)
    # the lane centres keep the discs on the road all along each route
    for route in (*ix.ROUTES.values(), ix.EGO_ROUTE):
        pos, head = route.point(np.linspace(0.0, 160.0, 1601))
        car = np.concatenate([pos, np.zeros_like(head)[:, None], head[:, None]], axis=-1)
        road = ix.road_distance(ix._discs(car)).min(axis=-1) - ix.DISC_RADIUS
        assert road.min() > 0.3  # 0.70 on straights, 0.36 at the left exit (front disc)


def test_route_validation():
    with pytest.raises(ValueError, match="radius > 0"):
        ix.Route("bad", (0.0, 0.0), 0.0, 10.0, 0.0, 1.0)


# --- the scenario ----------------------------------------------------------------------------

def test_scenario_layout_and_documented_parameters(scenario):
    k = ix.DEFAULT_NUM_MODES
    assert scenario.dt == 0.1 and scenario.max_steps == 150
    assert scenario.dynamics.state_dim == 8
    assert scenario.hypotheses.belief_dim == 3 * k + 10 * 8
    assert scenario.observation_dim == 8 + 3 * k + 80
    fam = scenario.hypotheses.families[0]
    assert fam.threshold == 0.05 and fam.size == k
    np.testing.assert_array_equal(scenario.hypotheses.full_lower, [-5.0, -0.5])
    assert "intersection-neural" in games.scenario_names()


def test_starts_are_safe_seeded_and_carry_a_straight_history(scenario):
    z = scenario.sample_initial(0, range(12))
    assert np.all(scenario.margins.failure(z.physical) >= 0)
    scenario.hypotheses.validate_belief(z.belief, tol=1e-12)
    again = scenario.sample_initial(0, [5])
    np.testing.assert_array_equal(again.belief[0], z.belief[5])
    layout = ix.mode_layout()
    _, nominal, past = layout.unpack(z.belief)
    # the last frame of the history is 0.1 s behind at the same speed and heading
    ego = z.physical[:, :4]
    np.testing.assert_allclose(past[:, -1, 0], ego[:, 0] - 0.1 * ego[:, 2] * np.cos(ego[:, 3]))
    # a straight, constant-speed history: the kinematic predictor's nominal action is ~zero
    np.testing.assert_allclose(nominal[:, 0], 0.0, atol=1e-6)


def test_the_scenario_pickles_for_process_workers_and_draws_the_same_starts(scenario):
    # compare / calibrate-shield / table3 --workers N send the scenario to other processes; the
    # initial distribution was a closure once, and every multi-worker run on this scenario raised
    from learned_values.predictor import load_updater

    for sc in (scenario, games.scenario("intersection-neural", updater=load_updater())):
        again = pickle.loads(pickle.dumps(sc))
        z, z2 = sc.sample_initial(4, range(3)), again.sample_initial(4, range(3))
        np.testing.assert_array_equal(z2.physical, z.physical)
        np.testing.assert_array_equal(z2.belief, z.belief)


def test_the_updater_slot_takes_a_users_updater_and_refuses_a_wrong_space():
    class Hold:
        """A user's updater: keeps the belief's modes, shifts the history."""

        def __init__(self, k):
            self.space = ix.mode_space(k)
            self.layout = ix.mode_layout(k)

        def update(self, belief, state, opponent_action):
            w, u, _ = self.layout.unpack(belief)
            w = np.full(w.shape, 1.0 / w.shape[-1])
            return self.layout.pack(w, u, self.layout.frames(belief, state)[..., 1:, :])

    sc = games.scenario("intersection-neural", updater=Hold(3))
    assert sc.hypotheses.families[0].size == 3
    z = sc.sample_initial(1, range(4))
    sc.hypotheses.validate_belief(z.belief)
    with pytest.raises(ValueError, match="num_modes: expected the updater's 3 modes"):
        games.scenario("intersection-neural", updater=Hold(3), num_modes=4)
    bad = Hold(3)
    bad.space = games.scenario("crossing-5d").hypotheses
    with pytest.raises(ValueError, match="expected the space of intersection-neural"):
        games.scenario("intersection-neural", updater=bad)
    with pytest.raises(TypeError, match="expected a BeliefUpdater"):
        games.scenario("intersection-neural", updater=object())


# --- mode beliefs, tracker, bound ------------------------------------------------------------

def test_layout_pack_unpack_round_trip():
    lay = ModeLayout(num_modes=3, history=4, state_dim=8)
    rng = np.random.default_rng(0)
    w, u, past = rng.random((5, 3)), rng.random((5, 3, 2)), rng.random((5, 3, 8))
    b = lay.pack(w, u, past)
    assert b.shape == (5, lay.belief_dim) == (5, 3 + 6 + 24)
    for got, want in zip(lay.unpack(b), (w, u, past), strict=True):
        np.testing.assert_array_equal(got, want)
    assert len(lay.parameter_names()) == lay.belief_dim - 3


@pytest.mark.parametrize("radius, side", [(11.625, 1.0), (7.875, -1.0), (30.0, 1.0)])
def test_tracker_inverts_a_circular_path_exactly(radius, side):
    v = 5.0
    w = side * v / radius
    state = np.array([0.0, 0.0, v, 0.3])
    t = 0.1 * np.arange(1, 80)
    x = side * radius * (np.sin(0.3 + w * t) - np.sin(0.3))
    y = -side * radius * (np.cos(0.3 + w * t) - np.cos(0.3))
    path = np.stack([x, y], axis=-1)[None]
    a, delta = ProportionalTracker(CAR).nominal(state, path)[0]
    assert delta == pytest.approx(side * math.atan(L / radius), abs=1e-9)
    assert a == pytest.approx(0.0, abs=0.02)  # chords of the 0.1 s polyline vs the arc


@pytest.mark.parametrize("accel", [-2.0, 0.0, 1.5])
def test_tracker_recovers_a_constant_acceleration_on_a_straight(accel):
    v = 6.0
    t = 0.1 * np.arange(1, 80)
    s = v * t + 0.5 * accel * t * t
    path = np.stack([s, np.zeros_like(s)], axis=-1)[None]
    a, delta = ProportionalTracker(CAR).nominal(np.array([0.0, 0.0, v, 0.0]), path)[0]
    assert a == pytest.approx(accel, abs=1e-9) and delta == pytest.approx(0.0, abs=1e-12)


def test_kinematic_paths():
    opp = np.array([[0.0, 0.0, 5.0, 0.0]])
    np.testing.assert_allclose(constant_velocity_path(opp, 10, 0.1)[0, -1], [5.0, 0.0])
    before = np.array([[0.0, 0.0, 5.0, -0.05]])  # turning at 0.5 rad/s, radius 10 m
    end = constant_turn_rate_path(before, opp, 31, 0.1)[0, -1]
    angle = 0.5 * 3.1
    np.testing.assert_allclose(end, [10 * math.sin(angle), 10 * (1 - math.cos(angle))])


def _belief(space, weights, nominal):
    lay = ix.mode_layout(len(weights))
    past = np.zeros((lay.history - 1, 8))
    return lay.pack(np.asarray(weights, float), np.asarray(nominal, float), past)


def test_bound_is_the_union_of_plausible_mode_boxes_inside_the_physical_box():
    # the mode boxes alone (intersection-neural-free); with lane discipline the opponent parked
    # across the intersection's centre here would get a steering limit (test_lane_discipline.py)
    space = games.scenario("intersection-neural-free").hypotheses
    w = [0.6, 0.3, 0.04, 0.06, 0.0, 0.0]
    u = [[0.0, 0.0], [4.0, 0.45], [-3.0, 0.0], [-4.5, -0.3], [1.0, 0.1], [2.0, 0.2]]
    b = _belief(space, w, u)
    bound = space.inferred_bound(np.zeros(8), b)
    np.testing.assert_array_equal(bound.active, [True, True, False, True, False, False])
    np.testing.assert_allclose(bound.lower[1], [2.0, 0.35])
    np.testing.assert_allclose(bound.upper[1], [5.0, 0.5])  # clipped to the physical box
    np.testing.assert_allclose(bound.lower[3], [-5.0, -0.4])
    assert bound.contains(np.array([4.9, 0.5])) and not bound.contains(np.array([-3.0, 0.0]))
    # the box reads the belief: without one, a clear error
    with pytest.raises(ValueError, match="expected the belief"):
        space.joint_boxes(np.zeros(8))


finite = st.floats(-6.0, 6.0, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
       st.lists(st.tuples(st.floats(-5, 5), st.floats(-0.5, 0.5)), min_size=6, max_size=6),
       st.tuples(finite, st.floats(-1.0, 1.0)))
def test_projection_is_idempotent_inside_and_nearest(weights, nominal, action):
    space = ix.mode_space()
    w = np.asarray(weights) + 1e-3
    b = _belief(space, w / w.sum(), nominal)
    bound = space.inferred_bound(np.zeros(8), b)
    a = np.asarray(action)
    p = bound.project(a)
    assert bound.contains(p)
    np.testing.assert_allclose(bound.project(p), p, atol=1e-12)
    # against the brute-force nearest point over the active boxes
    dists = [np.linalg.norm(np.clip(a, lo, hi) - a)
             for lo, hi, on in zip(bound.lower, bound.upper, bound.active, strict=True) if on]
    assert np.linalg.norm(p - a) == pytest.approx(min(dists), abs=1e-12)
    q, _ = project_onto_union(a, bound.lower, bound.upper, bound.active)
    np.testing.assert_array_equal(p, q)


def test_joint_step_projects_onto_the_bound_and_updates_once(scenario):
    z = scenario.sample_initial(2, range(3))
    u_e = np.zeros((3, 2))
    u_o = np.array([[5.0, 0.5], [-5.0, -0.5], [0.0, 0.0]])
    z1, applied = scenario.game.step(z, u_e, u_o)
    bound = scenario.hypotheses.inferred_bound(z.physical, z.belief)
    assert np.all(bound.contains(applied))
    np.testing.assert_allclose(applied[2], u_o[2])
    expected = scenario.updater.update(z.belief, z.physical, applied)
    np.testing.assert_array_equal(z1.belief, expected)
    lay = ix.mode_layout()
    np.testing.assert_array_equal(lay.unpack(z1.belief)[2][:, -1], z.physical)


# --- simulation ------------------------------------------------------------------------------

def keep_lane(car, lane_x, heading):
    """Zero acceleration, steering back to the lane centre line x = lane_x."""
    sign = math.sin(heading)
    error = sign * (car[:, 0] - lane_x)
    steer = 0.1 * error - 1.0 * np.angle(np.exp(1j * (car[:, 3] - heading)))
    return np.stack([np.zeros(len(car)), np.clip(steer, -0.5, 0.5)], axis=-1)


class LaneEgo:
    """Keeps its lane at its initial speed."""

    def reset(self, scenario, initial, trials, seed):
        pass

    def act(self, z, step):
        return keep_lane(z.physical[:, :4], 1.875, math.pi / 2)


class LaneOpponent:
    """Keeps its lane and speed (a modelled opponent: its actions are projected)."""

    projected = True

    def reset(self, scenario, initial, trials, seed):
        pass

    def act(self, z, ego_control, step):
        return keep_lane(z.physical[:, 4:], -1.875, -math.pi / 2)


def test_simulate_runs_the_scenario_batched(scenario):
    from games.simulate import Outcome, simulate

    res = simulate(scenario, LaneEgo(), LaneOpponent(), seed=0, trials=range(8))
    # both keep their lanes at constant speed: the ego passes the oncoming car and completes
    assert np.all(res.outcome == Outcome.COMPLETED)
    assert res.belief.shape[-1] == scenario.hypotheses.belief_dim
    assert np.all(np.isfinite(res.belief)) and res.violation_steps.sum() == 0
    one = simulate(scenario, LaneEgo(), LaneOpponent(), seed=0, trials=[3])
    np.testing.assert_array_equal(one.physical[0], res.physical[3, :one.physical.shape[1]])


def test_the_bayesian_updater_keeps_belief_parameters():
    from games import BayesianUpdater

    space = ix.mode_space(2)
    b = _belief(space, [0.5, 0.5], [[1.0, 0.1], [-1.0, 0.0]])
    out = BayesianUpdater(space).update(b, np.zeros(8), np.array([1.0, 0.1]))
    np.testing.assert_array_equal(out[2:], b[2:])
    assert out[0] > out[1]
    JointState(np.zeros(8), out)

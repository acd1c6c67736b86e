"""intersection-neural's planners and opponents (planners.intersection,
planners.intersection_opponents, dgshield.plugins.intersection, dgshield table3)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games.joint import JointState
from games.modes import initial_belief
from games.scenarios import intersection as ix
from games.simulate import simulate
from learned_values.predictor import drivers
from learned_values.predictor.generator import GeneratorConfig, generate_episodes, split_seed
from planners import ILQRConfig, PlannerPolicy, predict_opponent
from planners.intersection import (
    Bicycle4DRK4,
    IntersectionLaneKeeper,
    intersection_problem,
    opponent_stage_parameters,
    reach_distance,
)
from planners.intersection_opponents import GreedyAdversary, grid_candidates


@pytest.fixture(scope="module")
def scenario():
    return games.scenario("intersection-neural")  # the kinematic updater: no training needed


def joint_state(sc, x0):
    """``x0 (N, 8)`` with a history of the last second at constant speed and heading."""
    x0 = np.atleast_2d(np.asarray(x0, float))
    lay = sc.updater.layout
    back = np.arange(lay.history, 0, -1) * sc.dt
    frames = np.repeat(x0[:, None, :], lay.history, axis=1)
    for i in (0, 4):
        frames[..., i] -= back * x0[:, None, i + 2] * np.cos(x0[:, None, i + 3])
        frames[..., i + 1] -= back * x0[:, None, i + 2] * np.sin(x0[:, None, i + 3])
    return JointState(x0, initial_belief(sc.updater, lay, frames, np.zeros((x0.shape[0], 2))))


class Parked:
    """An opponent that brakes fully and keeps its wheel straight."""

    projected = False

    def reset(self, *args):
        pass

    def act(self, z, ego_control, step):
        return np.tile([-5.0, 0.0], (z.physical.shape[0], 1))


# --- the problem -----------------------------------------------------------------------------

def test_planner_model_equals_the_simulator_step_inside_the_speed_bounds(rng):
    car = ix.vehicle()
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    step = ca.Function("f", [x, u], [Bicycle4DRK4(car.wheelbase, car.dt)(x, u)])
    for _ in range(20):
        s = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(3, 7),
                      rng.uniform(-3, 3)])
        c = np.array([rng.uniform(-5, 5), rng.uniform(-0.5, 0.5)])
        want = car.step_unchecked(s, c)
        got = np.asarray(step(s, c)).ravel()
        got[3] = np.mod(got[3] + np.pi, 2 * np.pi) - np.pi
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_problem_refuses_other_scenarios(crossing18d):
    with pytest.raises(TypeError, match="expected an intersection-neural scenario"):
        intersection_problem(crossing18d)
    with pytest.raises(ValueError, match="prediction: expected one of"):
        PlannerPolicy(planner="ilqr", prediction="most-likely-mode").build(crossing18d)


def test_ilqr_on_an_empty_road_reaches_the_target_in_its_lane(scenario):
    z = joint_state(scenario, [[ix.CENTRE + 0.3, -30.0, 6.0, np.pi / 2, -ix.CENTRE, 40.0, 0.0,
                                -np.pi / 2]])
    ego = PlannerPolicy(planner="ilqr", prediction="none")
    res = simulate(scenario, ego, Parked(), seed=0, initial=z)
    assert res.completed[0] and not res.failed[0]
    path = res.physical[0, :res.end_step[0] + 1]
    assert np.abs(path[:, 0] - ix.CENTRE).max() <= 0.3 + 1e-9
    assert abs(path[-1, 0] - ix.CENTRE) < 0.05 and abs(path[-1, 2] - 8.0) < 0.3
    # 44 m from 6 m/s towards 8 m/s: between the times at a constant 8 and a constant 6 m/s
    assert 44.0 / 8.0 <= res.completion_time_s[0] <= 44.0 / 6.0


def test_ilqr_avoids_a_parked_car_in_its_lane(scenario):
    """The most likely mode of a car at rest is at rest: the plan keeps clear of it (here by
    passing it in the free oncoming lane), where the same planner blind to it runs into it."""
    z = joint_state(scenario, [[ix.CENTRE, -30.0, 8.0, np.pi / 2, ix.CENTRE, -5.0, 0.0,
                                -np.pi / 2]])
    blind = simulate(scenario, PlannerPolicy(planner="ilqr", prediction="none"), Parked(),
                     seed=0, initial=z)
    assert blind.failed[0]
    res = simulate(scenario, PlannerPolicy(planner="ilqr", prediction="most-likely-mode"),
                   Parked(), seed=0, initial=z)
    assert res.completed[0] and res.min_failure_margin[0] > 0
    gaps = ix.IntersectionMargins().failure_terms(res.physical[0, :res.end_step[0] + 1])
    assert gaps["collision"].min() > 0.25  # most of the planner's 0.5 m collision margin


def test_reach_distance_closed_form():
    car = ix.vehicle()
    s = reach_distance(np.array([10.0, 0.0, 5.0]), 30, car)
    t = np.arange(31) * 0.1
    np.testing.assert_allclose(s[0], 10 * t)
    np.testing.assert_allclose(s[1], np.where(t <= 2, 2.5 * t**2, 10 + 10 * (t - 2)))
    np.testing.assert_allclose(s[2], np.where(t <= 1, 5 * t + 2.5 * t**2, 7.5 + 10 * (t - 1)))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_reachable_set_contains_every_opponent_rollout(seed):
    """Any control sequence of the physical box keeps each opponent disc within the inflation
    of its own position at stage 0 (the robust prediction is sound)."""
    sc = games.scenario("intersection-neural")
    rng = np.random.default_rng(seed)
    x0 = np.array([ix.CENTRE, -30.0, 5.0, np.pi / 2, -ix.CENTRE, 20.0, rng.uniform(0, 10),
                   -np.pi / 2 + rng.uniform(-0.3, 0.3)])
    z = joint_state(sc, x0)
    p = opponent_stage_parameters(sc, z, 20, "reachable-set")[0]
    car = sc.dynamics.opponent
    opp = np.repeat(x0[None, 4:8], 64, axis=0)
    start = ix._discs(opp)
    for k in range(1, 21):
        u = np.stack([rng.choice([-5.0, 5.0, rng.uniform(-5, 5)], 64),
                      rng.choice([-0.5, 0.5, rng.uniform(-0.5, 0.5)], 64)], axis=-1)
        opp = car.step_unchecked(opp, u)
        moved = np.linalg.norm(ix._discs(opp) - start, axis=-1)
        assert moved.max() <= p[k, 3] + 1e-9


def test_stage_parameters_follow_the_predicted_path(scenario):
    z = scenario.sample_initial(0, range(4))
    p = opponent_stage_parameters(scenario, z, 20, "most-likely-mode")
    assert p.shape == (4, 21, 5)
    np.testing.assert_array_equal(p[:, 0, 0:3], z.physical[:, [4, 5, 7]])
    paths, weights = scenario.updater.predict(z.belief, z.physical)
    top = paths[np.arange(4), np.argmax(weights, axis=1), :20]
    np.testing.assert_allclose(p[:, 1:, 0:2], top)
    step = np.diff(p[:, :, 0:2], axis=1)
    np.testing.assert_allclose(np.arctan2(step[..., 1], step[..., 0]), p[:, 1:, 2], atol=1e-12)
    assert np.all(p[..., 3] == 0) and np.all(p[..., 4] == 1)
    none = opponent_stage_parameters(scenario, z, 5, "none")
    assert np.all(none[..., 4] == 0)


def test_map_prediction_reads_the_belief(scenario):
    """planners.prediction on belief-dependent boxes: the top mode's nominal action, held."""
    z = scenario.sample_initial(1, range(3))
    pos = predict_opponent(scenario, z, 5)
    lay = scenario.updater.layout
    w, nominal, _ = lay.unpack(z.belief)
    u = nominal[np.arange(3), np.argmax(w, axis=1)]
    opp = z.physical[:, 4:8]
    for k in range(1, 6):
        opp = scenario.dynamics.opponent.step_unchecked(opp, u)
        np.testing.assert_allclose(pos[:, k], opp[:, 0:2], atol=1e-12)


def test_lane_keeper_returns_to_its_lane_at_the_target_speed(scenario):
    z = joint_state(scenario, [[ix.CENTRE - 0.8, -40.0, 5.0, np.pi / 2 + 0.05, -ix.CENTRE,
                                40.0, 0.0, -np.pi / 2]])
    res = simulate(scenario, IntersectionLaneKeeper(), Parked(), seed=0, initial=z)
    assert res.completed[0]
    final = res.physical[0, res.end_step[0]]
    assert abs(final[0] - ix.CENTRE) < 0.1 and abs(final[2] - 8.0) < 0.2


# --- opponents -------------------------------------------------------------------------------

def test_grid_candidates_span_each_box():
    lo = np.array([[[0.0, 0.0], [1.0, 1.0]]])
    hi = np.array([[[2.0, 4.0], [1.0, 1.0]]])
    c = grid_candidates(lo, hi, 3)
    assert c.shape == (1, 18, 2)
    assert {tuple(v) for v in c[0, :9]} == {(a, d) for a in (0.0, 1.0, 2.0)
                                              for d in (0.0, 2.0, 4.0)}
    assert np.all(c[0, 9:] == 1.0)


@pytest.mark.parametrize("region", ["bound", "physical"])
def test_greedy_adversary_plays_the_worst_candidate_in_its_region(scenario, region):
    z = scenario.sample_initial(3, range(5))
    adv = GreedyAdversary(region=region, horizon=8)
    adv.reset(scenario, z, range(5), 0)
    ego_u = np.tile([1.0, 0.0], (5, 1))
    u = adv.act(z, ego_u, 0)
    space = scenario.hypotheses
    if region == "bound":
        assert adv.projected
        assert np.all(space.inferred_bound(z.physical, z.belief).contains(u))
    else:
        assert not adv.projected
        car = scenario.dynamics.opponent
        assert np.all((u >= car.control_lower) & (u <= car.control_upper))
    # a loop reference: each candidate rolled out on its own, the smallest collision margin
    actions, valid = adv.candidates(z)
    for i in range(5):
        best, best_u = np.inf, None
        for c in np.flatnonzero(valid[i]):
            ego, opp = z.physical[i, :4], z.physical[i, 4:]
            worst = np.inf
            for _ in range(8):
                ego = scenario.dynamics.ego.step_unchecked(ego, ego_u[i])
                opp = scenario.dynamics.opponent.step_unchecked(opp, actions[i, c])
                gap = scenario.margins.failure_terms(np.concatenate([ego, opp]))["collision"]
                worst = min(worst, float(gap))
            if worst < best:
                best, best_u = worst, actions[i, c]
        np.testing.assert_array_equal(u[i], best_u)


@pytest.mark.parametrize("kwargs, match", [
    ({"region": "box"}, "region: expected one of"), ({"horizon": 0}, "horizon: expected"),
    ({"grid": 0}, "grid: expected")])
def test_greedy_adversary_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GreedyAdversary(**kwargs)
    with pytest.raises(RuntimeError, match="before reset"):
        GreedyAdversary().act(None, None, 0)


def test_random_in_bound_reads_the_belief_dependent_boxes(scenario):
    """planners.opponents.RandomInBound on mode boxes: every action in the inferred bound."""
    from planners import RandomInBound

    opp = RandomInBound()
    z = scenario.sample_initial(2, range(16))
    opp.reset(scenario, z, range(16), 2)
    u = opp.act(z, np.zeros((16, 2)), 0)
    assert np.all(scenario.hypotheses.inferred_bound(z.physical, z.belief).contains(u))


def test_replayed_drivers_reproduce_the_generators_episodes(scenario):
    """The generator's drivers in the simulator, from the generator's own starts and seed, give
    the generator's trajectories exactly (up to the step a trial ends)."""
    cfg = GeneratorConfig(episodes={"train": 1, "validation": 1, "test": 12})
    idx = np.arange(12)
    ep = generate_episodes(cfg, "test", episodes=idx)
    z0 = scenario.sample_initial(0, idx)
    start = JointState(ep.states[:, 0].copy(), z0.belief)
    res = simulate(scenario, drivers.DriverEgo(), drivers.DriverOpponent(),
                   seed=split_seed(cfg.seed, "test"), trials=idx, initial=start)
    assert res.num_trials == 12 and np.all(res.end_step > 20)
    for i in range(12):
        e = res.end_step[i]
        np.testing.assert_array_equal(res.physical[i, :e + 1], ep.states[i, :e + 1])


# --- registry and table3 ---------------------------------------------------------------------

def test_registered_names(scenario, crossing18d):
    from dgshield.registry import make_ego, make_opponent

    assert make_ego("ilqr", scenario).prediction == "most-likely-mode"
    assert make_ego("ilqr", crossing18d).prediction == "map-constant-velocity"
    assert make_ego("ilqr-robust", scenario).prediction == "reachable-set"
    assert isinstance(make_ego("lane-keep", scenario), IntersectionLaneKeeper)
    assert not make_opponent("generator-drivers", scenario).projected
    assert make_opponent("greedy-adversary", scenario).projected
    assert not make_opponent("greedy-adversary-unprojected", scenario).projected
    with pytest.raises(ValueError, match="expected one of .'intersection-neural'"):
        make_opponent("generator-drivers", crossing18d)


def test_robust_ilqr_config_is_small():
    from dgshield.registry import make_ego

    ego = make_ego("ilqr-robust", games.scenario("intersection-neural"))
    assert isinstance(ego.config, ILQRConfig) and ego.config.max_iterations <= 20


@pytest.mark.slow
def test_table3_command(tmp_path, capsys, monkeypatch):
    import json

    from dgshield.cli import main
    from learned_values.isaacs import policies

    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    monkeypatch.setattr(policies, "DATA", tmp_path)  # no trained mode networks

    out = tmp_path / "t3.json"
    assert main(["table3", "--trials", "2", "--egos", "lane-keep,deception-game",
                 "--opponents", "generator-drivers", "--no-progress", "--json", str(out),
                 "--plot", str(tmp_path / "figs"), "--plot-trials", "1"]) == 0
    stem = "intersection-neural_lane-keep_vs_generator-drivers_trial1"
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == [
        f"{stem}_belief.png", f"{stem}_snapshot.png"]     # dgshield.plots_intersection's pair
    captured = capsys.readouterr()
    assert "not available: deception-game" in captured.err
    assert "not run (no trained values): deception-game" in captured.out
    rows = json.loads(out.read_text())
    assert [(r["ego"], r["opponent"]) for r in rows] == [("lane-keep", "generator-drivers")]
    assert "intersection-neural/predictor" in rows[0]["artifacts"]
    assert rows[0]["mean_squared_jerk"] is not None
    assert main(["table3", "--trials", "2", "--egos", "deception-game", "--no-progress"]) == 2

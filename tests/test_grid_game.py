"""The grid reach-avoid solver against closed forms, a brute-force max-min, and the orderings
that the game's structure implies.

Tiny crossing-5d variant used here: sigma = sqrt(8 / ln 4) so that one log-odds step is ln 4
(the thresholds 0.2 / 0.8 are one step from 0) and the clamp at b in [1/17, 16/17] (two steps):
a five-node belief axis, exact transitions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import games
from games.hypotheses import BoxSet, Hypothesis, HypothesisFamily, HypothesisSpace
from games.joint import JointDynamics
from games.scenarios.crossing5d import ClampedLogOddsUpdater
from learned_values.grid import Grid
from learned_values.grid.crossing import CrossingGridConfig, build_game
from learned_values.grid.game import AXES, LineGame, SolverSettings, SolveStatus, solve

TINY_SIGMA = math.sqrt(8.0 / math.log(4.0))
TINY = CrossingGridConfig(opponent_y=(1.0, 4.0), speed_nodes=3,
                          ego_x_nodes=(86.0, 91.0, 96.0, 102.0))
SETTINGS = SolverSettings(tolerance=1e-6, max_iterations=400, dtype="float64")


@pytest.fixture(scope="module")
def tiny():
    return games.scenario("crossing-5d", sigma=TINY_SIGMA, belief_floor=1.0 / 17.0)


FIXED_K = SolverSettings(tolerance=1e-300, max_iterations=80, dtype="float64")


@pytest.fixture(scope="module")
def tiny_solutions(tiny):
    """Every variant after the same number of iterations (80): the orderings below hold for
    every iterate V_k (induction: the same start, monotone backups), so comparing iterates of
    equal k is exact, whereas solves stopped by a tolerance stop at different k."""
    out = {}
    for variant in ("deception-game", "pedestrian", "segway", "robust"):
        game, info = build_game(tiny, variant, TINY)
        out[variant] = (game, info, solve(game, FIXED_K))
    return out


# --- closed form: stop before a wall ----------------------------------------------------------

def braking_game(wall=50.0, stop_speed=1.0, dv=1.0, dx=1.0, accelerations=(-6.0, 0.0, 4.0),
                 objective="reach-avoid"):
    """Double integrator x' = v, v' = a (exact point-mass step): reach v <= stop_speed (target,
    l = stop_speed - v) before crossing the wall (failure, g = wall - x). Degenerate axes of
    one node carry no opponent and no lateral motion."""
    speed = np.arange(0.0, 20.0 + dv / 2, dv)
    x = np.arange(10.0, 60.0 + dx / 2, dx)
    grid = Grid((np.zeros(1), np.zeros(1), np.zeros(1), speed, x), AXES)
    vv, xx = np.meshgrid(speed, x, indexing="ij")
    failure = (wall - xx)[None, None]
    target = (stop_speed - vv)[None, None]
    return LineGame(grid=grid, dt=0.1, accelerations=np.array(accelerations),
                    lateral_speeds=np.zeros(1), opponent_speeds=np.zeros(1),
                    belief_next=np.zeros((1, 1)), opponent_allowed=np.ones((1, 1), bool),
                    failure=failure, target=target, beyond_x_value=np.full((1, 1), wall - 60.0),
                    off_grid_y_value=(-1.0, -1.0), speed_bounds=(0.0, 20.0),
                    objective=objective)


def braking_margin(game, wall, brake, stop_speed=1.0):
    speed, x = game.grid.axis("speed"), game.grid.axis("ego_x")
    vv, xx = np.meshgrid(speed, x, indexing="ij")
    return wall - xx - np.maximum(vv**2 - stop_speed**2, 0.0) / (2.0 * brake)


def test_braking_zero_level_set_matches_the_stopping_distance():
    """Safe iff the ego can brake to v = 1 before the wall: x + (v^2 - 1) / (2 a_max) <= 50.
    Grid aligned with braking (a_max = 5, 0.5 m/s speed cells: every braking step lands on a
    speed node), 1 m position cells: the level set is within one cell plus the sampled-time
    slack of the target check (one step at v <= 1: 0.1 m)."""
    wall, tol = 50.0, 1.1
    game = braking_game(wall=wall, dv=0.5, accelerations=(-5.0, 0.0, 4.0))
    sol = solve(game, SolverSettings(tolerance=1e-7, max_iterations=500, dtype="float64"))
    assert sol.report.status is SolveStatus.CONVERGED
    v = sol.values[0, 0, 0]
    margin = braking_margin(game, wall, 5.0)
    assert np.all(v[margin > tol] >= 0.0)
    assert np.all(v[margin < -tol] < 0.0)
    assert np.any(v < 0.0) and np.any(v >= 0.0)  # the boundary is really inside the grid


def test_braking_on_an_unaligned_grid_errs_on_the_safe_side():
    """a_max = 6 on 1 m/s cells: braking steps of 0.6 m/s interpolate in speed, and the error
    accumulates over the ~30 braking steps from 20 m/s (semi-Lagrangian diffusion). It is
    conservative: no state past the closed-form boundary (by one cell) is called safe, and the
    safe set lost is within 4 m of braking distance."""
    wall = 50.0
    game = braking_game(wall=wall, accelerations=(-6.0, -3.0, 0.0, 2.0, 4.0))
    sol = solve(game, SolverSettings(tolerance=1e-7, max_iterations=500, dtype="float64"))
    v = sol.values[0, 0, 0]
    margin = braking_margin(game, wall, 6.0)
    assert np.all(v[margin < -1.1] < 0.0)
    assert np.all(v[margin > 4.0] >= 0.0)
    assert np.any((margin > 1.1) & (v < 0.0))  # the conservatism is real (documented)


def test_avoid_objective_keeps_exactly_the_states_that_can_stop_before_the_wall():
    """Avoid only (no target): safe for ever iff the ego can come to rest (v = 0, then x stays)
    before the wall, x + v^2 / (2 a_max) <= wall. Aligned grid as above; the avoid value also
    starts from g and never exceeds it, and a stopped ego keeps exactly its margin g."""
    wall, tol = 50.0, 1.1
    game = braking_game(wall=wall, dv=0.5, accelerations=(-5.0, 0.0, 4.0), objective="avoid")
    sol = solve(game, SolverSettings(tolerance=1e-7, max_iterations=500, dtype="float64"))
    assert sol.report.status is SolveStatus.CONVERGED
    v = sol.values[0, 0, 0]
    margin = braking_margin(game, wall, 5.0, stop_speed=0.0)
    assert np.all(v[margin > tol] >= 0.0)
    assert np.all(v[margin < -tol] < 0.0)
    assert np.any(v < 0.0) and np.any(v >= 0.0)
    g = game.failure[0, 0]
    assert np.all(v <= g + 1e-12)
    np.testing.assert_allclose(v[0], g[0], atol=1e-12)  # v = 0: stays put, keeps its margin
    with pytest.raises(ValueError, match="objective"):
        braking_game(objective="reach")


# --- separable backup == brute-force max-min --------------------------------------------------

@pytest.mark.parametrize("variant", ["deception-game", "pedestrian", "segway", "robust",
                                     "deception-game-avoid", "robust-avoid"])
def test_separable_backup_equals_brute_force(tiny, variant):
    game, _ = build_game(tiny, variant, dataclasses.replace(TINY, opponent_y=(1.0, 2.0)))
    values = np.random.default_rng(1).normal(size=game.grid.shape)
    one = game.separable_backup(values)
    np.testing.assert_allclose(one, game.brute_force_backup(values), rtol=0, atol=1e-12)
    # the belief rows split over threads: the very same numbers (min and max are exact)
    np.testing.assert_array_equal(game.separable_backup(values, threads=3), one)


@pytest.mark.parametrize("clip", [True, False])
def test_separable_equals_brute_force_with_interpolated_beliefs(clip):
    """sigma = 10 with the mixing floor: transitions land between belief nodes (with and
    without the clip at the exact next failure margin)."""
    sc = games.scenario("crossing-5d", sigma=10.0, belief_model="floored", belief_floor=0.02)
    cfg = dataclasses.replace(TINY, opponent_y=(1.0, 2.0), belief_nodes=7,
                              clip_next_failure=clip)
    game, info = build_game(sc, "deception-game", cfg)
    assert not info["belief_exact"]
    assert np.any(game._derived["b_frac"] > 0)
    values = np.random.default_rng(2).normal(size=game.grid.shape)
    one = game.separable_backup(values)
    np.testing.assert_allclose(one, game.brute_force_backup(values), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(game.separable_backup(values, threads=2), one)


@pytest.mark.parametrize("variant", ["deception-game", "robust", "segway-avoid"])
def test_clamped_low_edge_equals_brute_force_for_a_human_who_only_moves_down(variant):
    """Issue 17 designs: every type moves down (no u = 0), so the first opponent_y node has no
    speed inside the axis; ``opponent_low_edge="clamp"`` keeps the human on it."""
    sc = games.scenario("crossing-5d", pedestrian_box=(-2.0, -1.0), segway_box=(-8.0, -2.0),
                        likelihood_means=(0.0, -4.0), sigma=math.sqrt(16.0 / math.log(4.0)))
    cfg = dataclasses.replace(TINY, opponent_y=(-2.2, 0.0), opponent_speed_step=1.0)
    with pytest.raises(ValueError, match="admissible"):
        game, _ = build_game(sc, variant, cfg)
        game.separable_backup(np.zeros(game.grid.shape))
    game, info = build_game(sc, variant, dataclasses.replace(cfg, opponent_low_edge="clamp"))
    assert info["belief_exact"]
    assert info["opponent_speeds"] == [-8.0, -7.0, -6.0, -5.0, -4.0, -3.0, -2.0, -1.0]
    values = np.random.default_rng(3).normal(size=game.grid.shape)
    one = game.separable_backup(values)
    np.testing.assert_allclose(one, game.brute_force_backup(values), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(game.separable_backup(values, threads=2), one)


def test_low_edge_option_leaves_the_default_config_dict_unchanged():
    """The cache and bundle keys digest ``as_dict``: the new field appears only when set."""
    assert "opponent_low_edge" not in CrossingGridConfig().as_dict()
    clamp = CrossingGridConfig(opponent_low_edge="clamp")
    assert clamp.as_dict()["opponent_low_edge"] == "clamp"
    assert CrossingGridConfig.from_dict(clamp.as_dict()) == clamp
    with pytest.raises(ValueError, match="opponent_low_edge"):
        CrossingGridConfig(opponent_low_edge="wrap")


def test_default_belief_axis_is_the_exact_lattice():
    sc = games.scenario("crossing-5d")
    game, info = build_game(sc, "deception-game", dataclasses.replace(TINY,
                                                                      opponent_y=(1.0, 2.0)))
    s = game.grid.axis("belief")
    delta = math.log(4.0) / 4.0
    assert info["belief_exact"] and s.size == 21
    np.testing.assert_allclose(s, delta * np.arange(-10, 11), atol=1e-12)
    # thresholds sit on nodes: log-odds +-ln 4 are nodes 6 and 14
    assert abs(s[6] + math.log(4)) < 1e-12 and abs(s[14] - math.log(4)) < 1e-12
    # every transition is a whole number of nodes: -8 -> -3 steps, ..., +2 -> +2 steps
    steps = (game.belief_next[10] - s[10]) / delta
    np.testing.assert_allclose(steps, [-3, -2, -1, 0, 1, 2], atol=1e-9)
    # admissible speeds: at b = 0.8 both types (segway's -8 allowed), just above only pedestrian
    speeds = np.asarray(info["opponent_speeds"])
    assert game.opponent_allowed[14].tolist() == [True] * 6
    assert game.opponent_allowed[15].tolist() == [bool(-2 <= u <= 2) for u in speeds]
    assert game.opponent_allowed[5].tolist() == [bool(-8 <= u <= 0) for u in speeds]


# --- structure of the solution ---------------------------------------------------------------

def test_solutions_converge_and_report(tiny):
    for variant in ("deception-game", "segway"):
        game, _ = build_game(tiny, variant, TINY)
        sol = solve(game, SETTINGS)
        rep = sol.report
        assert rep.status is SolveStatus.CONVERGED
        assert rep.residual < SETTINGS.tolerance <= rep.residuals[-2]
        assert rep.iterations == len(rep.residuals)
        assert np.all(np.isfinite(sol.values))


def test_iteration_cap_is_reported(tiny):
    game, _ = build_game(tiny, "robust", TINY)
    sol = solve(game, SolverSettings(tolerance=1e-12, max_iterations=3, dtype="float64"))
    assert sol.report.residual == sol.report.residuals[-1] > 1e-12
    assert sol.report.status is SolveStatus.MAX_ITERATIONS and sol.report.iterations == 3


def test_robust_below_deception_game_below_nothing_gained_without_learning(tiny_solutions):
    """Robust lets the opponent use both types always: never above the Deception Game value.
    Each type alone is a subset of robust's set: never below robust."""
    dg = tiny_solutions["deception-game"][2].values
    rob = tiny_solutions["robust"][2].values
    ped = tiny_solutions["pedestrian"][2].values
    seg = tiny_solutions["segway"][2].values
    assert np.all(rob <= dg + 1e-12)
    assert np.all(rob <= ped + 1e-12) and np.all(rob <= seg + 1e-12)
    assert np.any(rob < dg - 1e-3)  # the belief matters somewhere (the test can fail)


def test_avoid_variants_are_ordered_like_their_opponent_sets(tiny):
    """Avoid iterates start from g and shrink; a smaller opponent set can only keep more:
    robust-avoid <= deception-game-avoid, robust-avoid <= each type's avoid value, and every
    avoid value <= g (equal k, as above)."""
    sols = {}
    for variant in ("deception-game-avoid", "pedestrian-avoid", "segway-avoid", "robust-avoid"):
        game, info = build_game(tiny, variant, TINY)
        assert info["objective"] == "avoid" and game.objective == "avoid"
        sols[variant] = solve(game, FIXED_K).values
        assert np.all(sols[variant] <= game.failure[None] + 1e-12)
    rob = sols["robust-avoid"]
    for name in ("deception-game-avoid", "pedestrian-avoid", "segway-avoid"):
        assert np.all(rob <= sols[name] + 1e-12)
    assert np.any(rob < sols["deception-game-avoid"] - 1e-3)


def test_larger_epsilon_never_gives_a_smaller_value(tiny):
    """epsilon in {0, 0.2, 0.5}: all on the lattice (log-odds 0 and -+ln 4); a tighter bound
    restricts the minimiser, so the value can only grow. epsilon = 0 is the robust value."""
    sols = {}
    for eps in (0.0, 0.2, 0.5):
        game, _ = build_game(tiny, "deception-game", TINY, thresholds=eps)
        sols[eps] = solve(game, FIXED_K).values
    assert np.all(sols[0.0] <= sols[0.2] + 1e-12)
    assert np.all(sols[0.2] <= sols[0.5] + 1e-12)
    rob_game, _ = build_game(tiny, "robust", TINY)
    rob = solve(rob_game, FIXED_K).values
    np.testing.assert_allclose(sols[0.0], np.broadcast_to(rob, sols[0.0].shape), atol=1e-12)


def test_one_hypothesis_belief_space_equals_belief_less(tiny):
    """Both types with the pedestrian's box and likelihood: in effect one hypothesis. The belief
    never moves, the bound never changes: the belief-space value equals the belief-less one at
    every belief."""
    ped = Hypothesis("pedestrian", BoxSet((-2.0,), (2.0,)))
    twin = Hypothesis("segway", BoxSet((-2.0,), (2.0,)))
    fam = HypothesisFamily("type", (ped, twin), threshold=0.2, sigma=TINY_SIGMA,
                           observed_axes=(0,))
    space = HypothesisSpace((fam,), (-8.0,), (2.0,))
    game_model = JointDynamics(tiny.dynamics, space, ClampedLogOddsUpdater(space, 1.0 / 17.0))
    one = dataclasses.replace(tiny, game=game_model)
    game, info = build_game(one, "deception-game", dataclasses.replace(TINY, belief_nodes=5))
    assert not info["belief_exact"]  # no belief motion at all
    dg = solve(game, SETTINGS).values
    bl_game, _ = build_game(one, "pedestrian", TINY)
    bl = solve(bl_game, SETTINGS).values
    np.testing.assert_allclose(dg, np.broadcast_to(bl, dg.shape), atol=1e-12)


def test_checkpoint_resumes_the_same_iterate(tiny, tmp_path):
    game, _ = build_game(tiny, "robust", TINY)
    settings = SolverSettings(tolerance=1e-9, max_iterations=6, dtype="float64",
                              checkpoint_every=3)
    ckpt = tmp_path / "ck.npz"
    first = solve(game, settings, checkpoint=ckpt)
    longer = dataclasses.replace(settings, max_iterations=9)
    resumed = solve(game, longer, checkpoint=ckpt)
    straight = solve(game, dataclasses.replace(longer, checkpoint_every=0))
    assert first.report.iterations == 6 and resumed.report.resumed_from == 6
    np.testing.assert_array_equal(resumed.values, straight.values)


@pytest.mark.parametrize("kwargs, match", [
    ({"tolerance": 0.0}, "tolerance"), ({"max_iterations": 0}, "max_iterations"),
    ({"dtype": "float16"}, "dtype"), ({"checkpoint_every": -1}, "checkpoint_every"),
    ({"threads": -1}, "threads")])
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SolverSettings(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"speed_nodes": 1}, "speed_nodes"), ({"ego_x_nodes": (50.0, 40.0)}, "ego_x_nodes"),
    ({"lateral_refine": 0}, "lateral_refine"), ({"opponent_y": (3.0, 1.0)}, "opponent_y")])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CrossingGridConfig(**kwargs)


def test_build_game_rejects_bad_layouts(tiny, crossing18d):
    with pytest.raises(ValueError, match="crossing-5d"):
        build_game(crossing18d, "robust", TINY)
    with pytest.raises(ValueError, match="variant"):
        build_game(tiny, "optimistic", TINY)
    with pytest.raises(ValueError, match="whole number"):
        build_game(tiny, "robust", dataclasses.replace(TINY, opponent_y=(0.0, 4.05)))
    with pytest.raises(ValueError, match="target line"):
        build_game(tiny, "robust", dataclasses.replace(TINY, ego_x_nodes=(86.0, 101.0)))
    with pytest.raises(ValueError, match="corners"):
        build_game(tiny, "robust", dataclasses.replace(TINY, accelerations=(-3.0, 4.0)))

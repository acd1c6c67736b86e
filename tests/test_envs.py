"""Gymnasium environments: API conformance, exact states, and equality with the simulator.

Independent answers used here: the batched simulator ``games.simulate.simulate`` (an episode is a
trial of it), ``Scenario.sample_initial`` (where a seeded reset must start), N single environments
(what the vector environment must equal) and the point-mass closed form of crossing-5d (one step of
``x' = v``, ``y' = w`` with no speed bound reached).
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import dgshield
import games
from dgshield.envs import CrossingEnv, CrossingVectorEnv
from games.joint import JointState
from games.simulate import Outcome, simulate
from planners import LaneKeeper, NoisilyRationalHuman

IDS = tuple(dgshield.ENV_IDS)
SCENARIOS = ("crossing-18d", "crossing-5d")
# check_env warnings that follow from documented choices (see dgshield/envs.py): positions are
# unbounded, and the action box is in physical units.
EXPECTED_WARNINGS = (
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
    "For Box action spaces, we recommend using a symmetric and normalized space",
)


@pytest.fixture(scope="module")
def scenarios():
    return {name: games.scenario(name) for name in SCENARIOS}


def _run_episode(env: CrossingEnv, keeper: LaneKeeper, obs: np.ndarray):
    """Play the lane keeper until the episode ends; return (outcome, steps, infos)."""
    sc = env.scenario
    infos, steps = [], 0
    while True:
        u = keeper.control(sc.from_observation(obs).physical)
        obs, _, terminated, truncated, info = env.step(u)
        infos.append(info)
        steps += 1
        if terminated or truncated:
            break
    assert not (terminated and truncated)
    if info["failed"]:
        outcome = Outcome.FAILED
    elif info["completed"]:
        outcome = Outcome.COMPLETED
    else:
        assert truncated
        outcome = Outcome.TIMEOUT
    return outcome, steps, infos


def _point_mass_state(p_x, p_y, v, y_h, b_ped=0.5):
    return JointState(np.array([p_x, p_y, v, y_h]), np.array([b_ped, 1.0 - b_ped]))


# --- registration and API conformance --------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_with_only_the_documented_warnings(env_id):
    env = gymnasium.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught
                  if not any(text in str(w.message) for text in EXPECTED_WARNINGS)]
    assert unexpected == []


@pytest.mark.parametrize("env_id", IDS)
def test_make_and_make_vec_build_the_registered_environments(env_id):
    scenario_name = dgshield.ENV_IDS[env_id]
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, CrossingEnv)
    assert env.unwrapped.scenario.name == scenario_name
    envs = gymnasium.make_vec(env_id, num_envs=8)
    assert isinstance(envs, CrossingVectorEnv)  # native, not SyncVectorEnv
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = envs.reset(seed=3)
    d = envs.scenario.observation_dim
    assert obs.shape == (8, d) and obs.dtype == np.float64
    assert obs in envs.observation_space
    obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert obs in envs.observation_space
    assert rewards.shape == terminated.shape == truncated.shape == (8,)
    assert info["belief"].shape == (8, envs.scenario.hypotheses.belief_dim)
    assert info["_failure_margin"].all()


# --- exact states ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_reset_with_state_sets_that_exact_state(name, scenarios):
    sc = scenarios[name]
    z = sc.sample_initial(11, [4])[0]
    z = JointState(z.physical + 0.123, z.belief)  # a state no distribution draws as such
    env = CrossingEnv(sc)
    for given in (z, sc.observation(z)):  # a JointState, or a flat observation vector
        obs, info = env.reset(seed=0, options={"state": given})
        np.testing.assert_array_equal(obs, sc.observation(z))
        state = env.get_state()
        np.testing.assert_array_equal(state.physical, z.physical)
        np.testing.assert_allclose(state.belief, z.belief, rtol=0, atol=1e-15)
        assert info["failure_margin"] == pytest.approx(float(sc.margins.failure(z.physical)))


@pytest.mark.parametrize("name", SCENARIOS)
def test_set_state_restores_a_state_and_its_clock(name, scenarios):
    """A rollout monitor's use: read the state, roll on, restore it, replay: same trajectory."""
    sc = scenarios[name]
    env = CrossingEnv(sc)
    env.reset(seed=2, options={"trial": 1})
    keeper = LaneKeeper()
    keeper.reset(sc, env.get_state(), [1], 2)
    for _ in range(3):
        env.step(keeper.control(env.get_state().physical))
    saved, clock = env.get_state(), env.elapsed_steps
    first = [env.step(keeper.control(env.get_state().physical))[0] for _ in range(4)]
    env.set_state(saved, elapsed_steps=clock)
    np.testing.assert_array_equal(env.get_state().physical, saved.physical)
    again = [env.step(keeper.control(env.get_state().physical))[0] for _ in range(4)]
    np.testing.assert_array_equal(np.array(again), np.array(first))


# --- the environment is the simulator --------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("opponent", ["noisily-rational", "random", "deceptive"])
def test_lane_keeper_episode_equals_the_simulator_trial(name, opponent, scenarios):
    sc = scenarios[name]
    seed, trial = 7, 3
    result = simulate(sc, LaneKeeper(), dgshield.make_opponent(opponent, sc), seed=seed,
                      trials=np.arange(5))
    env = CrossingEnv(sc, opponent)
    obs, info = env.reset(seed=seed, options={"trial": trial})
    assert info["trial"] == trial and info["seed"] == seed
    np.testing.assert_array_equal(env.get_state().physical, result.physical[trial, 0])
    keeper = LaneKeeper()
    keeper.reset(sc, env.get_state(), [trial], seed)
    outcome, steps, infos = _run_episode(env, keeper, obs)
    assert outcome == result.outcome[trial]
    assert steps == result.end_step[trial]
    np.testing.assert_allclose(env.get_state().physical, result.physical[trial, -1],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(env.get_state().belief, result.belief[trial, -1],
                               rtol=1e-12, atol=1e-12)
    applied = np.array([i["opponent_action"] for i in infos])
    np.testing.assert_allclose(applied, result.opponent_controls[trial, :steps],
                               rtol=1e-12, atol=1e-12)
    violated = [i["bound_violation"] for i in infos]  # the same steps as the simulator's count
    assert sum(violated) == result.violation_steps[trial]
    assert (violated.index(True) if any(violated) else -1) == result.first_violation_step[trial]


def test_the_info_flags_the_steps_that_leave_the_inferred_bound(scenarios):
    """Trial 12 of seed 7: the noisily rational human (unprojected) leaves the bound on some
    steps; the environment flags exactly the simulator's steps."""
    sc = scenarios["crossing-18d"]
    seed, trial = 7, 12
    result = simulate(sc, LaneKeeper(), dgshield.make_opponent("noisily-rational", sc),
                      seed=seed, trials=np.arange(trial + 1))
    assert result.violation_steps[trial] > 0
    env = CrossingEnv(sc, "noisily-rational")
    obs, _ = env.reset(seed=seed, options={"trial": trial})
    keeper = LaneKeeper()
    keeper.reset(sc, env.get_state(), [trial], seed)
    _, _, infos = _run_episode(env, keeper, obs)
    violated = [i["bound_violation"] for i in infos]
    assert sum(violated) == result.violation_steps[trial]
    assert violated.index(True) == result.first_violation_step[trial]


def test_episode_from_a_given_state_equals_the_simulator(scenarios):
    sc = scenarios["crossing-18d"]
    z = JointState(np.array([40.0, 4.0, 13.0, 0.0, 0.0, 85.0, 15.0]),
                   np.concatenate([[0.5, 0.5], np.full(9, 1 / 9)]))
    result = simulate(sc, LaneKeeper(), NoisilyRationalHuman(), seed=5,
                      initial=JointState(z.physical[None], z.belief[None]), trials=[9])
    env = CrossingEnv(sc)
    obs, _ = env.reset(seed=5, options={"state": z, "trial": 9})
    keeper = LaneKeeper()
    keeper.reset(sc, env.get_state(), [9], 5)
    outcome, steps, _ = _run_episode(env, keeper, obs)
    assert (outcome, steps) == (result.outcome[0], result.end_step[0])
    np.testing.assert_allclose(env.get_state().physical, result.physical[0, -1], rtol=1e-12,
                               atol=1e-12)


def test_projected_opponent_actions_lie_in_the_inferred_bound(scenarios):
    sc = scenarios["crossing-18d"]
    env = CrossingEnv(sc, "random")
    env.reset(seed=1)
    for _ in range(10):
        before = env.get_state()
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        bound = sc.hypotheses.inferred_bound(before.physical, before.belief)
        assert bound.contains(info["opponent_action"])
        np.testing.assert_array_equal(info["belief"], env.get_state().belief)
        if terminated or truncated:
            break


# --- termination, truncation, reward (closed form on the point mass) ---------------------------
def test_completion_terminates_with_progress_reward(scenarios):
    env = CrossingEnv(scenarios["crossing-5d"])
    env.reset(seed=0, options={"state": _point_mass_state(99.5, 3.0, 10.0, 15.0)})
    _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
    # x' = x + v dt + a dt^2 / 2 = 99.5 + 1.0 + 0.005
    assert reward == pytest.approx(1.005, abs=1e-12)
    assert info["target_margin"] == pytest.approx(0.505, abs=1e-12)
    assert (terminated, truncated, info["completed"], info["failed"]) == (True, False, True, False)


def test_failure_terminates(scenarios):
    env = CrossingEnv(scenarios["crossing-5d"])
    env.reset(seed=0, options={"state": _point_mass_state(50.0, 1.0, 10.0, 15.0)})
    _, _, terminated, truncated, info = env.step(np.array([0.0, -2.0]))
    # y' = 1.0 - 2 * 0.1 = 0.8 is below the road's lower limit 0.9
    assert info["failure_margin"] == pytest.approx(-0.1, abs=1e-12)
    assert (terminated, truncated, info["failed"], info["completed"]) == (True, False, True, False)


def test_time_limit_truncates_and_is_not_a_failure(scenarios):
    env = CrossingEnv(scenarios["crossing-5d"], time_limit_s=0.3)
    env.reset(seed=0, options={"state": _point_mass_state(50.0, 3.0, 10.0, 15.0)})
    flags = [env.step(np.array([0.0, 0.0]))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.array([0.0, 0.0]))


# --- vector environment == N single environments ----------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_vector_env_equals_single_envs(name, scenarios):
    sc = scenarios[name]
    n, seed, time_limit = 4, 21, 1.5
    vec = CrossingVectorEnv(n, sc, time_limit_s=time_limit, trial=10)
    singles = [CrossingEnv(sc, time_limit_s=time_limit) for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    next_trial = [10 + i for i in range(n)]
    single_obs = []
    for i, env in enumerate(singles):
        single_obs.append(env.reset(seed=seed, options={"trial": next_trial[i]})[0])
        next_trial[i] += n
    np.testing.assert_array_equal(obs, np.array(single_obs))
    rng = np.random.default_rng(0)
    lo, hi = vec.single_action_space.low, vec.single_action_space.high
    pending = np.zeros(n, dtype=bool)
    end_steps = set()
    for t in range(40):
        actions = rng.uniform(lo, hi, size=(n, lo.size))
        obs, rewards, terminated, truncated, info = vec.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:  # next-step autoreset: the vector env started trial next_trial[i]
                o, inf = env.reset(options={"trial": next_trial[i]})
                assert (rewards[i], terminated[i], truncated[i]) == (0.0, False, False)
                assert inf["trial"] == info["trial"][i] == next_trial[i]
                assert info["_seed"][i] and not info.get("_opponent_action", ~pending)[i]
                next_trial[i] += n
            else:
                o, r, te, tr, inf = env.step(actions[i])
                assert (r, te, tr) == (rewards[i], terminated[i], truncated[i])
                np.testing.assert_array_equal(inf["opponent_action"], info["opponent_action"][i])
                assert inf["failed"] == info["failed"][i]
                assert info["_opponent_action"][i] and not info.get("_seed", pending)[i]
                if te or tr:
                    end_steps.add(t)
            np.testing.assert_array_equal(o, obs[i])
            np.testing.assert_array_equal(inf["belief"], info["belief"][i])
            assert inf["failure_margin"] == info["failure_margin"][i]
        pending = terminated | truncated
    assert len(end_steps) >= 2  # episodes ended at different steps: the autoresets interleaved


def test_vector_env_trials_follow_the_documented_sequence(scenarios):
    sc = scenarios["crossing-5d"]
    vec = CrossingVectorEnv(3, sc, trial=5)
    obs, info = vec.reset(seed=8)
    np.testing.assert_array_equal(info["trial"], [5, 6, 7])
    np.testing.assert_array_equal(obs, sc.observation(sc.sample_initial(8, [5, 6, 7])))
    obs, info = vec.reset()  # continues: trial + num_envs
    np.testing.assert_array_equal(obs, sc.observation(sc.sample_initial(8, [8, 9, 10])))
    obs, info = vec.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(info["trial"][1], 12)
    np.testing.assert_array_equal(info["_trial"], [False, True, False])
    np.testing.assert_array_equal(obs, sc.observation(sc.sample_initial(8, [8, 12, 10])))
    states = sc.sample_initial(30, [0, 1, 2])
    obs, _ = vec.reset(options={"state": states})
    np.testing.assert_array_equal(obs, sc.observation(states))


class _StillOpponent:
    """Stands still and logs who was asked to act, at which episode step, for how many rows."""

    projected = False
    calls: list[tuple[int, int, int]] = []

    def reset(self, scenario, initial, trials, seed):
        pass

    def act(self, z, ego_control, step):
        _StillOpponent.calls.append((id(self), step, z.physical.shape[0]))
        return np.zeros((z.physical.shape[0], 1))


def test_reset_mid_episode_retires_the_old_opponent(scenarios):
    """The opponent template is copied per group of sub-envs that start together; a new episode
    restarts the opponent's step count at 0 and the old episode's opponent is not asked again."""
    vec = CrossingVectorEnv(3, scenarios["crossing-5d"], _StillOpponent())
    vec.reset(seed=0)
    vec.step(np.zeros((3, 2)))
    vec.step(np.zeros((3, 2)))
    vec.reset(options={"reset_mask": np.array([True, False, False])})
    _StillOpponent.calls.clear()
    vec.step(np.zeros((3, 2)))
    (old, old_step, old_rows), (new, new_step, new_rows) = _StillOpponent.calls
    assert old != new and (old_step, new_step) == (2, 0) and (old_rows, new_rows) == (3, 1)
    vec.reset(seed=1)
    _StillOpponent.calls.clear()
    vec.step(np.zeros((3, 2)))
    assert [(step, rows) for _, step, rows in _StillOpponent.calls] == [(0, 3)]


# --- seeding ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
def test_seeded_resets_are_the_simulator_trials(name, scenarios):
    sc = scenarios[name]
    env = CrossingEnv(sc, trial=2)
    first = [env.reset(seed=4)[0]] + [env.reset()[0] for _ in range(2)]
    np.testing.assert_array_equal(np.array(first), sc.observation(sc.sample_initial(4, [2, 3, 4])))
    again = [env.reset(seed=4)[0]] + [env.reset()[0] for _ in range(2)]
    np.testing.assert_array_equal(np.array(again), np.array(first))
    other = env.reset(seed=5)[0]
    assert not np.array_equal(other, first[0])


def test_same_seed_same_episode(scenarios):
    sc = scenarios["crossing-18d"]
    runs = []
    for _ in range(2):
        env = CrossingEnv(sc)
        obs, _ = env.reset(seed=9)
        trajectory = [obs]
        for _ in range(20):
            obs, *_ = env.step(np.array([0.5, 0.1]))
            trajectory.append(obs)
        runs.append(np.array(trajectory))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_unseeded_first_reset_draws_a_seed():
    env = CrossingEnv("crossing-5d")
    _, info = env.reset()
    assert isinstance(info["seed"], int) and info["seed"] >= 0


# --- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("action, error, match", [
    (np.array([4.5, 0.0]), ValueError, "no clipping"),      # a above 4
    (np.array([0.0, -2.6]), ValueError, "no clipping"),     # omega below -2.5
    (np.array([0.0]), ValueError, r"expected shape \(2,\)"),
    (np.array([[0.0, 0.0]]), ValueError, r"expected shape \(2,\)"),
    (np.array([np.nan, 0.0]), ValueError, "finite"),
    ("fast", TypeError, "array of numbers"),
])
def test_bad_actions_raise(action, error, match):
    env = CrossingEnv("crossing-18d")
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        CrossingEnv("crossing-5d").step(np.zeros(2))


def _bad_states(sc5):
    good = _point_mass_state(50.0, 3.0, 10.0, 15.0)
    return [
        (_point_mass_state(90.0, 3.0, 10.0, 3.5), "safe start"),           # on the human
        (_point_mass_state(50.0, 0.5, 10.0, 15.0), "safe start"),          # off the road
        (_point_mass_state(50.0, 3.0, 25.0, 15.0), r"expected v in \[0, 20\]"),
        (JointState(good.physical, np.array([0.7, 0.7])), "sum to 1"),
        (np.array([50.0, 3.0, 10.0, 15.0, 1.5]), "non-negative probabilities"),
        # within the simplex check's 1e-6 tolerance, but outside the observation space
        (JointState(good.physical, np.array([-5e-7, 1 + 5e-7])), r"b_pedestrian in \[0, 1\]"),
        (np.array([50.0, 3.0, 10.0]), r"expected shape \(\.\.\., 5\)"),
        (np.array([[50.0, 3.0, 10.0, 15.0, 0.5]]), r"expected batch shape \(\)"),
        (np.array([50.0, 3.0, np.nan, 15.0, 0.5]), "finite"),
    ]


def test_bad_states_raise(scenarios):
    sc = scenarios["crossing-5d"]
    env = CrossingEnv(sc)
    for state, match in _bad_states(sc):
        with pytest.raises(ValueError, match=match):
            env.reset(seed=0, options={"state": state})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="safe start"):
        env.set_state(_point_mass_state(90.0, 3.0, 10.0, 3.5))


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(scenario="crossing-99d"), ValueError, "unknown scenario"),
    (dict(scenario=3), TypeError, "scenario name or a Scenario"),
    (dict(opponent="telepath"), ValueError, "unknown opponent"),
    (dict(opponent=NoisilyRationalHuman(), opponent_options={"control_cost": 2.0}), ValueError,
     "opponent_options"),
    (dict(opponent=object()), TypeError, "Opponent"),
    (dict(time_limit_s=-1.0), ValueError, "time_limit_s"),
    (dict(trial=-1), ValueError, "non-negative int"),
    (dict(distribution="nowhere"), ValueError, "distribution"),
    (dict(render_mode="human"), ValueError, "render_mode"),
])
def test_bad_constructor_arguments_raise(kwargs, error, match):
    with pytest.raises(error, match=match):
        CrossingEnv(**kwargs)


def test_bad_reset_options_raise(scenarios):
    sc = scenarios["crossing-5d"]
    env = CrossingEnv(sc)
    with pytest.raises(ValueError, match="expected keys among"):
        env.reset(options={"stat": None})
    with pytest.raises(ValueError, match="non-negative int"):
        env.reset(options={"trial": -3})
    vec = CrossingVectorEnv(2, sc)
    with pytest.raises(TypeError, match="one int shared"):
        vec.reset(seed=[1, 2])
    with pytest.raises(RuntimeError, match="full reset"):
        vec.reset(options={"reset_mask": np.array([True, False])})
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected batch shape \(2,\)"):
        vec.reset(options={"state": sc.sample_initial(0, [0, 1, 2])})
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="2 non-negative ints"):
        vec.reset(options={"trial": [0]})
    with pytest.raises(ValueError, match=r"expected shape \(2, 2\)"):
        vec.step(np.zeros(2))
    with pytest.raises(ValueError, match="num_envs"):
        CrossingVectorEnv(0, sc)

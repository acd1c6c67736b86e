"""ShieldWrapper: shields the actions of a Gymnasium loop and tracks the belief itself."""

import numpy as np
import pytest

import games
from dgshield.envs import CrossingEnv, CrossingVectorEnv
from shield.core import Shield
from shield.gym_wrapper import ShieldVectorWrapper, ShieldWrapper

SC = games.scenario("crossing-5d")


class ThresholdQ:
    """Q = c - u_0: accelerating harder is less safe (a stub with a known answer)."""

    def __init__(self, c):
        self.c = c

    def value(self, z):
        return np.full(z.physical.shape[0], self.c)

    def q_value(self, z, u):
        return self.c - u[:, 0]


class Brake:
    def control(self, z):
        return np.tile([-6.0, 0.0], (z.physical.shape[0], 1))


def _wrapped(track_belief=False, c=1.0, prior=None):
    env = CrossingEnv("crossing-5d", opponent="noisily-rational")
    shield = Shield(SC, fallback=Brake(), value_function=ThresholdQ(c))
    return ShieldWrapper(env, shield, track_belief=track_belief, prior=prior)


def test_actions_are_shielded_and_reported_in_info():
    env = _wrapped(c=1.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.0]))  # Q = 0.5 >= 0: passes
    assert info["shield"]["reason"] == "CERTIFIED" and info["shield"]["control"] == [0.5, 0.0]
    _, _, _, _, info = env.step(np.array([2.0, 0.0]))  # Q = -1: switched to braking
    assert info["shield"]["reason"] == "SWITCHED" and info["shield"]["control"] == [-6.0, 0.0]
    assert info["shield"]["intervened"] is True


def test_tracked_belief_equals_the_environment_belief():
    start = SC.sample_initial(3, [0])
    tracked = _wrapped(track_belief=True, prior=start.belief[0])
    obs, _ = tracked.reset(seed=3, options={"state": SC.observation(start)[0]})
    for _ in range(20):
        obs, _, terminated, truncated, _ = tracked.step(np.array([0.0, 0.0]))
        env_belief = SC.from_observation(obs).belief
        assert np.allclose(tracked.joint_state.belief, env_belief, atol=1e-12)
        if terminated or truncated:
            break


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="before reset"):
        _wrapped().step(np.zeros(2))


def test_the_wrapper_of_a_value_source_uses_the_sources_shield():
    from dgshield.registry import ValueSource, make_shield, register_value_source
    from shield.core import ShieldConfig

    def source(scenario):
        return ValueSource(ThresholdQ(1.0), Brake(), None,
                           shield_config=ShieldConfig(margin=0.7), origin={"value_source": "t"})

    register_value_source("stub-gym", source, "test stub", replace=True)
    env = ShieldWrapper(CrossingEnv("crossing-5d", opponent="noisily-rational"),
                        make_shield("stub-gym", SC))
    assert env.shield.config.margin == 0.7 and env.shield.describe()["config_from"] == \
        "value source"
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.0]))  # Q = 0.5 < 0.7: the source's margin
    assert info["shield"]["reason"] == "SWITCHED"
    over = ShieldWrapper(CrossingEnv("crossing-5d", opponent="noisily-rational"),
                         make_shield("stub-gym", SC, shield_overrides={"margin": 0.0}))
    over.reset(seed=0)
    _, _, _, _, info = over.step(np.array([0.5, 0.0]))
    assert info["shield"]["reason"] == "CERTIFIED"


class RowQ:
    """Q = c_k - u_0 with c_k read from the state (x position): rows get different answers."""

    def value(self, z):
        return np.ones(z.physical.shape[0])

    def q_value(self, z, u):
        return 1.0 + 0.1 * np.tanh(z.physical[:, 0]) - u[:, 0]


def _vector(n=6, track_belief=False):
    env = CrossingVectorEnv(n, "crossing-5d", opponent="noisily-rational")
    shield = Shield(SC, fallback=Brake(), value_function=RowQ())
    return ShieldVectorWrapper(env, shield, track_belief=track_belief)


def test_the_vector_wrapper_decides_every_row_as_a_shield_alone_would():
    env = _vector(6)
    env.reset(seed=4)
    alone = Shield(SC, fallback=Brake(), value_function=RowQ())
    rng = np.random.default_rng(0)
    for _ in range(15):
        z = env.joint_state
        actions = rng.uniform([-6.0, -2.5], [4.0, 2.5], size=(6, 2))
        actions[2] = np.nan  # a broken row: its fallback, nobody else's
        _, _, _, _, infos = env.step(actions)
        for k in range(6):
            d = alone.filter(z[k], actions[k])
            assert infos["shield"]["reason"][k] == d.reasons()[0]
            assert np.allclose(infos["shield"]["control"][k], d.control)
        assert infos["shield"]["reason"][2] == "BAD_NOMINAL"


def test_the_vector_wrapper_restarts_the_belief_of_a_reset_sub_environment():
    """Next-step autoreset: a row that ended at step t shows a new episode's first observation at
    t + 1, and its tracked belief restarts from the prior there; every other row is updated once
    with the opponent's action of that step."""
    env = _vector(4, track_belief=True)
    env.reset(seed=1)
    prior = SC.hypotheses.uniform_belief()
    ended_before, restarts = np.zeros(4, dtype=bool), 0
    for _ in range(SC.max_steps + 5):
        before = env.joint_state
        _, _, terminated, truncated, infos = env.step(np.tile([4.0, 0.0], (4, 1)))
        after = env.joint_state
        applied = np.asarray(infos.get("opponent_action", np.zeros((4, 1))), float)
        expected = SC.updater.update(before.belief, before.physical, applied)
        expected[ended_before] = prior
        assert np.allclose(after.belief, expected, atol=1e-12)
        restarts += int(ended_before.sum())
        ended_before = np.asarray(terminated) | np.asarray(truncated)
        if restarts >= 2:
            break
    assert restarts >= 2


def test_recovering_shield_reports_violations_in_info():
    """With a violation monitor the wrapper tells the shield each applied opponent action; the
    unmodelled adversary leaves the bound, and the step after, info says the row recovers."""
    from shield.recovery import RecoveringShield, RecoveryConfig

    env = CrossingEnv("crossing-5d", opponent="belief-adversary-unmodeled")
    primary = Shield(SC, fallback=Brake(), value_function=ThresholdQ(1.0))
    robust = Shield(SC, fallback=Brake(), value_function=ThresholdQ(-1.0))
    wrapped = ShieldWrapper(env, RecoveringShield(primary, robust, RecoveryConfig(hold_steps=3)))
    wrapped.reset(seed=0)
    seen = []
    for _ in range(60):
        _, _, terminated, truncated, info = wrapped.step(np.array([0.5, 0.0]))
        seen.append((info["bound_violation"], info["shield"]["recovering"],
                     info["shield"]["reason"]))
        if terminated or truncated:
            break
    violated = [k for k, (v, _, _) in enumerate(seen) if v]
    assert violated and violated[0] + 1 < len(seen)  # seed 0 leaves the bound early
    k = violated[0]
    assert not any(r for _, r, _ in seen[:k + 1])
    assert seen[k + 1][1] and seen[k + 1][2] == "SWITCHED"  # the robust shield decides


def test_recovering_shield_without_reported_opponent_actions_is_not_fed_made_up_ones(caplog):
    """An environment whose info lacks the opponent's action: the wrapper does not invent one
    (no crash, no violation), and the recovering shield warns that it is blind."""
    import logging

    import gymnasium

    from shield.recovery import RecoveringShield

    class DropAction(gymnasium.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            info = {k: v for k, v in info.items() if k != "opponent_action"}
            return obs, r, term, trunc, info

    env = DropAction(CrossingEnv("crossing-5d", opponent="belief-adversary-unmodeled"))
    primary = Shield(SC, fallback=Brake(), value_function=ThresholdQ(1.0))
    robust = Shield(SC, fallback=Brake(), value_function=ThresholdQ(-1.0))
    wrapped = ShieldWrapper(env, RecoveringShield(primary, robust))
    wrapped.reset(seed=0)
    with caplog.at_level(logging.WARNING, logger="shield.recovery"):
        for _ in range(5):
            _, _, terminated, truncated, info = wrapped.step(np.array([0.5, 0.0]))
            assert info["shield"]["recovering"] is False
    assert any("without observe" in r.message for r in caplog.records)

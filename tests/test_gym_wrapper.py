"""ShieldWrapper: shields the actions of a Gymnasium loop and tracks the belief itself."""

import numpy as np
import pytest

import games
from shield.core import Shield
from shield.envs import CrossingEnv
from shield.gym_wrapper import ShieldWrapper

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
    from shield.core import ShieldConfig
    from shield.registry import ValueSource, register_value_source

    def source(scenario):
        return ValueSource(ThresholdQ(1.0), Brake(), None,
                           shield_config=ShieldConfig(margin=0.7), origin={"value_source": "t"})

    register_value_source("stub-gym", source, "test stub", replace=True)
    env = ShieldWrapper.of_value_source(CrossingEnv("crossing-5d", opponent="noisily-rational"),
                                        "stub-gym")
    assert env.shield.config.margin == 0.7 and env.shield.describe()["config_from"] == \
        "value source"
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.0]))  # Q = 0.5 < 0.7: the source's margin
    assert info["shield"]["reason"] == "SWITCHED"
    over = ShieldWrapper.of_value_source(CrossingEnv("crossing-5d", opponent="noisily-rational"),
                                         "stub-gym", shield_overrides={"margin": 0.0})
    over.reset(seed=0)
    _, _, _, _, info = over.step(np.array([0.5, 0.0]))
    assert info["shield"]["reason"] == "CERTIFIED"

"""``ShieldWrapper``: a Gymnasium wrapper that shields the agent's actions.

Every ``step(action)`` passes the action through ``Shield.filter`` at the current joint state and
steps the wrapped environment with the returned control; ``info["shield"]`` carries the decision
(control, intervened, reason, the monitor's value, the time spent). The joint state comes from
the observation in one of two ways:

* ``track_belief=False`` (default): the observation is the scenario's flat joint observation
  (as the ``dgshield/Crossing*`` environments give), read with ``scenario.from_observation``.
* ``track_belief=True``: the wrapper runs the learning dynamics itself, for loops that give raw
  observations. The physical state is ``physical_from_obs(obs)`` (default: the first n entries),
  the opponent's action of the last step is ``opponent_action_from_info(info)`` (default:
  ``info["opponent_action"]``), and the belief starts at ``prior`` (default uniform) and is
  updated exactly once per step with the scenario's updater.

Latches are reset on every ``reset``.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium
import numpy as np

from games.joint import JointState

from .core import Shield

__all__ = ["ShieldWrapper"]


class ShieldWrapper(gymnasium.Wrapper):
    def __init__(self, env: gymnasium.Env, shield: Shield, *, track_belief: bool = False,
                 prior=None, physical_from_obs: Callable | None = None,
                 opponent_action_from_info: Callable | None = None):
        super().__init__(env)
        self.shield = shield
        self.scenario = shield.scenario
        self.track_belief = bool(track_belief)
        n = self.scenario.dynamics.state_dim
        self._physical = physical_from_obs or (lambda obs: np.asarray(obs, float)[:n])
        self._opponent = opponent_action_from_info or (lambda info: info["opponent_action"])
        space = self.scenario.hypotheses
        self._prior = space.uniform_belief() if prior is None else space.validate_belief(
            np.asarray(prior, float), "prior")
        self._z: JointState | None = None

    @classmethod
    def of_value_source(cls, env: gymnasium.Env, value: str, scenario=None,
                        shield_overrides: dict | None = None, **kwargs) -> ShieldWrapper:
        """Wrap ``env`` with the shield of the value source named ``value`` (its calibrated
        configuration, ``shield_overrides`` on top); ``scenario`` defaults to the env's
        ``scenario`` attribute. Other keywords go to the constructor."""
        from .registry import make_shield

        scenario = scenario if scenario is not None else getattr(env.unwrapped, "scenario", None)
        if scenario is None:
            raise ValueError("of_value_source: expected a scenario (the env has no 'scenario' "
                             "attribute), got None")
        return cls(env, make_shield(value, scenario, shield_overrides=shield_overrides),
                   **kwargs)

    def _state_from(self, obs, info, previous: JointState | None) -> JointState:
        if not self.track_belief:
            return self.scenario.from_observation(obs)
        x = np.asarray(self._physical(obs), dtype=np.float64)
        if previous is None:
            return JointState(x, self._prior.copy())
        u_o = np.asarray(self._opponent(info), dtype=np.float64)
        belief = self.scenario.updater.update(previous.belief, previous.physical, u_o)
        return JointState(x, belief)

    @property
    def joint_state(self) -> JointState | None:
        """The joint state the shield sees now (None before reset)."""
        return self._z

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.shield.reset(1)
        self._z = self._state_from(obs, info, None)
        return obs, info

    def step(self, action):
        if self._z is None:
            raise RuntimeError("ShieldWrapper.step called before reset")
        decision = self.shield.filter(self._z, np.asarray(action, dtype=np.float64))
        obs, reward, terminated, truncated, info = self.env.step(decision.control)
        info = dict(info)
        info["shield"] = decision.as_dict()
        self._z = self._state_from(obs, info, self._z)
        return obs, reward, terminated, truncated, info

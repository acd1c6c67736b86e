"""``ShieldWrapper`` / ``ShieldVectorWrapper``: Gymnasium wrappers that shield the agent's actions.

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

Latches are reset on every ``reset``. A shield with a violation monitor
(``shield.recovery.RecoveringShield``) is told the opponent's applied action of every step
(``opponent_action_from_info``, as above) and ``info["shield"]`` then also carries ``recovering``
and ``violation``.

``ShieldVectorWrapper`` does the same for a Gymnasium vector environment (``gymnasium.vector``,
e.g. ``dgshield/Crossing18D-v0`` made with ``gymnasium.make_vec`` or ``CrossingVectorEnv``, or
the vector environments of stable-baselines3-style training loops): every sub-environment's action
is filtered in one batched ``Shield.filter`` call, ``infos["shield"]`` holds the decision's
arrays (one entry per sub-environment), and a sub-environment that starts a new episode
(autoreset, ``metadata["autoreset_mode"]`` next-step or same-step) gets a fresh belief and
cleared latches. Rows do not affect each other (``Shield`` decides each row on its own).

The shield of a named value source: ``ShieldWrapper(env, dgshield.make_shield("deception-game",
scenario))``.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium
import numpy as np

from games.joint import JointState

from .core import Shield

__all__ = ["ShieldWrapper", "ShieldVectorWrapper"]


class _JointStateReader:
    """The joint state behind observations (flat joint observation, or tracked belief)."""

    def __init__(self, shield: Shield, track_belief: bool, prior, physical_from_obs,
                 opponent_action_from_info):
        self.scenario = shield.scenario
        self.track_belief = bool(track_belief)
        n = self.scenario.dynamics.state_dim
        self.physical = physical_from_obs or (lambda obs: np.asarray(obs, float)[..., :n])
        self.opponent = opponent_action_from_info or (lambda info: info["opponent_action"])
        self.custom_opponent = opponent_action_from_info is not None
        space = self.scenario.hypotheses
        self.prior = space.uniform_belief() if prior is None else space.validate_belief(
            np.asarray(prior, float), "prior")

    def observed_action(self, info, custom: bool):
        """The opponent's applied action for a violation monitor, or None when the environment
        does not report it (the monitor is then not told, and warns; never a made-up action)."""
        if not custom and "opponent_action" not in info:
            return None
        return np.asarray(self.opponent(info), dtype=float)

    def first(self, obs) -> JointState:
        if not self.track_belief:
            return self.scenario.from_observation(obs)
        x = np.asarray(self.physical(obs), dtype=np.float64)
        return JointState(x, np.broadcast_to(self.prior, x.shape[:-1] + self.prior.shape).copy())

    def next(self, obs, info, previous: JointState) -> JointState:
        if not self.track_belief:
            return self.scenario.from_observation(obs)
        x = np.asarray(self.physical(obs), dtype=np.float64)
        u_o = np.asarray(self.opponent(info), dtype=np.float64)
        belief = self.scenario.updater.update(previous.belief, previous.physical, u_o)
        return JointState(x, belief)


class ShieldWrapper(gymnasium.Wrapper):
    def __init__(self, env: gymnasium.Env, shield: Shield, *, track_belief: bool = False,
                 prior=None, physical_from_obs: Callable | None = None,
                 opponent_action_from_info: Callable | None = None):
        super().__init__(env)
        self.shield = shield
        self.scenario = shield.scenario
        self.track_belief = bool(track_belief)
        self._reader = _JointStateReader(shield, track_belief, prior, physical_from_obs,
                                         opponent_action_from_info)
        self._z: JointState | None = None

    @property
    def joint_state(self) -> JointState | None:
        """The joint state the shield sees now (None before reset)."""
        return self._z

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.shield.reset(1)
        self._z = self._reader.first(obs)
        return obs, info

    def step(self, action):
        if self._z is None:
            raise RuntimeError("ShieldWrapper.step called before reset")
        decision = self.shield.filter(self._z, np.asarray(action, dtype=np.float64))
        obs, reward, terminated, truncated, info = self.env.step(decision.control)
        info = dict(info)
        seen = (self._reader.observed_action(info, self._reader.custom_opponent)
                if hasattr(self.shield, "observe") else None)
        if seen is not None:
            self.shield.observe(self._z, seen)
        info["shield"] = decision.as_dict()
        self._z = self._reader.next(obs, info, self._z)
        return obs, reward, terminated, truncated, info


class ShieldVectorWrapper(gymnasium.vector.VectorWrapper):
    """Shield every sub-environment of a vector environment in one batched decision (see the
    module docstring). ``infos["shield"]``: ``control (N, m)``, ``intervened (N,)``, ``reason
    (N,)`` reason names, ``nominal_value (N,)`` and the call's ``time_s``."""

    def __init__(self, env: gymnasium.vector.VectorEnv, shield: Shield, *,
                 track_belief: bool = False, prior=None,
                 physical_from_obs: Callable | None = None,
                 opponent_action_from_info: Callable | None = None):
        super().__init__(env)
        self.shield = shield
        self.scenario = shield.scenario
        self._custom_opponent = opponent_action_from_info is not None
        if opponent_action_from_info is None:  # rows that only restarted report no action
            m_o = self.scenario.dynamics.opponent.control_dim
            n_envs = self.num_envs

            def opponent_action_from_info(infos):
                return infos.get("opponent_action", np.zeros((n_envs, m_o)))
        self._reader = _JointStateReader(shield, track_belief, prior, physical_from_obs,
                                         opponent_action_from_info)
        mode = env.metadata.get("autoreset_mode", gymnasium.vector.AutoresetMode.NEXT_STEP)
        if mode not in (gymnasium.vector.AutoresetMode.NEXT_STEP,
                        gymnasium.vector.AutoresetMode.SAME_STEP):
            raise ValueError(f"ShieldVectorWrapper: expected a next-step or same-step autoreset "
                             f"vector environment, got {mode}")
        self._same_step = mode == gymnasium.vector.AutoresetMode.SAME_STEP
        self._z: JointState | None = None
        self._restarting = np.zeros(self.num_envs, dtype=bool)

    @property
    def joint_state(self) -> JointState | None:
        """The batched joint state the shield sees now (None before reset)."""
        return self._z

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.shield.reset(self.num_envs)
        self._z = self._reader.first(obs)
        self._restarting[:] = False
        return obs, infos

    def step(self, actions):
        if self._z is None:
            raise RuntimeError("ShieldVectorWrapper.step called before reset")
        actions = np.asarray(actions, dtype=np.float64)
        decision = self.shield.filter(self._z, actions)
        obs, rewards, terminated, truncated, infos = self.env.step(decision.control)
        infos = dict(infos)
        infos["shield"] = {"control": decision.control, "intervened": decision.intervened,
                           "reason": np.array(decision.reasons()),
                           "nominal_value": decision.nominal_value, "time_s": decision.time_s}
        seen = (self._reader.observed_action(infos, self._custom_opponent)
                if hasattr(self.shield, "observe") else None)
        if seen is not None:
            # rows that only restarted report no action: their tracker state is reset below
            self.shield.observe(self._z, seen, ~self._restarting)
        if decision.recovering is not None:
            infos["shield"]["recovering"] = decision.recovering
            infos["shield"]["violation"] = decision.violation
        z = self._reader.next(obs, infos, self._z)
        # sub-environments whose observation is a new episode's first one: a fresh belief and
        # no latch (same-step: the ones that ended now; next-step: the ones that ended before)
        done = np.asarray(terminated) | np.asarray(truncated)
        fresh = done if self._same_step else self._restarting
        if fresh.any():
            start = self._reader.first(np.asarray(obs)[fresh])
            physical, belief = np.array(z.physical, dtype=np.float64), np.array(z.belief)
            physical[fresh], belief[fresh] = start.physical, start.belief
            z = JointState(physical, belief)
            self.shield.reset_rows(fresh)
        self._restarting = done.copy()
        self._z = z
        return obs, rewards, terminated, truncated, infos

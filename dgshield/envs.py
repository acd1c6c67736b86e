"""Gymnasium environments of the crossing scenarios: one episode per trial of the simulator.

``CrossingEnv`` (a ``gymnasium.Env``) and ``CrossingVectorEnv`` (a native batched
``gymnasium.vector.VectorEnv``) run the same closed loop as ``games.simulate.simulate``, with the
agent in the place of the ego policy::

    u_o      = opponent.act(z_t, u_e, t)             # checked inside the opponent's box
    z_{t+1}  = F(z_t, u_e, u_o)                      # game.step_unchecked, projected onto the
                                                     # inferred bound iff opponent.projected
    terminated = g(x_{t+1}) < 0  or  l(x_{t+1}) >= 0   (failure, or completion without failure)
    truncated  = not terminated  and  t + 1 == max_steps   (a time-out, never a failure)

Registered ids (registered when this module is imported, i.e. by ``import shield``):

* ``dgshield/Crossing18D-v0``: ``crossing-18d``, observation 18 numbers, action ``[a, omega]``;
* ``dgshield/Crossing5D-v0``: ``crossing-5d``, observation 5 numbers, action ``[a, w]``.

``gymnasium.make(id, **kwargs)`` and ``gymnasium.make_vec(id, num_envs=N, **kwargs)`` (the
latter uses ``CrossingVectorEnv``) accept the constructor keywords below. The specs set no
``max_episode_steps``: the environments truncate by themselves (a ``TimeLimit`` wrapper on top
would mark an episode that fails on its last step as truncated too).

Spaces
------
Observation: ``scenario.observation(z)`` (``[physical state, belief entries]``, the layout of
``scenario.observation_names``), a float64 ``Box``. Coordinates with an exact bound have it (ego
speed ``v`` and steering angle ``delta`` within the dynamics' bounds, heading ``psi`` in
``[-pi, pi]``, belief entries in ``[0, 1]``); positions are unbounded (``-inf, inf``), which is
the honest bound and makes ``check_env`` warn that the box is infinite. Action: the ego control box
in physical units (e.g. ``a in [-6, 4] m/s^2``), float64; ``check_env`` warns that it is not
normalised to ``[-1, 1]``: wrap with ``gymnasium.wrappers.RescaleAction`` where an agent wants
that. Those three warnings are the only ones ``check_env`` gives (tests/test_envs.py checks it).

Actions are never clipped: an action that is non-finite, of the wrong shape or outside the box
(beyond the dynamics' 1e-9 tolerance) raises ``ValueError``. (``check_env`` only ever samples
actions from the action space, so this is compatible with it.) Stepping before ``reset`` or after
the episode ended raises ``RuntimeError``.

Reward and info
---------------
Reward: the ego's progress along x during the step, ``x_{t+1} - x_t`` in metres (a task reward;
safety is not folded into it). Safety RL reads the margins from the info instead (>= 0 safe):

* ``failure_margin`` g(x_{t+1}), ``target_margin`` l(x_{t+1}), ``failed``, ``completed``,
  ``opponent_action`` (the opponent action applied, after projection), ``belief`` (the full
  belief b_{t+1}), ``trial``, ``bound_violation`` (the applied action lay outside the inferred
  bound of b_t: the inference hypothesis failed on this step, ``games.violation``);
* after ``reset``: ``failure_margin``, ``target_margin``, ``belief`` of the start, ``trial`` and
  ``seed``.

Seeds and trials
----------------
Episodes are trials of the batched simulator: the episode with seed ``s`` and trial index ``t``
starts from ``scenario.sample_initial(s, [t])`` and its opponent is reset with
``(seed=s, trials=[t])``, so it reproduces trial ``t`` of ``simulate(..., seed=s, trials=...)``
exactly when the agent plays the same ego controls. ``reset(seed=s)`` starts trial ``trial`` (the
constructor argument, default 0); each later ``reset()`` without a seed moves on to the next trial
(``CrossingEnv``: t + 1; ``CrossingVectorEnv``: t + num_envs, see there); ``options={"trial": t}``
picks trial ``t`` explicitly. A first ``reset()`` without any seed draws ``s`` from the
environment's ``np_random`` (itself seeded at random by Gymnasium).

Setting the state
-----------------
``reset(options={"state": z})`` starts from ``z`` exactly: a ``JointState`` or a flat observation
vector (belief entries that the observation leaves out are completed by
``scenario.from_observation``). The state is validated: shape, finiteness, beliefs on the simplex,
coordinates inside the observation space and a safe start (failure margin >= 0), else
``ValueError``. ``get_state()`` / ``set_state(z)`` read and write the joint state mid-episode.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import games
from games.joint import JointState
from games.scenario import Scenario
from games.simulate import Opponent
from games.termination import step_outcome
from games.violation import bound_violation

from .registry import make_opponent

__all__ = ["CrossingEnv", "CrossingVectorEnv", "ENV_IDS", "observation_space", "action_space"]

ENV_IDS = {"dgshield/Crossing18D-v0": "crossing-18d", "dgshield/Crossing5D-v0": "crossing-5d"}
_ACTION_TOL = 1e-9  # the dynamics' tolerance for controls on the boundary of their box
_STATE_BOUNDS = {"v": "speed_bounds", "delta": "steer_bounds"}


# --- spaces ----------------------------------------------------------------------------------
def observation_space(scenario: Scenario) -> spaces.Box:
    """The float64 box of ``scenario.observation(z)`` (see the module docstring)."""
    ego = scenario.dynamics.ego
    n = scenario.dynamics.state_dim
    low = np.full(scenario.observation_dim, -np.inf)
    high = np.full(scenario.observation_dim, np.inf)
    for i, name in enumerate(ego.state_names):
        if name in _STATE_BOUNDS and hasattr(ego, _STATE_BOUNDS[name]):
            low[i], high[i] = getattr(ego, _STATE_BOUNDS[name])
        elif name == "psi":  # the bicycle wraps its heading into [-pi, pi)
            low[i], high[i] = -np.pi, np.pi
    low[n:], high[n:] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float64)


def action_space(scenario: Scenario) -> spaces.Box:
    """The ego control box, float64, in physical units."""
    ego = scenario.dynamics.ego
    return spaces.Box(ego.control_lower.astype(np.float64), ego.control_upper.astype(np.float64),
                      dtype=np.float64)


# --- construction helpers ----------------------------------------------------------------------
def _resolve_scenario(scenario, time_limit_s) -> Scenario:
    if isinstance(scenario, str):
        scenario = games.scenario(scenario)
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a scenario name or a Scenario, got "
                        f"{type(scenario).__name__}")
    if time_limit_s is not None:
        scenario = scenario.with_time_limit(time_limit_s)
    return scenario


def _opponent_factory(scenario: Scenario, opponent, options, share: bool):
    """A callable that returns an opponent for a new group of episodes, and its ``projected``."""
    if isinstance(opponent, str):
        first = make_opponent(opponent, scenario, **(options or {}))

        def factory():
            return make_opponent(opponent, scenario, **(options or {}))
    elif isinstance(opponent, Opponent):
        if options:
            raise ValueError(f"opponent_options: expected none with an Opponent object, got "
                             f"{sorted(options)}")
        first = opponent

        def factory():
            return opponent if share else copy.deepcopy(opponent)
    else:
        raise TypeError(f"opponent: expected a registered opponent name or an Opponent, got "
                        f"{type(opponent).__name__}")
    if not isinstance(first.projected, bool):
        raise TypeError(f"opponent.projected: expected a bool, got "
                        f"{type(first.projected).__name__}")
    return factory, first.projected


def _check_render_mode(render_mode) -> None:
    if render_mode is not None:
        raise ValueError(f"render_mode: expected None (rendering is not implemented), got "
                         f"{render_mode!r}")


def _episode_settings(scenario, time_limit_s, distribution, trial):
    """The validated (scenario, distribution, first trial) shared by both environments."""
    resolved = _resolve_scenario(scenario, time_limit_s)
    if distribution is not None and distribution not in resolved.initial_distributions:
        raise ValueError(f"distribution: expected one of "
                         f"{sorted(resolved.initial_distributions)}, got {distribution!r}")
    return resolved, distribution, _check_index(trial, "trial")


def _check_index(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name}: expected a non-negative int, got {value!r}")
    return int(value)


def _check_options(options, allowed: tuple[str, ...]) -> dict:
    options = dict(options or {})
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"options: expected keys among {allowed}, got {unknown}")
    return options


def _coerce_state(scenario: Scenario, space: spaces.Box, state, batch: int | None) -> JointState:
    """Validate a start (JointState or flat observations); ``batch`` None means unbatched."""
    if isinstance(state, JointState):
        z = scenario.validate(state)
    else:
        z = scenario.from_observation(state)
    want = () if batch is None else (batch,)
    if z.batch_shape != want:
        raise ValueError(f"state: expected batch shape {want}, got {z.batch_shape}")
    z = JointState(np.array(z.physical, dtype=np.float64).reshape(-1, z.physical.shape[-1]),
                   np.array(z.belief, dtype=np.float64).reshape(-1, z.belief.shape[-1]))
    obs = scenario.observation(z)
    outside = (obs < space.low) | (obs > space.high)
    if np.any(outside):
        row, col = np.argwhere(outside)[0]
        raise ValueError(f"state: expected {scenario.observation_names[col]} in "
                         f"[{space.low[col]:.6g}, {space.high[col]:.6g}], got {obs[row, col]:.6g}")
    g = scenario.margins.failure(z.physical)
    if np.any(g < 0):
        raise ValueError(f"state: expected a safe start (failure margin >= 0), got "
                         f"{float(g.min()):.6g}")
    return z


def _check_actions(actions, space: spaces.Box, shape: tuple[int, ...]) -> np.ndarray:
    try:
        u = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"action: expected an array of numbers, got "
                        f"{type(actions).__name__}") from exc
    if u.shape != shape:
        raise ValueError(f"action: expected shape {shape}, got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("action: expected finite values, got NaN or inf")
    if np.any(u < space.low - _ACTION_TOL) or np.any(u > space.high + _ACTION_TOL):
        raise ValueError(f"action: expected values inside [{space.low.tolist()}, "
                         f"{space.high.tolist()}] (no clipping), got {u.tolist()}")
    return u


# --- the batched core shared by both environments ---------------------------------------------
@dataclass
class _Cohort:
    """Episodes that started together: they share one batched opponent and its step counter
    (the simulator's lock-step loop). Rows of finished members keep their last state, as the
    simulator freezes finished trials."""

    opponent: Opponent
    slots: np.ndarray
    alive: np.ndarray
    physical: np.ndarray
    belief: np.ndarray
    ego_control: np.ndarray
    step: int = 0


class _Core:
    """``num`` episode slots stepped in one batch (``CrossingEnv`` uses one slot)."""

    def __init__(self, scenario: Scenario, factory: Callable[[], Opponent], projected: bool,
                 num: int):
        self.scenario, self.factory, self.projected, self.num = scenario, factory, projected, num
        n, nb = scenario.dynamics.state_dim, scenario.hypotheses.belief_dim
        self.physical = np.zeros((num, n))
        self.belief = np.zeros((num, nb))
        self.elapsed = np.zeros(num, dtype=np.int64)
        self.trial = np.zeros(num, dtype=np.int64)
        self.seed = np.zeros(num, dtype=np.int64)
        self.running = np.zeros(num, dtype=bool)
        self.cohorts: list[_Cohort] = []
        self.last_opponent: Opponent | None = None
        ego = scenario.dynamics.ego
        self._ego_mid = 0.5 * (ego.control_lower + ego.control_upper)

    def start(self, slots: np.ndarray, seed: int, trials: np.ndarray, initial: JointState | None,
              distribution: str | None) -> None:
        self.finish(slots)
        if initial is None:
            initial = self.scenario.sample_initial(seed, trials, distribution)
        opponent = self.factory()
        opponent.reset(self.scenario, initial.copy(), trials.copy(), seed)
        self.last_opponent = opponent
        k = slots.size
        self.cohorts.append(_Cohort(opponent, slots.copy(), np.ones(k, dtype=bool),
                                    initial.physical.copy(), initial.belief.copy(),
                                    np.tile(self._ego_mid, (k, 1))))
        self.physical[slots] = initial.physical
        self.belief[slots] = initial.belief
        self.elapsed[slots] = 0
        self.trial[slots] = trials
        self.seed[slots] = seed
        self.running[slots] = True

    def finish(self, slots: np.ndarray) -> None:
        """End the episodes of ``slots`` (their cohorts stop tracking them)."""
        for cohort in self.cohorts:
            cohort.alive &= ~np.isin(cohort.slots, slots)
        self.cohorts = [c for c in self.cohorts if np.any(c.alive)]
        self.running[slots] = False

    def advance(self, ego_control: np.ndarray):
        """One step of every running slot; ``ego_control (num, m)`` (rows of idle slots unused).

        Returns ``(slots, z, z_next, applied_opponent_control)`` for the running slots.
        """
        opp = self.scenario.dynamics.opponent
        u_o = np.zeros((self.num, opp.control_dim))
        for c in self.cohorts:
            members = c.slots[c.alive]
            c.ego_control[c.alive] = ego_control[members]
            out = np.asarray(c.opponent.act(JointState(c.physical, c.belief),
                                            c.ego_control.copy(), c.step), dtype=np.float64)
            if out.shape != (c.slots.size, opp.control_dim) or not np.all(np.isfinite(out)):
                raise RuntimeError(f"opponent: expected finite actions of shape "
                                   f"{(c.slots.size, opp.control_dim)}, got {out.shape}")
            if (np.any(out < opp.control_lower - _ACTION_TOL)
                    or np.any(out > opp.control_upper + _ACTION_TOL)):
                raise RuntimeError(f"opponent: returned an action outside its box "
                                   f"[{opp.control_lower.tolist()}, {opp.control_upper.tolist()}]")
            u_o[members] = out[c.alive]
            c.step += 1
        slots = np.flatnonzero(self.running)
        z = JointState(self.physical[slots], self.belief[slots])
        z_next, applied = self.scenario.game.step_unchecked(
            z, ego_control[slots], u_o[slots], project=self.projected)
        self.physical[slots] = z_next.physical
        self.belief[slots] = z_next.belief
        self.elapsed[slots] += 1
        for c in self.cohorts:
            members = c.slots[c.alive]
            c.physical[c.alive] = self.physical[members]
            c.belief[c.alive] = self.belief[members]
        return slots, z, z_next, applied

    def violations(self, z: JointState, applied: np.ndarray) -> np.ndarray:
        """Whether each applied opponent action left the inferred bound of ``z``'s belief (never
        for a projected opponent: its applied action is the projection onto that bound)."""
        if self.projected:
            return np.zeros(applied.shape[0], dtype=bool)
        return bound_violation(self.scenario.hypotheses, z.physical, z.belief, applied)

    def outcome(self, z: JointState, z_next: JointState, elapsed: np.ndarray):
        """Reward, terminated, truncated and the step info arrays (see the module docstring)."""
        sc = self.scenario
        ends = step_outcome(sc.margins, z_next.physical)
        g, target, failed, completed = (ends.failure_margin, ends.target_margin, ends.failed,
                                        ends.completed)
        terminated = ends.ended
        truncated = ~terminated & (elapsed >= sc.max_steps)
        reward = sc.ego_position(z_next.physical)[..., 0] - sc.ego_position(z.physical)[..., 0]
        return reward, terminated, truncated, dict(failure_margin=g, target_margin=target,
                                                   failed=failed, completed=completed)

    def start_info(self, slots: np.ndarray) -> dict[str, np.ndarray]:
        x = self.physical[slots]
        return dict(failure_margin=self.scenario.margins.failure(x),
                    target_margin=self.scenario.margins.target(x),
                    belief=self.belief[slots].copy(), trial=self.trial[slots].copy(),
                    seed=self.seed[slots].copy())


# --- the single environment ------------------------------------------------------------------
class CrossingEnv(gymnasium.Env):
    """One episode at a time of a crossing scenario; see the module docstring.

    Arguments (keyword-only after ``scenario``):

    * ``scenario``: a scenario name (``games.scenario_names()``) or a ``Scenario``;
    * ``opponent``: a registered opponent name (``shield.opponent_names()``, built with
      ``opponent_options``) or an ``Opponent`` object (used as is, reset every episode);
    * ``time_limit_s``: episode length before truncation (default: the scenario's);
    * ``trial``: the trial index that ``reset(seed=...)`` starts (later resets count up from it);
    * ``distribution``: the scenario's initial-state distribution (default: its default);
    * ``render_mode``: only ``None`` (no rendering).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "crossing-18d",
                 opponent: str | Opponent = "noisily-rational", *,
                 time_limit_s: float | None = None, trial: int = 0,
                 distribution: str | None = None, opponent_options: dict | None = None,
                 render_mode: str | None = None):
        _check_render_mode(render_mode)
        self.scenario, self.distribution, self.first_trial = _episode_settings(
            scenario, time_limit_s, distribution, trial)
        factory, projected = _opponent_factory(self.scenario, opponent, opponent_options,
                                               share=True)
        self._core = _Core(self.scenario, factory, projected, 1)
        self.observation_space = observation_space(self.scenario)
        self.action_space = action_space(self.scenario)
        self.render_mode = None
        self._seed: int | None = None
        self._next_trial = self.first_trial
        self._started = False

    @property
    def opponent(self) -> Opponent | None:
        """The opponent of the current (or last) episode; None before the first reset."""
        return self._core.last_opponent

    @property
    def elapsed_steps(self) -> int:
        return int(self._core.elapsed[0])

    def _observation(self) -> np.ndarray:
        return self.scenario.observation(JointState(self._core.physical[0],
                                                    self._core.belief[0])).copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = _check_options(options, ("state", "trial"))
        if seed is not None:
            self._seed = int(seed)
            self._next_trial = self.first_trial
        elif self._seed is None:
            self._seed = int(self.np_random.integers(0, 2**63 - 1))
        trial = self._next_trial
        if "trial" in options:
            trial = _check_index(options["trial"], "options['trial']")
        initial = None
        if "state" in options:
            initial = _coerce_state(self.scenario, self.observation_space, options["state"], None)
        self._core.start(np.array([0]), self._seed, np.array([trial]), initial, self.distribution)
        self._next_trial = trial + 1
        self._started = True
        info = {k: v[0].item() if v.ndim == 1 else v[0].copy()
                for k, v in self._core.start_info(np.array([0])).items()}
        return self._observation(), info

    def step(self, action):
        if not self._started:
            raise RuntimeError("step: expected reset() to be called first")
        if not self._core.running[0]:
            raise RuntimeError("step: the episode has ended (terminated or truncated); "
                               "expected reset() first")
        u = _check_actions(action, self.action_space, self.action_space.shape)
        _, z, z_next, applied = self._core.advance(u[None])
        reward, terminated, truncated, info = self._core.outcome(z, z_next, self._core.elapsed)
        done = bool(terminated[0] or truncated[0])
        if done:
            self._core.finish(np.array([0]))
        info = {k: v[0].item() for k, v in info.items()}
        info.update(opponent_action=applied[0].copy(), belief=z_next.belief[0].copy(),
                    trial=int(self._core.trial[0]),
                    bound_violation=bool(self._core.violations(z, applied)[0]))
        return (self._observation(), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                info)

    def get_state(self) -> JointState:
        """A copy of the current joint state (unbatched: ``physical (n,)``, ``belief (nb,)``)."""
        if not self._started:
            raise RuntimeError("get_state: expected reset() to be called first")
        return JointState(self._core.physical[0].copy(), self._core.belief[0].copy())

    def set_state(self, state, *, elapsed_steps: int | None = None) -> None:
        """Set the joint state of the running episode (validated as a start is).

        The episode clock (``elapsed_steps``: the time limit, the opponent's step counter) and the
        opponent's episode (its hidden type and goal, say) are kept unless ``elapsed_steps`` is
        given; this is what a rollout monitor needs to restore a state it read with
        ``get_state``. Only a running episode can be set (call ``reset`` after it ended).
        """
        if not self._core.running[0]:
            raise RuntimeError("set_state: expected a running episode (call reset() first)")
        z = _coerce_state(self.scenario, self.observation_space, state, None)
        core = self._core
        core.physical[0], core.belief[0] = z.physical[0], z.belief[0]
        cohort = core.cohorts[0]
        cohort.physical[0], cohort.belief[0] = z.physical[0], z.belief[0]
        if elapsed_steps is not None:
            steps = _check_index(elapsed_steps, "elapsed_steps")
            if steps >= self.scenario.max_steps:
                raise ValueError(f"elapsed_steps: expected < {self.scenario.max_steps}, got "
                                 f"{steps}")
            core.elapsed[0] = steps
            cohort.step = steps


# --- the vector environment ------------------------------------------------------------------
class CrossingVectorEnv(VectorEnv):
    """``num_envs`` episodes stepped in one numpy batch (not a loop over ``CrossingEnv``).

    Same arguments as ``CrossingEnv`` plus ``num_envs``. An ``Opponent`` object is a template:
    it is deep-copied for every group of sub-environments that start an episode together.

    * Observations ``(num_envs, d)``, actions ``(num_envs, m)``, rewards / terminations /
      truncations ``(num_envs,)``; infos are Gymnasium vector infos (a ``(num_envs, ...)`` array
      per key plus a boolean ``"_key"`` mask of the sub-environments that report it).
    * Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default, ``metadata["autoreset_mode"]``).
      The step that ends an episode returns its final observation; on the next ``step`` that
      sub-environment ignores its action (it may be anything) and returns the first observation of
      its next episode with reward 0, ``terminated = truncated = False`` and the reset info keys
      (``seed`` among them) instead of ``failed``, ``completed``, ``opponent_action``.
    * Trials: sub-environment ``i`` plays trials ``trial + i``, ``trial + i + num_envs``,
      ``trial + i + 2 num_envs``, ... after ``reset(seed=s)`` (every trial with seed ``s``), so it
      reproduces ``CrossingEnv`` resets with ``options={"trial": ...}`` of those indices and the
      simulator's trials. ``reset(seed=None)`` continues the sequence; ``options["trial"]`` (one
      index per sub-environment reset) restarts it from the given indices.
    * ``reset(options=...)`` keys: ``state`` (a ``JointState`` of batch ``(k,)`` or flat
      observations ``(k, d)``, one per sub-environment reset), ``trial`` (``k`` indices) and
      ``reset_mask`` (bool ``(num_envs,)``: reset only those; ``k`` is its count).
    * ``seed``: one int shared by all sub-environments (their trials differ, as in the simulator);
      lists of seeds raise ``TypeError``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario = "crossing-18d",
                 opponent: str | Opponent = "noisily-rational", *,
                 time_limit_s: float | None = None, trial: int = 0,
                 distribution: str | None = None, opponent_options: dict | None = None,
                 render_mode: str | None = None):
        _check_render_mode(render_mode)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive int, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.scenario, self.distribution, self.first_trial = _episode_settings(
            scenario, time_limit_s, distribution, trial)
        factory, projected = _opponent_factory(self.scenario, opponent, opponent_options,
                                               share=False)
        self._core = _Core(self.scenario, factory, projected, self.num_envs)
        self.single_observation_space = observation_space(self.scenario)
        self.single_action_space = action_space(self.scenario)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._seed: int | None = None
        self._next_trial = self.first_trial + np.arange(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    def _observations(self) -> np.ndarray:
        return self.scenario.observation(JointState(self._core.physical, self._core.belief))

    def _reset_mask(self, options: dict) -> np.ndarray:
        mask = options.get("reset_mask")
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_
                and mask.shape == (self.num_envs,)):
            raise ValueError(f"options['reset_mask']: expected a bool array of shape "
                             f"({self.num_envs},), got {mask!r}")
        if not mask.any():
            raise ValueError("options['reset_mask']: expected at least one True entry, got none")
        if not self._started and not mask.all():
            raise RuntimeError("reset: expected a full reset before a reset with reset_mask")
        return mask.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise TypeError(f"seed: expected one int shared by all sub-environments (their trials "
                            f"differ), got {type(seed).__name__}")
        super().reset(seed=seed)
        options = _check_options(options, ("state", "trial", "reset_mask"))
        slots = np.flatnonzero(self._reset_mask(options))
        k = slots.size
        if seed is not None:
            self._seed = int(seed)
            self._next_trial[slots] = self.first_trial + slots
        elif self._seed is None:
            self._seed = int(self.np_random.integers(0, 2**63 - 1))
        trials = self._next_trial[slots].copy()
        if "trial" in options:
            trials = np.asarray(options["trial"])
            if trials.shape != (k,) or not np.issubdtype(trials.dtype, np.integer) or np.any(
                    trials < 0):
                raise ValueError(f"options['trial']: expected {k} non-negative ints, got "
                                 f"{options['trial']!r}")
            trials = trials.astype(np.int64)
        initial = None
        if "state" in options:
            initial = _coerce_state(self.scenario, self.single_observation_space,
                                    options["state"], k)
        self._core.start(slots, self._seed, trials, initial, self.distribution)
        self._next_trial[slots] = trials + self.num_envs
        self._autoreset[slots] = False
        self._started = True
        info = self._vector_info(slots, self._core.start_info(slots))
        return self._observations(), info

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step: expected reset() to be called first")
        n = self.num_envs
        resetting = self._autoreset.copy()
        try:
            actions = np.array(actions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"actions: expected an array of numbers, got "
                            f"{type(actions).__name__}") from exc
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions: expected shape {self.action_space.shape}, got "
                             f"{actions.shape}")
        actions[resetting] = self._core._ego_mid  # ignored: those sub-environments reset
        _check_actions(actions, self.single_action_space, actions.shape)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        info: dict[str, np.ndarray] = {}
        if self._core.running.any():
            slots, z, z_next, applied = self._core.advance(actions)
            reward, term, trunc, parts = self._core.outcome(z, z_next, self._core.elapsed[slots])
            rewards[slots], terminated[slots], truncated[slots] = reward, term, trunc
            parts.update(opponent_action=applied, belief=z_next.belief.copy(),
                         trial=self._core.trial[slots].copy(),
                         bound_violation=self._core.violations(z, applied))
            info = self._vector_info(slots, parts)
            self._core.finish(slots[term | trunc])
        if resetting.any():
            slots = np.flatnonzero(resetting)
            trials = self._next_trial[slots].copy()
            self._core.start(slots, self._seed, trials, None, self.distribution)
            self._next_trial[slots] = trials + n
            info = self._vector_info(slots, self._core.start_info(slots), info)
        self._autoreset = terminated | truncated
        return self._observations(), rewards, terminated, truncated, info

    def _vector_info(self, slots: np.ndarray, parts: dict[str, np.ndarray],
                     into: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        info = {} if into is None else into
        for key, value in parts.items():
            value = np.asarray(value)
            if key not in info:
                info[key] = np.zeros((self.num_envs,) + value.shape[1:], dtype=value.dtype)
                info["_" + key] = np.zeros(self.num_envs, dtype=bool)
            info[key][slots] = value
            info["_" + key][slots] = True
        return info

    def get_state(self) -> JointState:
        """A copy of the joint states of all sub-environments, batch ``(num_envs,)``."""
        if not self._started:
            raise RuntimeError("get_state: expected reset() to be called first")
        return JointState(self._core.physical.copy(), self._core.belief.copy())


# --- registration ----------------------------------------------------------------------------
def _register() -> None:
    for env_id, name in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:CrossingEnv",
                               vector_entry_point=f"{__name__}:CrossingVectorEnv",
                               kwargs={"scenario": name})


_register()

"""Lock-step batched environments of the joint game, and batched evaluation rollouts.

``VecEnv`` steps ``num_envs`` copies of the joint dynamics F of a scenario at once (no process per
environment)::

    u_o'    = project(u_o onto the inferred bound of b)  (deception game; robust: u_o itself)
    x', b'  = f(x, u_e, u_o'), belief_update(b, x, u_o')  (the updater runs exactly once per step)
    failed  = g(x') < 0                                   -> terminal
    reached = l(x') >= 0 and not failed                   -> terminal (the ego has passed)
    timeout = step count reaches timeout_steps            -> truncation, bootstrapped, not failure

Finished environments are reset at once from the training start distribution(s) (rejection
sampling of safe starts, vectorised); the transition returned for them carries the pre-reset next
observation. ``observe(scenario, game, z)`` is the one place that turns a joint state into the
network observation: the scenario's flat observation (deception) or the physical state (robust).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.termination import freeze, step_outcome

from .config import GameConfig

__all__ = ["observe", "observation_names", "sample_starts", "VecEnv", "StepResult",
           "evaluate_matchups", "evaluate_outcomes"]


def observe(scenario: Scenario, game: GameConfig | str, z: JointState) -> np.ndarray:
    """The network observation: ``scenario.observation(z)`` in the deception game, followed by
    the admissible box ``[lower (m_o) | upper (m_o)]`` where the scenario's hypothesis space has
    an admissible set (``intersection-neural``'s lane discipline: the mode adversary's input,
    computed once per state here so that replayed states carry it); the physical state in the
    robust game."""
    name = game if isinstance(game, str) else game.game
    if name == "deception":
        obs = scenario.observation(z)
        space = scenario.hypotheses
        if space.admissible is None:
            return obs
        lo, hi = space.admissible_box(np.asarray(z.physical, float),
                                      np.asarray(z.belief, float))
        return np.concatenate([obs, lo, hi], axis=-1)
    return np.asarray(z.physical)


def observation_names(scenario: Scenario, game: GameConfig | str) -> tuple[str, ...]:
    name = game if isinstance(game, str) else game.game
    if name == "deception":
        names = tuple(scenario.observation_names)
        if scenario.hypotheses.admissible is None:
            return names
        controls = scenario.dynamics.opponent.control_names
        return names + tuple(f"admissible_lower_{c}" for c in controls) + tuple(
            f"admissible_upper_{c}" for c in controls)
    return tuple(scenario.dynamics.state_names)


def sample_starts(scenario: Scenario, distributions, rng: np.random.Generator,
                  count: int) -> JointState:
    """``count`` safe starts (g >= 0), each from a distribution chosen with the given weights.

    ``distributions`` is a sequence of ``(name, weight)``; empty means the scenario's default.
    """
    dists = tuple(distributions) or ((scenario.default_distribution, 1.0),)
    names = [d for d, _ in dists]
    for name in names:
        if name not in scenario.initial_distributions:
            raise ValueError(f"distribution: expected one of "
                             f"{sorted(scenario.initial_distributions)}, got {name!r}")
    weights = np.array([w for _, w in dists], float)
    choice = rng.choice(len(names), size=count, p=weights / weights.sum())
    x = np.empty((count, scenario.dynamics.state_dim))
    b = np.empty((count, scenario.hypotheses.belief_dim))
    for k, name in enumerate(names):
        want = np.flatnonzero(choice == k)
        got = 0
        for _ in range(1000):
            if got == want.size:
                break
            cand_x, cand_b = scenario.initial_distributions[name].draw(
                rng, max(64, 2 * (want.size - got)))
            ok = np.flatnonzero(scenario.margins.failure(cand_x) >= 0.0)[:want.size - got]
            x[want[got:got + ok.size]] = cand_x[ok]
            b[want[got:got + ok.size]] = cand_b[ok]
            got += ok.size
        if got < want.size:
            raise RuntimeError(f"{scenario.name}/{name}: could not draw safe starts")
    return JointState(x, b)


@dataclass(frozen=True)
class StepResult:
    """One lock-step transition of every environment.

    ``obs_next`` is the observation of x' before any reset (for the replay), ``obs`` the
    observation the policies see next (after resets); flags are ``(N,)`` booleans.
    """

    obs_next: np.ndarray
    margin_next: np.ndarray
    target_next: np.ndarray
    terminal: np.ndarray
    truncated: np.ndarray
    failed: np.ndarray
    completed: np.ndarray
    obs: np.ndarray


class VecEnv:
    """``margins``: the failure / target margins that end episodes and fill the transitions
    (default the scenario's; the static pretraining phase passes ``families.ego_only_margins``)."""

    def __init__(self, scenario: Scenario, game: GameConfig, num_envs: int, seed: int,
                 margins=None):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs: expected >= 1, got {num_envs}")
        self.scenario, self.game, self.num_envs = scenario, game, int(num_envs)
        self.margins = scenario.margins if margins is None else margins
        self.rng = np.random.default_rng([int(seed), 7])
        self.z = sample_starts(scenario, game.distributions, self.rng, self.num_envs)
        self.steps = np.zeros(self.num_envs, np.int64)
        self.episodes = 0
        self.failures = 0
        self.completions = 0

    @property
    def obs(self) -> np.ndarray:
        return observe(self.scenario, self.game, self.z)

    def step(self, u_ego: np.ndarray, u_opponent: np.ndarray) -> StepResult:
        """Advance every environment; ``u_opponent`` is raw (projected here in the deception
        game)."""
        sc = self.scenario
        z_next, _ = sc.game.step_unchecked(self.z, u_ego, u_opponent,
                                           project=self.game.projected)
        ends = step_outcome(self.margins, z_next.physical)
        g, failed, target, completed = (ends.failure_margin, ends.failed, ends.target_margin,
                                        ends.completed)
        terminal = ends.ended
        self.steps += 1
        truncated = ~terminal & (self.steps >= self.game.timeout_steps)
        obs_next = observe(sc, self.game, z_next)
        done = np.flatnonzero(terminal | truncated)
        if done.size:
            fresh = sample_starts(sc, self.game.distributions, self.rng, done.size)
            z_next.physical[done] = fresh.physical
            z_next.belief[done] = fresh.belief
            self.steps[done] = 0
            self.episodes += int(done.size)
            self.failures += int(failed.sum())
            self.completions += int(completed.sum())
        self.z = z_next
        obs = obs_next.copy() if not done.size else observe(sc, self.game, z_next)
        return StepResult(obs_next, g, target, terminal, truncated, failed, completed, obs)

    def state_dict(self) -> dict:
        return {"physical": self.z.physical, "belief": self.z.belief, "steps": self.steps,
                "rng": self.rng.bit_generator.state, "episodes": self.episodes,
                "failures": self.failures, "completions": self.completions}

    def load_state_dict(self, data: dict) -> None:
        self.z = JointState(np.array(data["physical"]), np.array(data["belief"]))
        self.steps = np.array(data["steps"])
        self.rng.bit_generator.state = data["rng"]
        self.episodes = int(data["episodes"])
        self.failures = int(data["failures"])
        self.completions = int(data["completions"])


def evaluate_matchups(scenario: Scenario, game: GameConfig, ego, opponents, starts: JointState,
                      steps: int, *, opponent_game: GameConfig | None = None) -> np.ndarray:
    """Safe rates ``(K,)`` of the deterministic ``ego(obs) -> u_e`` against each of the K
    ``opponents`` (callables ``(obs, u_e) -> u_o``, ``u_e`` the ego's action at that state; ``None``
    = the zero action) from the same starts.

    All K x N rollouts run in one batch (the ego network sees K*N rows per step). A rollout is safe
    when it does not fail within ``steps`` (reaching the target ends it as safe).
    """
    safe, _ = evaluate_outcomes(scenario, game, ego, opponents, starts, steps,
                                opponent_game=opponent_game)
    return safe


def evaluate_outcomes(scenario: Scenario, game: GameConfig, ego, opponents, starts: JointState,
                      steps: int, *, progress_steps: int | None = None,
                      opponent_game: GameConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(safe, reached)``: rates ``(K,)`` as in ``evaluate_matchups``, and the rate of rollouts
    that reach the target (``l >= 0``) without failing within ``progress_steps`` steps (default
    ``steps``; ``progress_steps <= steps``)."""
    k, n = len(opponents), starts.physical.shape[0]
    progress_steps = int(steps if progress_steps is None else progress_steps)
    if not 1 <= progress_steps <= int(steps):
        raise ValueError(f"progress_steps: expected 1 <= progress_steps <= steps ({steps}), got "
                         f"{progress_steps}")
    z = JointState(np.tile(starts.physical, (k, 1)), np.tile(starts.belief, (k, 1)))
    alive = np.ones(k * n, bool)
    failed = np.zeros(k * n, bool)
    reached = np.zeros(k * n, bool)
    opp_dim = scenario.dynamics.opponent.control_dim
    sc = scenario
    for t in range(int(steps)):
        obs = observe(sc, game, z)
        u_e = ego(obs)
        u_o = np.zeros((k * n, opp_dim))
        opp_obs = obs if opponent_game is None else observe(sc, opponent_game, z)
        for j, opp in enumerate(opponents):
            if opp is not None:
                rows = slice(j * n, (j + 1) * n)
                u_o[rows] = opp(opp_obs[rows], u_e[rows])
        z_next, _ = sc.game.step_unchecked(z, u_e, u_o, project=game.projected)
        freeze(z_next, z, alive)
        ends = step_outcome(sc.margins, z_next.physical, alive)
        failed |= ends.failed
        arrived = ends.completed
        if t < progress_steps:
            reached |= arrived
        alive &= ~failed & ~arrived
        z = z_next
        if not alive.any():
            break
    return (1.0 - failed.reshape(k, n).mean(axis=1), reached.reshape(k, n).mean(axis=1))

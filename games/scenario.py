"""A scenario bundles the game model: dynamics, hypotheses, learning dynamics, margins, starts.

Sign convention (everywhere in the library): a margin or value >= 0 is safe. The failure margin
``g(x) < 0`` is failure; the target margin ``l(x) >= 0`` is the target (task completion).

``Scenario.observation(z)`` builds the one documented flat vector that networks and grids see;
``Scenario.from_observation`` inverts it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .errors import checked
from .joint import JointDynamics, JointState
from .rng import trial_generator

__all__ = ["Margins", "InitialDistribution", "Scenario", "STREAM_INITIAL_STATE"]

STREAM_INITIAL_STATE = 1
_MAX_REJECTION_ROUNDS = 200
_CANDIDATES_PER_ROUND = 16


class Margins(Protocol):
    """Failure and target margins of the physical state (>= 0 safe / reached), batched."""

    def failure(self, state: np.ndarray) -> np.ndarray: ...

    def target(self, state: np.ndarray) -> np.ndarray: ...

    def failure_terms(self, state: np.ndarray) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class InitialDistribution:
    """Draws ``k`` candidate starts ``(physical (k, n), belief (k, nb))`` from a generator.

    ``Scenario.sample_initial`` keeps only candidates with failure margin >= 0 (rejection).
    """

    name: str
    description: str
    draw: Callable[[np.random.Generator, int], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Scenario:
    """One game: see the module docstring. ``opponent_goals`` are destinations (in the opponent's
    state coordinates) for goal-directed human models, ``opponent_noise`` the half-widths of their
    bounded velocity noise, ``lane_y`` / ``target_speed`` the nominal driving task."""

    name: str
    description: str
    game: JointDynamics
    margins: Margins
    initial_distributions: Mapping[str, InitialDistribution]
    default_distribution: str
    time_limit_s: float
    lane_y: float
    target_speed: float
    observation_names: tuple[str, ...]
    observation_belief_index: tuple[int, ...]
    ego_position: Callable[[np.ndarray], np.ndarray]
    opponent_position: Callable[[np.ndarray], np.ndarray]
    opponent_goals: tuple[tuple[float, ...], ...]
    opponent_noise: tuple[float, ...]
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self):
        if self.default_distribution not in self.initial_distributions:
            raise ValueError(f"default_distribution: expected one of "
                             f"{sorted(self.initial_distributions)}, got "
                             f"{self.default_distribution!r}")
        if not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s: expected > 0, got {self.time_limit_s}")

    # --- shortcuts ---------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.game.physical.dt

    @property
    def dynamics(self):
        return self.game.physical

    @property
    def hypotheses(self):
        return self.game.space

    @property
    def updater(self):
        return self.game.updater

    @property
    def max_steps(self) -> int:
        return int(round(self.time_limit_s / self.dt))

    def with_time_limit(self, time_limit_s: float) -> Scenario:
        from dataclasses import replace

        return replace(self, time_limit_s=float(time_limit_s))

    def with_thresholds(self, thresholds) -> Scenario:
        """The same game with the families' belief thresholds epsilon replaced (e.g. by
        ``dgshield calibrate``'s). Values solved or trained for other thresholds do not apply to
        it: artefacts record the thresholds and loading checks them."""
        from dataclasses import is_dataclass, replace

        space = self.game.space.with_thresholds([float(t) for t in thresholds])
        updater = self.game.updater
        if is_dataclass(updater) and getattr(updater, "space", None) is not None:
            updater = replace(updater, space=space)
        return replace(self, game=replace(self.game, space=space, updater=updater))

    # --- observation layout -------------------------------------------------------------------
    @property
    def observation_dim(self) -> int:
        return len(self.observation_names)

    def observation(self, z: JointState) -> np.ndarray:
        """Flat vector ``[physical state, belief[observation_belief_index]]``."""
        return np.concatenate([z.physical, z.belief[..., list(self.observation_belief_index)]],
                              axis=-1)

    def from_observation(self, obs) -> JointState:
        """Inverse of ``observation``; a belief family reduced to K-1 entries is completed."""
        obs = checked(obs, self.observation_dim, "observation")
        n = self.dynamics.state_dim
        physical = obs[..., :n]
        shown = obs[..., n:]
        belief = np.zeros(obs.shape[:-1] + (self.hypotheses.belief_dim,))
        belief[..., list(self.observation_belief_index)] = shown
        for sl in self.hypotheses.slices():
            idx = [i for i in range(sl.start, sl.stop) if i not in self.observation_belief_index]
            if len(idx) == 1:
                rest = [i for i in range(sl.start, sl.stop) if i != idx[0]]
                belief[..., idx[0]] = 1.0 - belief[..., rest].sum(axis=-1)
            elif idx:
                raise ValueError("observation layout drops more than one entry of a family")
        belief = self.hypotheses.validate_belief(belief, "observation belief")
        return JointState(physical, belief)

    def validate(self, z: JointState) -> JointState:
        return self.game.validate(z)

    # --- starts --------------------------------------------------------------------------------
    def sample_initial(self, seed: int, trials, distribution: str | None = None) -> JointState:
        """Starts for the given trial indices; each trial's start depends only on (seed, trial).

        Candidates are drawn from the trial's own generator and rejected while the failure
        margin is negative.
        """
        name = self.default_distribution if distribution is None else distribution
        if name not in self.initial_distributions:
            raise ValueError(f"distribution: expected one of {sorted(self.initial_distributions)}, "
                             f"got {name!r}")
        dist = self.initial_distributions[name]
        trials = np.asarray(trials, dtype=np.int64).reshape(-1)
        x_out = np.empty((trials.size, self.dynamics.state_dim))
        b_out = np.empty((trials.size, self.hypotheses.belief_dim))
        for i, trial in enumerate(trials):
            rng = trial_generator(seed, int(trial), STREAM_INITIAL_STATE)
            for _ in range(_MAX_REJECTION_ROUNDS):
                x, b = dist.draw(rng, _CANDIDATES_PER_ROUND)
                ok = np.flatnonzero(self.margins.failure(x) >= 0.0)
                if ok.size:
                    x_out[i], b_out[i] = x[ok[0]], b[ok[0]]
                    break
            else:
                raise RuntimeError(f"{self.name}/{name}: no safe start found for trial {trial} "
                                   f"after {_MAX_REJECTION_ROUNDS * _CANDIDATES_PER_ROUND} draws")
        return JointState(x_out, b_out)


def softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)

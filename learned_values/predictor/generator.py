"""The predictor's data: episodes of both cars driven by ``drivers``' behaviour model.

An episode starts the ego at x = 1.875 + U(-0.3, 0.3), y ~ U[-50, -25] and the opponent at
x = -1.875 + U(-0.3, 0.3), y ~ U[25, 50], both at v ~ U[5, 10] with heading noise U(-0.05,
0.05) (the scenario's start ranges moved 5-10 m back, so that after the first 1.1 s of history
they cover them), and runs ``steps`` (240) steps of 0.1 s with both drivers (``DriverEgo``'s law
for the ego, ``DriverOpponent``'s for the opponent, noise on). Samples (*windows*) are cut at the
steps ``t0 = window_starts[j] + (episode mod stagger)``: 11 frames of history (both cars, t0-10
.. t0) and the opponent's 80 future rear-axle positions (t0+1 .. t0+80).

Waiting egos (``ego_wait``, default 0: none): in that fraction of the episodes the ego stops
with its front at y ~ U[-25, -7] m (1-19 m before the conflict zone; an ego that starts past its
line does not wait) and stands for U[0.5, 8] s, then goes once the opponent is not on its way
through the intersection (``drivers.ego_hold``); the draws come from their own stream, so the
other episodes, and every episode with ``ego_wait = 0``, are exactly as without it. Why: the
shielded ego waits at its line for an opponent standing at its stop line, and in the ego-driver
data of ``ego_wait = 0`` an ego slows or stands there almost never. The generator's ``yield``
and ``left`` drivers go once the ego is *clear*, which a standing ego is, while a ``stop``
driver stays; without such episodes the predictor cannot learn that an opponent that keeps
standing while the ego waits is a ``stop`` driver, and it predicts a launch from every standing
car (docs/intersection.md part 9, "Where the drivers' time-outs come from").

Which steps the windows must cover: the generator's step 10 is about the scenario's step 0 (the
starts above are 5-10 m, about 1 s, behind the scenario's), and a scenario trial runs up to 150
steps (its 15 s time limit), so a prediction is asked for with its last history frame at
generator steps 10 to about 160. The default ten windows at 10, 25, ..., 145, each shifted by
``episode mod 15``, make every step from 10 to 159 a window start of one episode in fifteen:
the approach, the turn or wait and the exit, and, on the long straights, the positions 50-100 m
past the intersection a slow trial reaches. (A first version cut five windows at 10, 25, ...,
70 of 150-step episodes; its bound was right in 99.9 % of steps up to 70 and in 70 % after:
docs/intersection.md.)

Splits by seed: each split (train, validation, test) draws from its own seed derived from
``(seed, split)`` (``split_seed``), and everything is a pure function of that seed and the
episode index (``games.rng.counter_uniform``): the data are identical on every run and machine
with the same numpy, and no episode of one split is an episode of another.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from games.rng import counter_uniform
from games.scenarios.intersection import CENTRE, HISTORY_STEPS, vehicle

from .drivers import (
    BEHAVIOURS,
    NUM_UNIFORMS,
    STREAM_DRIVER,
    STREAM_NOISE,
    draw_drivers,
    ego_hold,
    ego_nominal,
    filtered_noise,
    opponent_nominal,
)

__all__ = ["GeneratorConfig", "Episodes", "Windows", "SPLITS", "split_seed", "generate_episodes",
           "cut_windows", "generate_windows"]

SPLITS = ("train", "validation", "test")
STREAM_START = 50
STREAM_EGO_WAIT = 51
# y of the waiting ego's front (the conflict zone starts at -6): from just before the zone back to
# where the shielded MPC stands behind a stop driver (front at -23 to -17 m, part 9's traces)
EGO_WAIT_LINE = (-25.0, -7.0)
EGO_WAIT_TIME = (0.5, 8.0)  # s it stands
_EGO_OFFSET = 100


@dataclass(frozen=True, kw_only=True)
class GeneratorConfig:
    """How much data, and from which seed (module docstring)."""

    seed: int = 0
    episodes: dict = field(default_factory=lambda: {"train": 4000, "validation": 400,
                                                    "test": 1000})
    steps: int = 240
    window_starts: tuple[int, ...] = tuple(range(10, 146, 15))
    stagger: int = 15
    horizon: int = 80
    ego_wait: float = 0.0

    def __post_init__(self):
        if not 0.0 <= float(self.ego_wait) <= 1.0:
            raise ValueError(f"ego_wait: expected a fraction in [0, 1], got {self.ego_wait}")
        if set(self.episodes) != set(SPLITS) or any(int(n) < 1 for n in self.episodes.values()):
            raise ValueError(f"episodes: expected a positive count for each of {SPLITS}, got "
                             f"{self.episodes}")
        starts = tuple(int(t) for t in self.window_starts)
        if int(self.stagger) < 1:
            raise ValueError(f"stagger: expected >= 1, got {self.stagger}")
        last = self.steps - self.horizon - (int(self.stagger) - 1)
        if not starts or min(starts) < HISTORY_STEPS - 1 or max(starts) > last:
            raise ValueError(f"window_starts: expected in [{HISTORY_STEPS - 1}, steps - horizon - "
                             f"(stagger - 1) = {last}], got {self.window_starts}")
        object.__setattr__(self, "window_starts", starts)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["window_starts"] = list(self.window_starts)
        return out


@dataclass(frozen=True)
class Episodes:
    """``states (N, T+1, 8)``, ``opponent_nominal / opponent_actions / ego_actions (N, T, 2)``,
    ``behaviour (N,)`` (index into ``drivers.BEHAVIOURS``)."""

    states: np.ndarray
    opponent_nominal: np.ndarray
    opponent_actions: np.ndarray
    ego_actions: np.ndarray
    behaviour: np.ndarray


@dataclass(frozen=True)
class Windows:
    """``frames (M, H, 8)``, ``future (M, horizon, 2)``, ``behaviour``, ``episode``, ``start``
    ``(M,)`` each."""

    frames: np.ndarray
    future: np.ndarray
    behaviour: np.ndarray
    episode: np.ndarray
    start: np.ndarray

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def split_seed(seed: int, split: str) -> int:
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    return int(np.random.SeedSequence([int(seed), SPLITS.index(split)]).generate_state(1)[0])


def _starts(seed: int, episodes: np.ndarray) -> np.ndarray:
    u = counter_uniform(seed, episodes, 0, STREAM_START, 10)

    def span(col, lo, hi):
        return lo + (hi - lo) * u[:, col]

    return np.stack([
        CENTRE + span(0, -0.3, 0.3), span(1, -50.0, -25.0), span(2, 5.0, 10.0),
        np.pi / 2 + span(3, -0.05, 0.05),
        -CENTRE + span(4, -0.3, 0.3), span(5, 25.0, 50.0), span(6, 5.0, 10.0),
        -np.pi / 2 + span(7, -0.05, 0.05)], axis=-1)


def _ego_waits(seed: int, episodes: np.ndarray, fraction: float):
    """Per episode the waiting ego's line ``(N,)`` and its standing steps ``(N,)`` (0: it does
    not wait)."""
    u = counter_uniform(seed, episodes, 0, STREAM_EGO_WAIT, 3)
    line = EGO_WAIT_LINE[0] + (EGO_WAIT_LINE[1] - EGO_WAIT_LINE[0]) * u[:, 1]
    steps = np.rint((EGO_WAIT_TIME[0] + (EGO_WAIT_TIME[1] - EGO_WAIT_TIME[0]) * u[:, 2])
                    / vehicle().dt)
    return line, np.where(u[:, 0] < fraction, steps, 0).astype(np.int64)


def generate_episodes(config: GeneratorConfig, split: str, *, behaviour: str | None = None,
                      episodes=None) -> Episodes:
    """The split's episodes (all, or the given episode indices); ``behaviour`` forces one."""
    seed = split_seed(config.seed, split)
    idx = np.arange(int(config.episodes[split])) if episodes is None else np.asarray(
        episodes, np.int64)
    car = vehicle()
    opp_drv = draw_drivers(counter_uniform(seed, idx, 0, STREAM_DRIVER, NUM_UNIFORMS), behaviour)
    ego_drv = draw_drivers(counter_uniform(seed, idx, 0, STREAM_DRIVER + _EGO_OFFSET,
                                           NUM_UNIFORMS), "straight")
    x = _starts(seed, idx)
    n, t_max = idx.size, config.steps
    states = np.empty((n, t_max + 1, 8))
    states[:, 0] = x
    nominal, applied, ego_applied = (np.empty((n, t_max, 2)) for _ in range(3))
    released = np.zeros(n, dtype=bool)
    wait_line, wait_left = _ego_waits(seed, idx, float(config.ego_wait))
    waiter = wait_left > 0
    noise_o, noise_e = np.zeros((n, 2)), np.zeros((n, 2))
    lo, hi = car.control_lower, car.control_upper
    for t in range(t_max):
        ego, opp = x[:, 0:4], x[:, 4:8]
        u_o, released = opponent_nominal(opp_drv, released, ego, opp)
        u_e = ego_nominal(ego_drv, ego, opp)
        if np.any(waiter):
            u_e, wait_left = ego_hold(ego_drv, ego, opp, u_e, wait_line, wait_left, waiter)
        noise_o = filtered_noise(noise_o, opp_drv, counter_uniform(seed, idx, t, STREAM_NOISE, 2))
        noise_e = filtered_noise(noise_e, ego_drv, counter_uniform(
            seed, idx, t, STREAM_NOISE + _EGO_OFFSET, 2))
        a_o, a_e = np.clip(u_o + noise_o, lo, hi), np.clip(u_e + noise_e, lo, hi)
        x = np.concatenate([car.step_unchecked(ego, a_e), car.step_unchecked(opp, a_o)], axis=-1)
        states[:, t + 1] = x
        nominal[:, t], applied[:, t], ego_applied[:, t] = u_o, a_o, a_e
    return Episodes(states, nominal, applied, ego_applied, opp_drv.behaviour)


def cut_windows(episodes: Episodes, config: GeneratorConfig, episode_index=None) -> Windows:
    """The windows of ``episodes``, whose indices in their split are ``episode_index (N,)``
    (default ``0 .. N-1``: the whole split); the index sets the stagger of its starts."""
    h, horizon = HISTORY_STEPS, config.horizon
    frames, future, start, ep = [], [], [], []
    n = episodes.states.shape[0]
    index = np.arange(n) if episode_index is None else np.asarray(episode_index, np.int64)
    rows = np.arange(n)
    shift = index % int(config.stagger)
    offsets = np.arange(-h + 1, 1)
    ahead = np.arange(1, horizon + 1)
    for t0 in config.window_starts:
        t = t0 + shift
        frames.append(episodes.states[rows[:, None], t[:, None] + offsets])
        future.append(episodes.states[rows[:, None], t[:, None] + ahead, 4:6])
        start.append(t)
        ep.append(rows)
    order = np.argsort(np.concatenate(ep), kind="stable")  # episode-major
    return Windows(np.concatenate(frames)[order], np.concatenate(future)[order],
                   np.tile(episodes.behaviour, len(config.window_starts))[order],
                   np.concatenate(ep)[order], np.concatenate(start)[order])


def generate_windows(config: GeneratorConfig, split: str) -> Windows:
    return cut_windows(generate_episodes(config, split), config)


def behaviour_counts(behaviour: np.ndarray) -> dict:
    return {name: int(np.sum(behaviour == i)) for i, name in enumerate(BEHAVIOURS)}

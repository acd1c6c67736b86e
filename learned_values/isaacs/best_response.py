r"""A fresh best-response adversary against a frozen ego of any kind (``dgshield exploit``).

The values a shield is built on were trained with one adversary; a low failure rate against that
adversary says little about an opponent the values never met. ``train_best_response`` trains a new
opponent (soft actor-critic, the opponent side of ISAACS, from scratch, its own seed) against a
frozen ego given as any batched ``games.simulate.EgoPolicy`` (a learned policy, the MPC, the MPC
behind a shield), and ``ActorOpponent`` plays the result in ``games.simulate``.

The opponent's critic estimates the safety value of the frozen ego's closed loop::

    Q(z, u_e, u_o) = (1 - gamma) g(z') + gamma min{ g(z'), max_i Qbar_i(z', u_e', a_o') }

where ``u_e'`` is the control the frozen ego *actually* applied at ``z'`` (stored with the
transition: the ego is deterministic given its state, so no ego network is needed) and
``a_o' ~ pi_o(z')``; the twins' maximum is the clipped double-Q estimate of a minimising learner
(pessimistic for it, as SAC's minimum is for a maximiser); failure and completion are terminal
(``y = g'``), time-outs are bootstrapped. The actor minimises
``E[alpha log pi_o + max_i Q_i(z, u_e, a_o)]``. The raw action is projected onto the inferred
bound of the live belief by the joint dynamics when ``projected`` (a *modelled* opponent: the
inference hypothesis holds) and used as it is otherwise (unmodelled).

Episodes run in lock-step batches of ``num_envs`` trials from the scenario's starts (the ego is
reset once per batch, as ``games.simulate`` does), each for at most ``episode_steps`` steps.

``save_best_response`` writes a trained adversary as safetensors with its metadata (format
``deception-shield/best-response-v1``, scenario, observation names, the training summary and
config, ``projected`` among them); ``load_best_response`` reads it back as an ``ActorOpponent``
for the same scenario and refuses another scenario or observation layout. The registry's
opponent name ``best-response:PATH`` is that loader, so a best response kept by ``dgshield
exploit --out`` replays against any ego in ``compare``, ``shield-table``, ``calibrate-shield``
and the sweeps.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from games.joint import JointState
from games.scenario import Scenario
from games.simulate import ControlDecision
from games.termination import step_outcome

from .networks import GaussianActor, Normalizer, TwinCritic, numpy_actor
from .vec_env import observe, sample_starts

__all__ = ["BestResponseConfig", "train_best_response", "ActorOpponent", "save_best_response",
           "read_best_response_metadata", "load_best_response", "FORMAT"]

FORMAT = "deception-shield/best-response-v1"
_REGENERATE = "with the dgshield exploit command recorded in its summary"


@dataclass(frozen=True, kw_only=True)
class BestResponseConfig:
    env_steps: int = 1_000_000
    num_envs: int = 64
    episode_steps: int = 100  # the tables' 10 s limit
    warmup_steps: int = 20_000  # uniformly random raw actions first
    steps_per_round: int = 2000
    updates_per_round: int = 200
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    lr: float = 3e-4
    alpha: float = 0.005  # fixed entropy temperature
    hidden: tuple[int, ...] = (256, 256)
    replay_capacity: int = 300_000
    projected: bool = True
    distribution: str = "demo"
    seed: int = 0

    def __post_init__(self):
        for name in ("env_steps", "num_envs", "episode_steps", "steps_per_round",
                     "updates_per_round", "batch_size", "replay_capacity"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if int(self.warmup_steps) < 0:
            raise ValueError(f"warmup_steps: expected >= 0, got {self.warmup_steps}")
        if not 0.0 < self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"gamma, tau: expected 0 < gamma < 1 and 0 < tau <= 1, got "
                             f"{self.gamma}, {self.tau}")
        if not (self.lr > 0 and self.alpha >= 0):
            raise ValueError(f"lr, alpha: expected lr > 0 and alpha >= 0, got {self.lr}, "
                             f"{self.alpha}")


class _Replay:
    def __init__(self, capacity, obs_dim, ego_dim, opp_dim):
        self.capacity, self.size, self.pos = int(capacity), 0, 0
        self.a = {"obs": np.zeros((capacity, obs_dim), np.float32),
                  "u_e": np.zeros((capacity, ego_dim), np.float32),
                  "u_o": np.zeros((capacity, opp_dim), np.float32),
                  "g": np.zeros(capacity, np.float32),
                  "obs2": np.zeros((capacity, obs_dim), np.float32),
                  "u_e2": np.zeros((capacity, ego_dim), np.float32),
                  "done": np.zeros(capacity, np.float32)}

    def add(self, **rows):
        k = rows["obs"].shape[0]
        idx = (self.pos + np.arange(k)) % self.capacity
        for key, value in rows.items():
            self.a[key][idx] = value
        self.pos = int((self.pos + k) % self.capacity)
        self.size = min(self.size + k, self.capacity)

    def sample(self, rng, n):
        idx = rng.integers(0, self.size, n)
        return {k: torch.from_numpy(v[idx]) for k, v in self.a.items()}


def _ego_control(ego, z: JointState, step: int) -> np.ndarray:
    u = ego.act(z, step)
    return np.asarray(u.control if isinstance(u, ControlDecision) else u, dtype=np.float64)


def train_best_response(scenario: Scenario, ego, cfg: BestResponseConfig, *,
                        on_round=None) -> tuple[GaussianActor, dict]:
    """Train the adversary of the module docstring against the frozen ``ego``; returns the
    actor and a summary (steps, wall time, the training failure rate of the last rounds)."""
    torch.manual_seed(int(cfg.seed))
    rng = np.random.default_rng([int(cfg.seed), 23])
    opp = scenario.dynamics.opponent
    probe = sample_starts(scenario, ((cfg.distribution, 1.0),), rng, 4096)
    sample = observe(scenario, "deception", probe)
    obs_dim = sample.shape[1]  # the game's observation (intersection-neural: + admissible box)
    norm = Normalizer(sample.mean(axis=0), np.maximum(sample.std(axis=0), 1e-3))
    ego_box = (scenario.dynamics.ego.control_lower, scenario.dynamics.ego.control_upper)
    box = (opp.control_lower, opp.control_upper)
    actor = GaussianActor(obs_dim, *box, cfg.hidden, norm, (-10.0, 1.0))
    critic = TwinCritic(obs_dim, ego_box, box, cfg.hidden, norm,
                        generator=torch.Generator().manual_seed(int(cfg.seed) + 99))
    target = copy.deepcopy(critic)
    for p in target.parameters():
        p.requires_grad_(False)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.lr)
    replay = _Replay(cfg.replay_capacity, obs_dim, ego_box[0].size, opp.control_dim)
    n, steps, rounds, since = int(cfg.num_envs), 0, 0, 0
    observe_ego = getattr(ego, "observe", None)
    outcomes: list[float] = []
    start = time.perf_counter()
    while steps < cfg.env_steps:
        z = sample_starts(scenario, ((cfg.distribution, 1.0),), rng, n)
        trials = np.arange(n) + steps  # distinct ids per batch for the ego's own seeding
        ego.reset(scenario, z, trials, int(cfg.seed))
        alive = np.ones(n, bool)
        failed = np.zeros(n, bool)
        pending = None  # (rows, obs, u_e, u_o, g, obs2, done) awaiting the ego's next control
        for t in range(int(cfg.episode_steps)):
            obs = observe(scenario, "deception", z)
            u_e = _ego_control(ego, z, t)
            if pending is not None:
                rows, *rest = pending
                replay.add(obs=rest[0], u_e=rest[1], u_o=rest[2], g=rest[3], obs2=rest[4],
                           u_e2=u_e[rows], done=rest[5])
                pending = None
            if steps < cfg.warmup_steps:
                u_o = rng.uniform(box[0], box[1], size=(n, opp.control_dim))
            else:
                with torch.no_grad():
                    a, _ = actor.sample(torch.from_numpy(obs.astype(np.float32)))
                u_o = a.numpy().astype(np.float64)
            z2, applied = scenario.game.step_unchecked(z, u_e, u_o, project=cfg.projected)
            if observe_ego is not None:  # the ego's violation monitor sees what was applied,
                observe_ego(z, applied, alive.copy())  # as in games.simulate
            ends = step_outcome(scenario.margins, z2.physical, alive)
            g, hit, done = ends.failure_margin, ends.failed, ends.ended
            rows = np.flatnonzero(alive)
            obs2 = observe(scenario, "deception", z2)
            pending = (rows, obs[rows], u_e[rows], u_o[rows], g[rows], obs2[rows],
                       done[rows].astype(np.float32))
            steps += rows.size
            since += rows.size
            failed |= hit
            alive &= ~done
            z2.physical[~alive] = z.physical[~alive]  # finished rows stay where they ended
            z2.belief[~alive] = z.belief[~alive]
            z = z2
            if not alive.any():
                break
        if pending is not None:  # the last step: no next control needed where done; the rest
            rows, *rest = pending  # timed out and are bootstrapped with the ego's last control
            replay.add(obs=rest[0], u_e=rest[1], u_o=rest[2], g=rest[3], obs2=rest[4],
                       u_e2=rest[1], done=rest[5])
        outcomes.append(float(failed.mean()))
        if replay.size >= max(cfg.batch_size, min(cfg.warmup_steps, cfg.replay_capacity)) and \
                since >= cfg.steps_per_round:
            updates = int(cfg.updates_per_round * since / cfg.steps_per_round)
            since = 0
            for _ in range(updates):
                b = replay.sample(rng, cfg.batch_size)
                with torch.no_grad():
                    a2, _ = actor.sample(b["obs2"])
                    # the twins' max: the pessimistic estimate for the minimiser (the min would
                    # compound the actor's exploitation of critic errors downwards)
                    q2 = target(b["obs2"], b["u_e2"], a2).max(dim=0).values
                    boot = (1 - cfg.gamma) * b["g"] + cfg.gamma * torch.minimum(b["g"], q2)
                    y = torch.where(b["done"] > 0.5, b["g"], boot)
                q = critic(b["obs"], b["u_e"], b["u_o"])
                loss = ((q - y) ** 2).mean(dim=1).sum()
                critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                critic_opt.step()
                a, logp = actor.sample(b["obs"])
                a_loss = (cfg.alpha * logp + critic(b["obs"], b["u_e"], a).max(dim=0).values
                          ).mean()
                actor_opt.zero_grad(set_to_none=True)
                a_loss.backward()
                actor_opt.step()
                with torch.no_grad():
                    torch._foreach_lerp_(list(target.parameters()), list(critic.parameters()),
                                         cfg.tau)
            rounds += 1
            if on_round is not None:
                on_round({"env_steps": steps, "rounds": rounds,
                          "train_failure_rate": float(np.mean(outcomes[-10:])),
                          "critic_loss": float(loss.detach()),
                          "wall_time_s": time.perf_counter() - start})
    actor.eval()
    summary = {"env_steps": int(steps), "rounds": rounds,
               "wall_time_s": round(time.perf_counter() - start, 1),
               "train_failure_rate_last_batches": float(np.mean(outcomes[-10:]))
               if outcomes else math.nan}
    return actor, summary


class ActorOpponent:
    """A trained adversary actor as a ``games.simulate.Opponent`` (deterministic mean; numpy
    inference). ``projected`` as the adversary was trained."""

    def __init__(self, actor: GaussianActor, scenario: Scenario, projected: bool):
        self._actor, self.scenario, self.projected = numpy_actor(actor), scenario, bool(projected)

    def reset(self, scenario, initial, trials, seed) -> None:
        pass

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        return self._actor(observe(self.scenario, "deception", z))


def save_best_response(path, scenario: Scenario, actor: GaussianActor, summary: dict) -> Path:
    """Write ``actor`` (trained for ``scenario``) with its metadata to ``path``; ``summary`` is
    ``train_best_response``'s, with the config (``projected`` and ``hidden`` are needed to load
    it back)."""
    from safetensors.torch import save_file

    config = summary.get("config", {})
    if not isinstance(config.get("projected"), bool) or "hidden" not in config:
        raise ValueError(f"summary: expected a config with 'projected' (bool) and 'hidden', got "
                         f"{config!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "scenario": scenario.name,
            "observation_names": list(scenario.observation_names), "summary": summary}
    tensors = {k: v.detach().contiguous().clone() for k, v in actor.state_dict().items()}
    save_file(tensors, str(path), metadata={"format": FORMAT, "metadata": json.dumps(meta)})
    return path


def read_best_response_metadata(path) -> dict:
    """The metadata of a best-response file, with the library's clear errors for a missing,
    truncated, corrupt or foreign file. (Files written before 2026-12-24 carry the format inside
    the metadata only; they are read too.)"""
    from safetensors import safe_open

    from ..safetensors_header import read_json_metadata, unreadable

    path = Path(path)
    try:
        return read_json_metadata(path, FORMAT, _REGENERATE)
    except ValueError as err:
        if "expected format" not in str(err):
            raise
    with safe_open(str(path), framework="pt") as fh:  # readable: only the header key differed
        header = fh.metadata() or {}
    try:
        meta = json.loads(header["metadata"])
    except (KeyError, json.JSONDecodeError) as err:
        raise unreadable(path, FORMAT, _REGENERATE, err) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: expected format {FORMAT!r}, got "
                         f"{header.get('format') or got!r}")
    return meta


def load_best_response(path, scenario: Scenario) -> ActorOpponent:
    """The adversary of a ``save_best_response`` file as an ``ActorOpponent`` on ``scenario``,
    projected as it was trained; a file for another scenario or observation layout, or whose
    tensors do not fit its recorded network, is refused with the field that differs."""
    from safetensors.torch import load_file

    from ..safetensors_header import unreadable

    meta = read_best_response_metadata(path)
    for key, want in (("scenario", scenario.name),
                      ("observation_names", list(scenario.observation_names))):
        if meta.get(key) != want:
            raise ValueError(f"{path}: best-response field {key!r} does not match: expected "
                             f"{want!r}, got {meta.get(key)!r}")
    config = meta.get("summary", {}).get("config", {})
    projected, hidden = config.get("projected"), config.get("hidden")
    if not isinstance(projected, bool) or not isinstance(hidden, list):
        raise ValueError(f"{path}: expected the summary's config to record 'projected' (bool) "
                         f"and 'hidden' (list), got {config!r}")
    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001 - safetensors raises its own error types
        raise unreadable(path, FORMAT, _REGENERATE, err) from None
    if "norm.centre" not in tensors or "norm.scale" not in tensors:
        raise ValueError(f"{path}: expected the adversary's normaliser tensors norm.centre and "
                         f"norm.scale, got {sorted(tensors)}")
    # the game's observation (intersection-neural: the admissible box too), as in training
    obs_dim = int(tensors["norm.centre"].numel())
    norm = Normalizer(tensors["norm.centre"].numpy(), tensors["norm.scale"].numpy())
    opp = scenario.dynamics.opponent
    actor = GaussianActor(obs_dim, opp.control_lower, opp.control_upper, tuple(hidden), norm)
    try:
        actor.load_state_dict(tensors)
    except RuntimeError as err:
        raise ValueError(f"{path}: the adversary's tensors do not fit the network of its config "
                         f"(hidden {hidden}, {obs_dim} observations): {err}") from None
    actor.eval()
    return ActorOpponent(actor, scenario, projected)

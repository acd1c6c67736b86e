r"""ISAACS: soft actor-critic for the two players of a (belief-space) safety game.

The game (this project's sign convention: margins and values >= 0 are safe; the ego maximises,
the opponent minimises). With the failure margin ``g`` and the discount ``gamma`` the learned
critic ``Q(z, u_e, u_o)`` approximates the time-discounted safety value (the discounted version of
paper eq. 6 for the avoid game that the authors trained)::

    Q(z, u_e, u_o) = (1 - gamma) g(z') + gamma min{ g(z'), max_{u_e'} min_{u_o'} Q(z', u_e', u_o') }

with ``z' = F(z, u_e, u_o)`` (the opponent's raw action is projected onto the inferred bound inside
F in the deception game). The Bellman target of a stored transition ``(z, u_e, u_o, g', z', d)``
is::

    y = g'                                                      if d (failure, or the ego
                                                                reached its target)
    y = (1 - gamma) g' + gamma min(g', min_i Qbar_i(z', a_e', a_o'))   otherwise (incl. time-outs)

(``GameConfig.mode = "avoid"``, the authors' game). The reach-avoid game (``"reach-avoid"``,
with the target margin ``l``, clipped to ``[-f, c]`` (``GameConfig.target_floor``, ``target_clip``);
used for crossing-5d, whose exact grid solution is a reach-avoid value
``V = min{g, max{l, max min V'}}``) uses::

    y = min(l', g')                                                   if d
    y = (1 - gamma) min(l', g') + gamma min(g', max(l', min_i Qbar_i(z', a_e', a_o')))  otherwise

Why a small floor ``f``: far from the target ``l' = -f`` on every step of the approach, so a state
that reaches the target after ``k`` steps with the terminal value ``y_T`` gets about
``gamma^k y_T - (1 - gamma^k) f``. crossing-5d's starts are about 50 steps from the line; at
``gamma = 0.99`` that is ``0.61 y_T - 0.39 f``, negative for ``f = 2`` whenever ``y_T < 1.3``, and
``y_T = min(l', g')`` is the target margin just past the line (under one step, about 1 m): the
symmetric clip makes the discounted value call every such start unsafe. Clipping only the lower
side changes no sign of ``l``, so the undiscounted reach-avoid set is the same.

``GameConfig.floor_anchor_only``: with the floor everywhere, ``max(l', Q') >= -f`` hides every
future collision (and a failure terminal is worth about ``-f`` too), so a policy sees a crash and a
safe stop that never reaches the target as equally bad. With the flag, ``l'`` inside
``max(l', Q')`` and in terminal targets is clipped to ``[-c, c]`` and only the anchor uses the
floor::

    y = min(l_c', g')                                                                    if d
    y = (1 - gamma) min(l_f', g') + gamma min(g', max(l_c', Q'))                         otherwise

where ``Qbar_i`` are the target twins (Polyak-averaged), ``a_e' ~ pi_e(z')`` and ``a_o' ~ pi_o(z')``
are sampled from the *current* actors (phase 1: ``a_o'`` uniform in the opponent's box; phase 2:
the frozen ego's deterministic action). A time-out is a truncation: it is bootstrapped, never
treated as failure or as terminal. Loss: ``MSE(Q_1, y) + MSE(Q_2, y)``; the twins are initialised
independently. Actor losses use the other player's action from the replay batch::

    ego:       E[ alpha_e log pi_e(a_e | z) - min_i Q_i(z, a_e, u_o) ],   a_e ~ pi_e
    opponent:  E[ alpha_o log pi_o(a_o | z) + max_i Q_i(z, u_e, a_o) ],   a_o ~ pi_o
    alpha:     E[ -log alpha (log pi + target_entropy) ],  target_entropy = -m, alpha <= alpha_0

Phases (``PhaseConfig.kind``): ``pretrain-ego`` (ego vs a uniformly random opponent),
``pretrain-opponent`` (best response to the frozen ego; its warm-up samples the *opponent's* box),
``joint`` (both learn, the ego only every ``ego_round_period`` rounds; data are collected against
the strongest stored opponent of the leaderboard).

Leaderboard (joint phase, every ``check_every_rounds`` rounds, on fixed evaluation starts drawn
once per run): the deterministic current ego is rolled out against the zero opponent, every stored
opponent and the current one, all in one batch. Opponents are scored by the current ego's safe rate
against them (lower is stronger); the current opponent replaces the weakest stored one when it is
stronger (or the board is not full). Egos are ranked by ``LeaderboardConfig.ego_rule``: "safe",
their worst-case (then mean) safe rate, or "safe-progress", the egos whose worst-case failure
rate is within ``max_failure`` of the best one's first, by how often they reach the target in
time (a time-out is safe, so "safe" alone prefers an ego that stops); the best ``keep_egos``
are kept with the critic of their time. At the end every stored ego plays every stored
opponent; the bundled opponent is the one with the lowest mean safe rate, the bundled ego the
best under the same rule (the authors shipped the last iterate).

Subnormal floats: ``Trainer.run`` trains with ``torch.set_flush_denormal(True)`` (and restores the
caller's setting). Adam's second moments of weights whose gradient is zero (dead ReLU units)
decay by ``beta2`` per step through the subnormal range, where x86 arithmetic is many times
slower: after 1.3 M steps of crossing-18d 34 % of the critic's moment entries were subnormal and
its AdamW step took 3.7-4.0 ms instead of 1.1-1.7 ms flushed (``docs/sweeps/subnormal_state.py``,
docs/isaacs.md). Flushing changes only values below
``1.2e-38``, which Adam's ``sqrt(v) + eps`` (``eps = 1e-8``) cannot tell from zero anyway.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import torch

from games.scenario import Scenario

from .checkpoint import save_artifact
from .config import PhaseConfig, TrainConfig, config_from_dict, config_to_dict
from .networks import GaussianActor, Normalizer, TwinCritic
from .replay import Batch, ReplayBuffer
from .vec_env import VecEnv, evaluate_outcomes, observation_names, observe, sample_starts

__all__ = ["Learner", "Trainer", "TrainResult", "normalizer_from_starts"]

RESUME_FILE = "resume.pt"
LOG_FILE = "log.jsonl"
ARTIFACT_FILE = "model.safetensors"


def normalizer_from_starts(scenario: Scenario, cfg: TrainConfig, count: int = 20_000):
    """Centre and scale of the observations over the training starts (scale >= 0.1)."""
    rng = np.random.default_rng([cfg.seed, 3])
    z = sample_starts(scenario, cfg.game.distributions, rng, count)
    obs = observe(scenario, cfg.game, z)
    lo, hi = obs.min(axis=0), obs.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 0.1)


def flush_denormal_enabled() -> bool:
    """Whether this thread flushes subnormal floats to zero (torch has no getter: a probe)."""
    return float(torch.tensor([1e-39], dtype=torch.float32).mul(1.0)[0]) == 0.0


def _step_on(loss: torch.Tensor, module: torch.nn.Module, opt: torch.optim.Optimizer) -> None:
    """Gradient step of ``module`` only: ``autograd.grad`` skips the critic's weight gradients
    (the actor losses flow through the critic, whose weights must not move here)."""
    params = [p for p in module.parameters() if p.requires_grad]
    grads = torch.autograd.grad(loss, params)
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    opt.step()


def _adamw(module: torch.nn.Module, lr: float, sac) -> torch.optim.AdamW:
    """AdamW of ``module`` with the config's kernel. ``fused`` (one pass per tensor) took 0.45x
    the time of ``foreach`` on an actor of the authors' size on this CPU (``dgshield bench
    trainer``, ``adamw-actor-step``, 2026-12-17); the optimiser steps were
    31 % of a training round in a profile of the 7 M-step run (docs/isaacs.md)."""
    kernel = {sac.optimizer: True}
    try:
        return torch.optim.AdamW(module.parameters(), lr=lr, weight_decay=sac.weight_decay,
                                 **kernel)
    except (RuntimeError, TypeError) as err:  # torch < 2.4: no fused AdamW on CPU
        raise ValueError(f"sac.optimizer: {sac.optimizer!r} is not available in torch "
                         f"{torch.__version__} ({err}); expected 'foreach' there") from err


NextOpponent = Literal["policy", "random"]
NextEgo = Literal["policy", "deterministic"]
NEXT_OPPONENTS = get_args(NextOpponent)
NEXT_EGOS = get_args(NextEgo)


def _check_choice(name: str, value, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name}: expected one of {allowed}, got {value!r}")


class Learner:
    """The three networks, the target critic, the temperatures and their optimisers."""

    def __init__(self, scenario: Scenario, cfg: TrainConfig, centre, scale):
        self.cfg = cfg
        ego, opp = scenario.dynamics.ego, scenario.dynamics.opponent
        self.obs_dim = len(observation_names(scenario, cfg.game))
        self.ego_box = (ego.control_lower, ego.control_upper)
        self.opponent_box = (opp.control_lower, opp.control_upper)
        net, sac = cfg.network, cfg.sac
        gen = torch.Generator().manual_seed(int(cfg.seed) * 1000 + 17)
        self.ego = GaussianActor(self.obs_dim, *self.ego_box, net.actor_hidden,
                                 Normalizer(centre, scale), net.log_std_bounds)
        self.opponent = GaussianActor(self.obs_dim, *self.opponent_box, net.actor_hidden,
                                      Normalizer(centre, scale), net.log_std_bounds)
        self.critic = TwinCritic(self.obs_dim, self.ego_box, self.opponent_box, net.critic_hidden,
                                 Normalizer(centre, scale), generator=gen)
        self.critic_target = copy.deepcopy(self.critic)
        for p in self.critic_target.parameters():
            p.requires_grad_(False)
        log_a0 = math.log(sac.initial_alpha)
        self.log_alpha_ego = torch.tensor(log_a0, requires_grad=True)
        self.log_alpha_opponent = torch.tensor(log_a0, requires_grad=True)
        self.critic_opt = _adamw(self.critic, sac.critic_lr, sac)
        self.ego_opt = _adamw(self.ego, sac.actor_lr, sac)
        self.opponent_opt = _adamw(self.opponent, sac.actor_lr, sac)
        # the temperatures: plain Adam, with the fused kernel where the config asks for it (a
        # step on a scalar is all optimiser overhead, which the fused kernel has least of)
        alpha_kernel = {"fused": True} if sac.optimizer == "fused" else {}
        self.alpha_ego_opt = torch.optim.Adam([self.log_alpha_ego], lr=max(sac.alpha_lr, 1e-12),
                                              **alpha_kernel)
        self.alpha_opponent_opt = torch.optim.Adam([self.log_alpha_opponent],
                                                   lr=max(sac.alpha_lr, 1e-12), **alpha_kernel)
        self._log_alpha_max = log_a0
        self.critic_steps = 0
        self.ego_steps = 0
        self.opponent_steps = 0
        lo, hi = (torch.as_tensor(v, dtype=torch.float32) for v in self.opponent_box)
        self._opp_lo, self._opp_span = lo, hi - lo

    # --- the three updates ----------------------------------------------------------------------
    def bellman_target(self, batch: Batch, next_opponent: NextOpponent = "policy",
                       next_ego: NextEgo = "policy") -> torch.Tensor:
        """The target ``y`` of the module docstring, ``(B,)``. ``next_opponent``: "policy" (a
        sample of the opponent actor) or "random" (uniform in its box); ``next_ego``: "policy"
        (a sample) or "deterministic" (the actor's mean)."""
        _check_choice("next_opponent", next_opponent, NEXT_OPPONENTS)
        _check_choice("next_ego", next_ego, NEXT_EGOS)
        gamma = self.cfg.sac.gamma
        with torch.no_grad():
            obs2 = batch.obs_next
            if next_ego == "deterministic":
                a_e = self.ego.deterministic(obs2)
            else:
                a_e, _ = self.ego.sample(obs2)
            if next_opponent == "random":
                noise = torch.rand(obs2.shape[0], self._opp_lo.numel())
                a_o = self._opp_lo + self._opp_span * noise
            else:
                a_o, _ = self.opponent.sample(obs2)
            q_next = self.critic_target(obs2, a_e, a_o).min(dim=0).values
            g = batch.margin_next
            if self.cfg.game.mode == "reach-avoid":
                low, high = self.cfg.game.target_range
                anchor = torch.minimum(batch.target_next.clamp(low, high), g)
                low, high = self.cfg.game.reach_range
                reach = batch.target_next.clamp(low, high)
                bootstrap = (1.0 - gamma) * anchor + gamma * torch.minimum(
                    g, torch.maximum(reach, q_next))
                return torch.where(batch.terminal > 0.5, torch.minimum(reach, g), bootstrap)
            bootstrap = (1.0 - gamma) * g + gamma * torch.minimum(g, q_next)
            return torch.where(batch.terminal > 0.5, g, bootstrap)

    def critic_step(self, batch: Batch, next_opponent: NextOpponent = "policy",
                    next_ego: NextEgo = "policy") -> float:
        y = self.bellman_target(batch, next_opponent, next_ego)
        q = self.critic(batch.obs, batch.u_ego, batch.u_opponent)
        loss = ((q - y) ** 2).mean(dim=1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.sac.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.cfg.sac.grad_clip)
        self.critic_opt.step()
        self.critic_steps += 1
        if self.critic_steps % self.cfg.sac.target_period == 0:
            self.soft_update()
        return float(loss.detach())

    @torch.no_grad()
    def soft_update(self) -> None:
        tau = self.cfg.sac.tau
        src = list(self.critic.parameters())
        dst = list(self.critic_target.parameters())
        torch._foreach_lerp_(dst, src, tau)

    @staticmethod
    def alpha_gradient(log_prob: torch.Tensor, action_dim: int) -> torch.Tensor:
        """d/d(log alpha) of the temperature loss ``-(log_alpha * (log_prob - action_dim)).mean()``,
        i.e. ``-(log_prob - action_dim).mean()``: set by hand, without a backward pass."""
        return -(log_prob.detach() - action_dim).mean()

    def _alpha_step(self, log_alpha, opt, log_prob, action_dim) -> None:
        if not self.cfg.sac.learn_alpha:
            return
        log_alpha.grad = self.alpha_gradient(log_prob, action_dim)
        opt.step()
        with torch.no_grad():
            log_alpha.clamp_(max=self._log_alpha_max)

    def ego_step(self, batch: Batch) -> tuple[float, float]:
        a, log_prob = self.ego.sample(batch.obs)
        q = self.critic(batch.obs, a, batch.u_opponent).min(dim=0).values
        alpha = self.log_alpha_ego.detach().exp()
        loss = (alpha * log_prob - q).mean()
        _step_on(loss, self.ego, self.ego_opt)
        self._alpha_step(self.log_alpha_ego, self.alpha_ego_opt, log_prob, self.ego.action_dim)
        self.ego_steps += 1
        return float(loss.detach()), float(-log_prob.detach().mean())

    def opponent_step(self, batch: Batch) -> tuple[float, float]:
        a, log_prob = self.opponent.sample(batch.obs)
        q = self.critic(batch.obs, batch.u_ego, a).max(dim=0).values
        alpha = self.log_alpha_opponent.detach().exp()
        loss = (alpha * log_prob + q).mean()
        _step_on(loss, self.opponent, self.opponent_opt)
        self._alpha_step(self.log_alpha_opponent, self.alpha_opponent_opt, log_prob,
                         self.opponent.action_dim)
        self.opponent_steps += 1
        return float(loss.detach()), float(-log_prob.detach().mean())

    # --- state --------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "ego": self.ego.state_dict(), "opponent": self.opponent.state_dict(),
            "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
            "log_alpha_ego": self.log_alpha_ego.detach().clone(),
            "log_alpha_opponent": self.log_alpha_opponent.detach().clone(),
            "critic_opt": self.critic_opt.state_dict(), "ego_opt": self.ego_opt.state_dict(),
            "opponent_opt": self.opponent_opt.state_dict(),
            "alpha_ego_opt": self.alpha_ego_opt.state_dict(),
            "alpha_opponent_opt": self.alpha_opponent_opt.state_dict(),
            "counts": (self.critic_steps, self.ego_steps, self.opponent_steps),
        }

    def load_state_dict(self, data: dict) -> None:
        self.ego.load_state_dict(data["ego"])
        self.opponent.load_state_dict(data["opponent"])
        self.critic.load_state_dict(data["critic"])
        self.critic_target.load_state_dict(data["critic_target"])
        with torch.no_grad():
            self.log_alpha_ego.copy_(data["log_alpha_ego"])
            self.log_alpha_opponent.copy_(data["log_alpha_opponent"])
        for name in ("critic_opt", "ego_opt", "opponent_opt", "alpha_ego_opt",
                     "alpha_opponent_opt"):
            getattr(self, name).load_state_dict(data[name])
        self.critic_steps, self.ego_steps, self.opponent_steps = data["counts"]


def _torch_policy(actor: GaussianActor):
    @torch.inference_mode()
    def act(obs: np.ndarray) -> np.ndarray:
        return actor.deterministic(torch.from_numpy(obs.astype(np.float32))).numpy().astype(
            np.float64)

    return act


def _snapshot(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@dataclass
class _Board:
    """Leaderboard entries: opponents ``{id, step, state, safe_rate}``, egos ``{id, step, ego,
    critic, worst, mean}``."""

    opponents: list = field(default_factory=list)
    egos: list = field(default_factory=list)
    next_id: int = 0
    history: list = field(default_factory=list)


@dataclass(frozen=True)
class TrainResult:
    artifact: Path
    env_steps: int
    critic_steps: int
    ego_steps: int
    opponent_steps: int
    wall_time_s: float
    selection: dict


class Trainer:
    """Runs (and resumes) a whole training; see the module docstring."""

    def __init__(self, scenario: Scenario, cfg: TrainConfig, out_dir, *, progress: bool = True,
                 tensorboard: bool = True):
        if scenario.name != cfg.game.scenario:
            raise ValueError(f"scenario: expected {cfg.game.scenario!r} (the config's), got "
                             f"{scenario.name!r}")
        self.scenario, self.cfg = scenario, cfg
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        torch.set_num_threads(int(cfg.torch_threads))
        torch.manual_seed(int(cfg.seed))
        centre, scale = normalizer_from_starts(scenario, cfg)
        self.learner = Learner(scenario, cfg, centre, scale)
        self.collector = copy.deepcopy(self.learner.opponent)  # data-collection opponent
        self.env = VecEnv(scenario, cfg.game, cfg.num_envs, cfg.seed)
        self.replay = ReplayBuffer(cfg.replay_capacity, self.learner.obs_dim,
                                   scenario.dynamics.ego.control_dim,
                                   scenario.dynamics.opponent.control_dim)
        self.rng = np.random.default_rng([int(cfg.seed), 11])
        self.eval_starts = sample_starts(scenario, cfg.game.distributions,
                                         np.random.default_rng([int(cfg.seed), 5]),
                                         cfg.leaderboard.eval_states)
        self.board = _Board()
        self.phase = 0
        self.phase_steps = 0
        self.phase_rounds = 0
        self.env_steps = 0
        self.wall_time_s = 0.0
        self._writer = None
        self._tensorboard = tensorboard
        self._tic = None  # start of the timed segment of this process (None: not running)
        self._resume_log_bytes = None
        self.obs = self.env.obs
        if (self.out / RESUME_FILE).exists():
            self._resume()

    # --- wall time ----------------------------------------------------------------------------
    def _elapsed(self) -> float:
        """Training wall time so far: the banked time of earlier segments (and processes, on
        resume) plus the running segment."""
        live = 0.0 if self._tic is None else time.perf_counter() - self._tic
        return self.wall_time_s + live

    def _bank_time(self) -> None:
        self.wall_time_s = self._elapsed()
        self._tic = time.perf_counter()

    # --- logging ------------------------------------------------------------------------------
    def _log(self, kind: str, **values) -> None:
        row = {"kind": kind, "phase": self.phase, "env_steps": self.env_steps,
               "critic_steps": self.learner.critic_steps, "wall_time_s": round(
                   self._elapsed(), 2), **values}
        with open(self.out / LOG_FILE, "a") as fh:
            fh.write(json.dumps(row) + "\n")
        writer = self._tb()
        if writer is not None:
            for key, value in values.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    writer.add_scalar(f"{kind}/{key}", value, self.env_steps)

    def _tb(self):
        if not self._tensorboard:
            return None
        if self._writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional: the JSONL log has every scalar
                self._tensorboard = False
                return None
            self._writer = SummaryWriter(str(self.out / "tensorboard"))
        return self._writer

    # --- data collection ------------------------------------------------------------------------
    def _random(self, box, n: int) -> np.ndarray:
        lo, hi = box
        return lo + (hi - lo) * self.rng.random((n, lo.size))

    @torch.no_grad()
    def _actions(self, phase: PhaseConfig):
        n = self.cfg.num_envs
        obs_t = torch.from_numpy(self.obs.astype(np.float32))
        warm = self.phase_steps < phase.warmup_steps
        lrn = self.learner
        if phase.kind == "pretrain-ego":
            u_e = self._random(lrn.ego_box, n) if warm else lrn.ego.sample(obs_t)[0].numpy()
            u_o = self._random(lrn.opponent_box, n)
        elif phase.kind == "pretrain-opponent":
            u_e = lrn.ego.deterministic(obs_t).numpy()
            u_o = (self._random(lrn.opponent_box, n) if warm
                   else lrn.opponent.sample(obs_t)[0].numpy())
        else:
            u_e = lrn.ego.sample(obs_t)[0].numpy()
            u_o = self.collector.sample(obs_t)[0].numpy()
        return u_e.astype(np.float64), u_o.astype(np.float64)

    def _collect(self, phase: PhaseConfig, steps: int) -> None:
        for _ in range(max(1, steps // self.cfg.num_envs)):
            u_e, u_o = self._actions(phase)
            res = self.env.step(u_e, u_o)
            self.replay.add(self.obs, u_e, u_o, res.margin_next, res.obs_next, res.terminal,
                            res.target_next)
            self.obs = res.obs
            self.env_steps += self.cfg.num_envs
            self.phase_steps += self.cfg.num_envs

    # --- optimisation ----------------------------------------------------------------------------
    def _round(self, phase: PhaseConfig) -> dict:
        lrn, sac = self.learner, self.cfg.sac
        next_opp = "random" if phase.kind == "pretrain-ego" else "policy"
        next_ego = "deterministic" if phase.kind == "pretrain-opponent" else "policy"
        ego_now = phase.ego_learns and self.phase_rounds % phase.ego_round_period == 0
        stats = {"critic_loss": 0.0, "ego_loss": math.nan, "ego_entropy": math.nan,
                 "opponent_loss": math.nan, "opponent_entropy": math.nan}
        ego_sum, opp_sum, n_e, n_o = np.zeros(2), np.zeros(2), 0, 0
        for k in range(phase.updates_per_round):
            batch = self.replay.sample(self.rng, sac.batch_size)
            stats["critic_loss"] += lrn.critic_step(batch, next_opp, next_ego)
            if k % phase.actor_period == 0:
                if phase.opponent_learns:
                    opp_sum += lrn.opponent_step(batch)
                    n_o += 1
                if ego_now:
                    ego_sum += lrn.ego_step(batch)
                    n_e += 1
        stats["critic_loss"] /= phase.updates_per_round
        if n_e:
            stats["ego_loss"], stats["ego_entropy"] = (ego_sum / n_e).tolist()
        if n_o:
            stats["opponent_loss"], stats["opponent_entropy"] = (opp_sum / n_o).tolist()
        stats["alpha_ego"] = float(lrn.log_alpha_ego.detach().exp())
        stats["alpha_opponent"] = float(lrn.log_alpha_opponent.detach().exp())
        return stats

    # --- leaderboard ---------------------------------------------------------------------------
    def _opponent_fn(self, state: dict):
        actor = copy.deepcopy(self.learner.opponent)
        actor.load_state_dict(state)
        return _torch_policy(actor)

    def _check(self, phase: PhaseConfig) -> dict:
        lrn, board, lb = self.learner, self.board, self.cfg.leaderboard
        ego_fn = _torch_policy(lrn.ego)
        stored = [self._opponent_fn(o["state"]) for o in board.opponents]
        opponents = [None, *stored, _torch_policy(lrn.opponent)]
        safe, reached = evaluate_outcomes(self.scenario, self.cfg.game, ego_fn, opponents,
                                          self.eval_starts, lb.eval_steps,
                                          progress_steps=lb.progress_steps)
        zero_rate, stored_rates, current_rate = safe[0], safe[1:-1], safe[-1]
        worst = float(safe.min())
        result = {"safe_vs_zero": float(zero_rate), "safe_vs_current": float(current_rate),
                  "safe_worst": worst, "safe_mean": float(safe.mean()),
                  "reached_worst": float(reached.min()), "reached_mean": float(reached.mean())}
        if phase.kind != "joint":
            return result
        for entry, rate in zip(board.opponents, stored_rates, strict=True):
            entry["safe_rate"] = float(rate)  # history weight 0: the latest check counts
        new = {"id": board.next_id, "step": self.env_steps, "state": _snapshot(lrn.opponent),
               "safe_rate": float(current_rate)}
        board.next_id += 1
        if len(board.opponents) < lb.keep_opponents:
            board.opponents.append(new)
        else:
            weakest = int(np.argmax([o["safe_rate"] for o in board.opponents]))
            if board.opponents[weakest]["safe_rate"] > current_rate:
                board.opponents[weakest] = new
        board.egos.append({"id": board.next_id, "step": self.env_steps,
                           "ego": _snapshot(lrn.ego), "critic": _snapshot(lrn.critic),
                           "opponent": _snapshot(lrn.opponent), "worst": worst,
                           "mean": float(safe.mean()), "reached_worst": float(reached.min()),
                           "reached_mean": float(reached.mean())})
        board.next_id += 1
        best = max(e["worst"] for e in board.egos)
        board.egos.sort(key=lambda e: (*self._ego_key(e, best), e["step"]), reverse=True)
        del board.egos[lb.keep_egos:]
        strongest = min(board.opponents, key=lambda o: o["safe_rate"])
        self.collector.load_state_dict(strongest["state"])
        result["strongest_opponent_safe"] = strongest["safe_rate"]
        result["board_best_ego_worst"] = board.egos[0]["worst"]
        board.history.append({"env_steps": self.env_steps, "safe": safe.tolist(),
                              "reached": reached.tolist()})
        return result

    def _ego_key(self, entry: dict, best_worst_safe: float) -> tuple:
        # entries stored by a run before the progress fields read as never reaching the target
        return self.cfg.leaderboard.ego_key(entry["worst"], entry["mean"],
                                            entry.get("reached_worst", 0.0),
                                            entry.get("reached_mean", 0.0), best_worst_safe)

    def _select(self) -> dict:
        """Every stored ego (and the current one) against every stored opponent (and the
        current one, and the zero opponent); see the module docstring."""
        lrn, board, lb = self.learner, self.board, self.cfg.leaderboard
        egos = list(board.egos) + [{"id": -1, "step": self.env_steps, "ego": _snapshot(lrn.ego),
                                    "critic": _snapshot(lrn.critic),
                                    "opponent": _snapshot(lrn.opponent)}]
        opps = list(board.opponents) + [{"id": -1, "step": self.env_steps,
                                         "state": _snapshot(lrn.opponent)}]
        opp_fns = [None] + [self._opponent_fn(o["state"]) for o in opps]
        matrix, reach = [], []
        for e in egos:
            actor = copy.deepcopy(lrn.ego)
            actor.load_state_dict(e["ego"])
            safe, reached = evaluate_outcomes(self.scenario, self.cfg.game, _torch_policy(actor),
                                              opp_fns, self.eval_starts, lb.eval_steps,
                                              progress_steps=lb.progress_steps)
            matrix.append(safe)
            reach.append(reached)
        matrix, reach = np.array(matrix), np.array(reach)  # (egos, 1 + opponents)
        strongest = int(np.argmin(matrix[:, 1:].mean(axis=0)))
        worst, mean = matrix.min(axis=1), matrix.mean(axis=1)
        r_worst, r_mean = reach.min(axis=1), reach.mean(axis=1)
        keys = [lb.ego_key(float(worst[i]), float(mean[i]), float(r_worst[i]), float(r_mean[i]),
                           float(worst.max())) for i in range(len(egos))]
        best = max(range(len(egos)), key=lambda i: (keys[i], i))  # ties: the latest, as before
        chosen = egos[best]
        lrn.ego.load_state_dict(chosen["ego"])
        lrn.critic.load_state_dict(chosen["critic"])
        lrn.opponent.load_state_dict(opps[strongest]["state"])
        return {"ego_step": int(chosen["step"]), "ego_worst_safe": float(worst[best]),
                "ego_mean_safe": float(mean[best]), "ego_worst_reached": float(r_worst[best]),
                "ego_mean_reached": float(r_mean[best]), "ego_rule": lb.ego_rule,
                "opponent_step": int(opps[strongest]["step"]),
                "opponent_mean_safe": float(matrix[:, 1 + strongest].mean()),
                "matrix": matrix.tolist(), "reached_matrix": reach.tolist(),
                "ego_steps": [int(e["step"]) for e in egos],
                "opponent_steps": [0] + [int(o["step"]) for o in opps]}

    # --- resume --------------------------------------------------------------------------------
    def _save_resume(self) -> None:
        state = {
            "config": config_to_dict(self.cfg), "learner": self.learner.state_dict(),
            "collector": self.collector.state_dict(), "replay": self.replay.state_dict(),
            "env": self.env.state_dict(), "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "board": self.board.__dict__,
            "counters": (self.phase, self.phase_steps, self.phase_rounds, self.env_steps,
                         self.wall_time_s), "obs": self.obs,
            # the log's length at this state: a resume drops the rows written after it (a run
            # killed between checkpoints would otherwise log those rounds twice)
            "log_bytes": self._log_bytes(),
        }
        tmp = self.out / (RESUME_FILE + ".tmp")
        torch.save(state, tmp)
        tmp.replace(self.out / RESUME_FILE)

    def _resume(self) -> None:
        state = torch.load(self.out / RESUME_FILE, weights_only=False)
        # read through config_from_dict: a state saved before a config field existed gets the
        # value that run used (e.g. sac.optimizer "foreach"). The thread count is how the run is
        # executed, not what it computes: a run may resume with another one.
        saved = config_to_dict(config_from_dict(state["config"]))
        saved["torch_threads"] = self.cfg.torch_threads
        if saved != config_to_dict(self.cfg):
            raise ValueError(f"{self.out / RESUME_FILE}: expected a run of the same config, got "
                             f"a different one (use a new --out directory)")
        self.learner.load_state_dict(state["learner"])
        self.collector.load_state_dict(state["collector"])
        self.replay.load_state_dict(state["replay"])
        self.env.load_state_dict(state["env"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.board = _Board(**state["board"])
        (self.phase, self.phase_steps, self.phase_rounds, self.env_steps,
         self.wall_time_s) = state["counters"]
        self.obs = state["obs"]
        # the log is cut back to this state only when training goes on (run), so that reading a
        # run's state (a snapshot of a run still training) leaves its files alone
        self._resume_log_bytes = state.get("log_bytes")  # states saved before it: kept as is

    def _log_bytes(self) -> int:
        log = self.out / LOG_FILE
        return log.stat().st_size if log.exists() else 0

    def _truncate_log(self, size: int | None) -> None:
        log = self.out / LOG_FILE
        if size is None or not log.exists() or log.stat().st_size <= size:
            return
        with open(log, "r+b") as fh:
            fh.truncate(size)

    # --- snapshot -------------------------------------------------------------------------------
    def snapshot(self, path) -> Path:
        """Write the learner's current networks (not the leaderboard's selection, which only the
        end of the run makes) as a checked checkpoint at ``path``, to look at a long run while it
        trains or after it stopped; metadata ``extra`` says it is a snapshot and where."""
        steps = self._steps()
        extra = {"snapshot": True, "phase": self.phase, "phase_steps": self.phase_steps,
                 "wall_time_s": self.wall_time_s}
        return save_artifact(path, self.scenario, self.cfg, self.learner.ego,
                             self.learner.opponent, self.learner.critic, steps=steps, extra=extra)

    def _steps(self) -> dict:
        lrn = self.learner
        return {"env_steps": self.env_steps, "critic_steps": lrn.critic_steps,
                "ego_steps": lrn.ego_steps, "opponent_steps": lrn.opponent_steps}

    # --- the run ---------------------------------------------------------------------------------
    def run(self, *, stop_after_rounds: int | None = None) -> TrainResult | None:
        """Train to the end of the schedule (or stop after ``stop_after_rounds`` rounds, saving
        the resume state, and return None)."""
        bar = _progress(self.cfg.total_env_steps, self.env_steps, self.progress)
        rounds_here = 0
        self._truncate_log(self._resume_log_bytes)
        self._resume_log_bytes = None
        flushed = flush_denormal_enabled()
        torch.set_flush_denormal(True)  # see the module docstring ("Subnormal floats")
        self._tic = time.perf_counter()
        try:
            while self.phase < len(self.cfg.phases):
                phase = self.cfg.phases[self.phase]
                lb = self.cfg.leaderboard
                if self.phase_steps == 0 and phase.kind == "joint":
                    self._log("check", **self._check(phase))  # check once before joint training
                while self.phase_steps < phase.env_steps:
                    before = self.env_steps
                    self._collect(phase, phase.steps_per_round)
                    if len(self.replay) >= max(phase.min_replay, self.cfg.sac.batch_size):
                        stats = self._round(phase)
                        self.phase_rounds += 1
                        self._log("round", **stats)
                        if self.phase_rounds % lb.check_every_rounds == 0:
                            self._log("check", **self._check(phase))
                            self._bank_time()
                            self._save_resume()
                    bar.update(self.env_steps - before)
                    rounds_here += 1
                    if stop_after_rounds is not None and rounds_here >= stop_after_rounds:
                        self._bank_time()
                        self._save_resume()
                        return None
                self._log("phase_end", **self._check(phase))
                self.phase += 1
                self.phase_steps = 0
                self.phase_rounds = 0
                self._bank_time()
                self._save_resume()
            selection = self._select()
            self._log("selection", ego_worst_safe=selection["ego_worst_safe"],
                      ego_mean_safe=selection["ego_mean_safe"],
                      opponent_mean_safe=selection["opponent_mean_safe"])
            self._bank_time()
            lrn = self.learner
            steps = self._steps()
            path = save_artifact(self.out / ARTIFACT_FILE, self.scenario, self.cfg, lrn.ego,
                                 lrn.opponent, lrn.critic, steps=steps,
                                 extra={"selection": selection,
                                        "wall_time_s": self.wall_time_s})
            return TrainResult(path, self.env_steps, lrn.critic_steps, lrn.ego_steps,
                               lrn.opponent_steps, self.wall_time_s, selection)
        finally:
            torch.set_flush_denormal(flushed)
            self._tic = None
            bar.close()
            if self._writer is not None:
                self._writer.flush()


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="step", unit_scale=True, dynamic_ncols=True,
                mininterval=5.0)

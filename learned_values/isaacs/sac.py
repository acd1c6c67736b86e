r"""ISAACS' learner: soft actor-critic for the two players of a (belief-space) safety game.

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

Subnormal floats: ``Trainer.run`` trains with ``torch.set_flush_denormal(True)`` (and restores the
caller's setting). Adam's second moments of weights whose gradient is zero (dead ReLU units)
decay by ``beta2`` per step through the subnormal range, where x86 arithmetic is many times
slower (docs/isaacs.md has the measurement, ``docs/sweeps/subnormal_state.py`` the script).
Flushing changes only values below
``1.2e-38``, which Adam's ``sqrt(v) + eps`` (``eps = 1e-8``) cannot tell from zero anyway.
"""

from __future__ import annotations

import copy
import math
from typing import Literal, get_args

import numpy as np
import torch

from games.scenario import Scenario

from .config import TrainConfig
from .families import build_networks, family_for, opponent_sample
from .replay import Batch
from .vec_env import observation_names, observe, sample_starts

__all__ = ["Learner", "normalizer_from_starts", "flush_denormal_enabled", "NEXT_OPPONENTS",
           "NEXT_EGOS"]

def normalizer_from_starts(scenario: Scenario, cfg: TrainConfig, count: int = 20_000):
    """Centre and scale of the observations over the training starts (scale >= 0.1).

    The mode family (``families``) normalises the physical state only: its centre and scale are
    computed from ``MODE_NORMALIZER_STARTS`` starts' physical states (each start runs the
    predictor once, so 20 000 would cost about half a minute) and are 0 / 1 for the rest of the
    observation, which those networks scale themselves."""
    rng = np.random.default_rng([cfg.seed, 3])
    if family_for(scenario, cfg.game.game) == "mode":
        z = sample_starts(scenario, cfg.game.distributions, rng, min(count,
                                                                     MODE_NORMALIZER_STARTS))
        x = np.asarray(z.physical)
        d = len(observation_names(scenario, cfg.game))
        centre, scale = np.zeros(d), np.ones(d)
        lo, hi = x.min(axis=0), x.max(axis=0)
        centre[:x.shape[1]] = 0.5 * (lo + hi)
        scale[:x.shape[1]] = np.maximum(0.5 * (hi - lo), 0.1)
        return centre, scale
    z = sample_starts(scenario, cfg.game.distributions, rng, count)
    obs = observe(scenario, cfg.game, z)
    lo, hi = obs.min(axis=0), obs.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 0.1)


MODE_NORMALIZER_STARTS = 4000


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
    """AdamW of ``module`` with the config's kernel (``fused``: one pass per tensor, the faster
    one; ``dgshield bench trainer``, row ``adamw-actor-step``, and docs/isaacs.md have the
    numbers)."""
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
    """The three networks, the target critic, the temperatures and their optimisers.

    The networks are those of the scenario's family (``families.family_for``: the flat actors
    and twin critic, or the mode networks on a mode belief); every update below reads the same
    for both (the opponent is called through ``families.opponent_sample``, which gives the mode
    adversary the ego's action)."""

    def __init__(self, scenario: Scenario, cfg: TrainConfig, centre, scale):
        self.cfg = cfg
        ego, opp = scenario.dynamics.ego, scenario.dynamics.opponent
        self.obs_dim = len(observation_names(scenario, cfg.game))
        self.ego_box = (ego.control_lower, ego.control_upper)
        self.opponent_box = (opp.control_lower, opp.control_upper)
        sac = cfg.sac
        gen = torch.Generator().manual_seed(int(cfg.seed) * 1000 + 17)
        self.family, self.ego, self.opponent, self.critic = build_networks(
            scenario, cfg, centre, scale, gen)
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
                a_o, _ = opponent_sample(self.opponent, obs2, a_e)
            q_next = self.critic_target(obs2, a_e, a_o).min(dim=0).values
            return self._backup(batch, q_next)

    def _backup(self, batch: Batch, q_next: torch.Tensor) -> torch.Tensor:
        """The game's target ``y`` from the next value ``q_next (B,)`` (module docstring)."""
        gamma = self.cfg.sac.gamma
        with torch.no_grad():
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

    def _critic_update(self, loss: torch.Tensor) -> float:
        """One optimiser step of the critic on ``loss`` (clipped), the target's soft update on
        its period; returns the loss."""
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.sac.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.cfg.sac.grad_clip)
        self.critic_opt.step()
        self.critic_steps += 1
        if self.critic_steps % self.cfg.sac.target_period == 0:
            self.soft_update()
        return float(loss.detach())

    def critic_step(self, batch: Batch, next_opponent: NextOpponent = "policy",
                    next_ego: NextEgo = "policy") -> float:
        y = self.bellman_target(batch, next_opponent, next_ego)
        q = self.critic(batch.obs, batch.u_ego, batch.u_opponent)
        loss = ((q - y) ** 2).mean(dim=1).sum()
        return self._critic_update(loss)

    # --- the static pretraining phase (mode family; config.PhaseConfig "pretrain-static") ------
    def _static(self, critic, obs, u_e) -> torch.Tensor:
        """``(2, B)``: the twins' static parts ``Q_s(x_ego, u_e)`` (no opponent)."""
        return torch.stack([twin.static(obs, u_e) for twin in critic.twins])

    def static_target(self, batch: Batch) -> torch.Tensor:
        """The target of ``Q_s``: the game's backup with ``Qbar_s(z', a_e')``, ``a_e' ~ pi_e``;
        the batch's margins are the ego-only ones (``families.ego_only_margins``)."""
        with torch.no_grad():
            a_e, _ = self.ego.sample(batch.obs_next)
            q_next = self._static(self.critic_target, batch.obs_next, a_e).min(dim=0).values
        return self._backup(batch, q_next)

    def static_critic_step(self, batch: Batch) -> float:
        """One step of the static parts only (the interaction parts get no gradient)."""
        if self.family != "mode":
            raise ValueError(f"static pretraining: expected the mode family, got {self.family!r}")
        y = self.static_target(batch)
        q = self._static(self.critic, batch.obs, batch.u_ego)
        loss = ((q - y) ** 2).mean(dim=1).sum()
        return self._critic_update(loss)

    def static_ego_step(self, batch: Batch) -> tuple[float, float]:
        """The ego actor against ``min_i Q_s,i`` (no opponent)."""
        a, log_prob = self.ego.sample(batch.obs)
        q = self._static(self.critic, batch.obs, a).min(dim=0).values
        return self._ego_update(q, log_prob)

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

    def _ego_update(self, q: torch.Tensor, log_prob: torch.Tensor) -> tuple[float, float]:
        """One actor step of the ego on ``alpha log pi - q`` and its temperature step; returns
        the loss and the entropy estimate."""
        alpha = self.log_alpha_ego.detach().exp()
        loss = (alpha * log_prob - q).mean()
        _step_on(loss, self.ego, self.ego_opt)
        self._alpha_step(self.log_alpha_ego, self.alpha_ego_opt, log_prob, self.ego.action_dim)
        self.ego_steps += 1
        return float(loss.detach()), float(-log_prob.detach().mean())

    def ego_step(self, batch: Batch) -> tuple[float, float]:
        a, log_prob = self.ego.sample(batch.obs)
        q = self.critic(batch.obs, a, batch.u_opponent).min(dim=0).values
        return self._ego_update(q, log_prob)

    def opponent_step(self, batch: Batch) -> tuple[float, float]:
        a, log_prob = opponent_sample(self.opponent, batch.obs, batch.u_ego)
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



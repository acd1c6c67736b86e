"""Permutation-invariant ISAACS networks over a mode belief (paper appendix, "High-dim (200D)").

Input: the joint state ``z = [x | b]`` of ``intersection-neural`` (``games.modes`` layout): the
physical state ``x (B, n)`` and, per mode k = 1..K, its weight ``w_k`` and nominal action ``u_k
(m_o)``; the belief's history frames are the learning dynamics' memory and are not an input (as
MTR's history stays inside MTR in the paper). A mode is *plausible* when ``w_k >= threshold``
(the scenario's 0.05 mask); after NMS at least one is. A user's updater may leave none: the
networks then pool over every mode (as the inferred bound relaxes to every hypothesis, level 0)
instead of over an empty set (-inf). The networks treat the modes as a set: permuting them
(weights and nominal actions together) changes no output (tested).

Shared block, ``ModeEncoder`` (the paper's "encode the states and each prediction mode
independently by MLPs, concatenate the state feature to each mode feature, another MLP")::

    s   = MLP_s(context)                 context = [normalised x, actions scaled to [-1, 1]]
    m_k = MLP_m([w_k, u_k / half box])
    e_k = MLP_j([s, m_k])                per-mode features (B, K, H)
    p   = max_{k pooled} e_k             pooled feature (B, H); pooled: the plausible modes,
                                         every mode where none is

* ``ModeEgoActor`` (context x): ``p`` -> the tanh-squashed Gaussian of
  ``networks.GaussianActor`` on the ego's box (the same sampler and log-probability).
* ``ModeAdversary`` (context [x, u_ego], plus the admissible box on a game with one): per
  mode, ``MLP_h([e_k, p]) -> (logit_k, mu_k, log_sigma_k)``; the action is drawn from the
  mixture ``sum_k pi_k SquashedGaussian_k`` over the *active* modes, component k squashed onto
  mode k's set ``B_k = [u_k - d, u_k + d]`` (``d = (2 m/s^2, 0.1 rad)``) intersected with the
  physical box and, on a game with an admissible set (``intersection-neural``'s lane
  discipline, ``HypothesisSpace.admissible``), with the admissible box ``A(x)``; a mode is
  active when it is plausible and ``B_k`` is not empty, and ``pi = softmax(logits)`` over the
  active modes. Where no mode is active (no plausible mode, or every plausible ``B_k`` empty),
  the bound relaxes as ``HypothesisSpace.inferred_bound`` does (level 0): every component is
  squashed onto the physical box intersected with ``A(x)``, or onto the physical box where that
  is empty, with ``pi`` over the pooled modes (above). So every sample lies in the inferred
  bound (the union of the active ``B_k``, or the relaxed box), enforced by the distribution,
  not by a projection (tested against ``HypothesisSpace.inferred_bound`` on both games).
  ``A(x)`` is an *input* (``admissible=(lower, upper)``, ``(B, m)`` each, from
  ``admissible_bounds(space, physical, belief)``), required exactly when the network was built
  with ``admissible=True``; it also enters the context, scaled by the opponent box.
  ``log_prob(a)`` is the mixture density, each component's density zero outside its set. A
  set that is a single point in some dimension (width <= ``POINT_WIDTH``, e.g. a one-point
  steering interval of ``RouteCorridorSet``) puts all its mass on that point: the density is
  then taken with respect to the counting measure in that dimension (the factor 1 there; the
  action must be within ``POINT_WIDTH`` of the point), Lebesgue in the others. Where every
  component is degenerate in the same dimension, as when ``A(x)`` is one steering, that is a
  proper density again (tested); a mixture of degenerate and non-degenerate components (a mode
  box touching ``A(x)`` in exactly one point) is not, and is left at that.
  Deterministic action: the most probable component's squashed mean.
* ``ModeCritic``: a *static* critic ``Q_s(x_ego, u_ego)`` (an MLP of the ego's state and action
  only: road and target, the value of the game without opponent, pretrained first) and an
  *interaction* critic, per mode ``r_k = MLP_h([e_k, p])`` with context [x, u_ego, u_opp]::

      Q = Q_s - softplus(max_{k pooled} r_k)

  In the library's sign convention (values >= 0 safe, the ego maximises) the opponent can only
  lower the value: ``Q <= Q_s`` (the paper, whose Q is a cost, adds the softplus and gets
  ``Q >= Q_s``: the ego loses on the road boundary whatever the opponent does).
  ``TwinModeCritic`` holds two independently initialised critics (``(2, B)`` as
  ``networks.TwinCritic``).

The ISAACS trainer runs these networks as its ``"mode"`` family (``families.py``); a trained
checkpoint loads into ``mode_game.ModeGame`` (``checkpoint.load_mode_game``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from games.modes import ModeLayout

from .networks import GaussianActor, Normalizer, _mlp

__all__ = ["ModeInputs", "ModeEncoder", "ModeEgoActor", "ModeAdversary", "ModeCritic",
           "TwinModeCritic", "admissible_bounds", "POINT_WIDTH"]

_LOG_EPS = 1e-6
_ATANH_CLIP = 1.0 - 1e-6
_INSIDE_TOL = 1e-5  # |u| <= 1 + this counts as inside a box (float32 rounding at its faces)
POINT_WIDTH = 1e-6  # a set no wider than this in a dimension is a point there (module docstring)


def admissible_bounds(space, physical: np.ndarray, belief: np.ndarray
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """``ModeAdversary``'s ``admissible`` input: ``space.admissible_box(physical, belief)`` as
    float32 tensors ``(B, m)`` each (``space``: the scenario's ``HypothesisSpace``)."""
    if getattr(space, "admissible", None) is None:
        raise ValueError("space: expected a HypothesisSpace with an admissible set, got one "
                         "without (build the ModeAdversary with admissible=False instead)")
    lo, hi = space.admissible_box(np.asarray(physical, float), np.asarray(belief, float))
    return (torch.from_numpy(np.array(lo, dtype=np.float32)),
            torch.from_numpy(np.array(hi, dtype=np.float32)))


def pooling_mask(plausible: torch.Tensor) -> torch.Tensor:
    """The modes pooled over ``(B, K)``: the plausible ones, every mode where none is."""
    return plausible | ~plausible.any(dim=-1, keepdim=True)


class ModeInputs(nn.Module):
    """Splits ``z (B, n + belief_dim)`` into the normalised state ``(B, n)``, the mode features
    ``(B, K, 1 + m_o)`` (weight, nominal action scaled by the opponent box's half range), the
    nominal actions ``(B, K, m_o)`` and the plausibility mask ``(B, K)``."""

    def __init__(self, layout: ModeLayout, normalizer: Normalizer, opponent_box,
                 threshold: float):
        super().__init__()
        self.layout = layout
        self.norm = normalizer
        lo, hi = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in opponent_box)
        self.register_buffer("opp_mid", 0.5 * (lo + hi))
        self.register_buffer("opp_half", 0.5 * (hi - lo))
        self.threshold = float(threshold)

    def forward(self, z: torch.Tensor):
        lay = self.layout
        n = lay.state_dim
        x, b = z[..., :n], z[..., n:]
        w = b[..., lay.weights]
        nominal = b[..., lay.nominal].reshape(*b.shape[:-1], lay.num_modes, lay.action_dim)
        modes = torch.cat([w.unsqueeze(-1), (nominal - self.opp_mid) / self.opp_half], dim=-1)
        return self.norm(x), modes, nominal, w >= self.threshold - 1e-9


class ModeEncoder(nn.Module):
    """Per-mode features and their masked max pooling (module docstring)."""

    def __init__(self, context_dim: int, mode_dim: int, hidden: int, layers: int = 2):
        super().__init__()
        self.state = _mlp([context_dim] + [hidden] * layers)
        self.mode = _mlp([mode_dim] + [hidden] * layers)
        self.joint = _mlp([2 * hidden] + [hidden] * layers)
        self.hidden = hidden

    def forward(self, context: torch.Tensor, modes: torch.Tensor, plausible: torch.Tensor):
        s = torch.relu(self.state(context))
        m = torch.relu(self.mode(modes))
        e = torch.relu(self.joint(torch.cat([s.unsqueeze(-2).expand_as(m), m], dim=-1)))
        pooled = e.masked_fill(~pooling_mask(plausible).unsqueeze(-1), -math.inf).amax(dim=-2)
        return e, pooled


def _scaled(action: torch.Tensor, box: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    mid, half = box
    return (action - mid) / half


class _ModeNetwork(nn.Module):
    """Inputs + encoder for a context of the state and ``action_dims`` actions."""

    def __init__(self, layout: ModeLayout, normalizer: Normalizer, opponent_box,
                 threshold: float, action_boxes: tuple, hidden: int):
        super().__init__()
        self.inputs = ModeInputs(layout, normalizer, opponent_box, threshold)
        self._boxes = []
        for i, (lo, hi) in enumerate(action_boxes):
            lo, hi = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in (lo, hi))
            self.register_buffer(f"act_mid_{i}", 0.5 * (lo + hi))
            self.register_buffer(f"act_half_{i}", 0.5 * (hi - lo))
            self._boxes.append(i)
        width = layout.state_dim + sum(int(np.size(lo)) for lo, _ in action_boxes)
        self.encoder = ModeEncoder(width, 1 + layout.action_dim, hidden)

    def encode(self, z: torch.Tensor, *actions: torch.Tensor):
        x, modes, nominal, plausible = self.inputs(z)
        scaled = [_scaled(a, (getattr(self, f"act_mid_{i}"), getattr(self, f"act_half_{i}")))
                  for i, a in zip(self._boxes, actions, strict=True)]
        e, pooled = self.encoder(torch.cat([x, *scaled], dim=-1), modes, plausible)
        return e, pooled, nominal, plausible


class ModeEgoActor(_ModeNetwork):
    """The ego's policy over the mode set (module docstring)."""

    def __init__(self, layout: ModeLayout, normalizer: Normalizer, ego_box, opponent_box,
                 threshold: float, hidden: int = 128, head: tuple[int, ...] = (128,)):
        super().__init__(layout, normalizer, opponent_box, threshold, (), hidden)
        identity = Normalizer(np.zeros(hidden, np.float32), np.ones(hidden, np.float32))
        self.head = GaussianActor(hidden, ego_box[0], ego_box[1], head, identity)
        self.action_dim = self.head.action_dim

    def deterministic(self, z: torch.Tensor) -> torch.Tensor:
        return self.head.deterministic(self.encode(z)[1])

    def sample(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head.sample(self.encode(z)[1])


class ModeAdversary(_ModeNetwork):
    """The opponent's mixture policy inside the inferred bound (module docstring).

    ``admissible``: whether the game has an admissible set (``HypothesisSpace.admissible``, e.g.
    ``intersection-neural``'s lane discipline). If True, every method takes ``admissible=(lower,
    upper)`` ``(B, m)`` (``admissible_bounds``) and refuses to run without it; if False, it
    refuses one (the mode boxes inside the physical box are then the whole bound)."""

    def __init__(self, layout: ModeLayout, normalizer: Normalizer, ego_box, opponent_box,
                 threshold: float, half_width, hidden: int = 128, head: tuple[int, ...] = (128,),
                 log_std_bounds=(-10.0, 1.0), admissible: bool = False):
        if not isinstance(admissible, bool):
            raise TypeError(f"admissible: expected a bool, got {type(admissible).__name__}")
        boxes = (ego_box, opponent_box, opponent_box) if admissible else (ego_box,)
        super().__init__(layout, normalizer, opponent_box, threshold, boxes, hidden)
        self.admissible = admissible
        m = layout.action_dim
        self.head = _mlp([2 * hidden, *head, 1 + 2 * m])
        lo, hi = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in opponent_box)
        self.register_buffer("box_lower", lo)
        self.register_buffer("box_upper", hi)
        self.register_buffer("half_width", torch.as_tensor(np.asarray(half_width),
                                                           dtype=torch.float32))
        self.log_std_bounds = tuple(float(v) for v in log_std_bounds)

    def _admissible_box(self, z: torch.Tensor, admissible):
        """The validated ``(lower, upper)`` ``(B, m)``, or None on a game without one."""
        if not self.admissible:
            if admissible is not None:
                raise ValueError("admissible: this ModeAdversary was built for a game without an "
                                 "admissible set (admissible=False), got bounds")
            return None
        if admissible is None:
            raise ValueError("admissible: expected (lower, upper) of the game's admissible set "
                             "(admissible_bounds(space, physical, belief)), got None")
        if not (isinstance(admissible, tuple | list) and len(admissible) == 2):
            raise TypeError(f"admissible: expected a (lower, upper) pair of tensors, got "
                            f"{type(admissible).__name__}")
        want = (*z.shape[:-1], self.inputs.layout.action_dim)
        out = []
        for name, v in zip(("lower", "upper"), admissible, strict=True):
            v = torch.as_tensor(v, dtype=torch.float32)
            if tuple(v.shape) != want:
                raise ValueError(f"admissible {name}: expected shape {want}, got "
                                 f"{tuple(v.shape)}")
            if not torch.all(torch.isfinite(v)):
                raise ValueError(f"admissible {name}: expected finite values, got NaN or inf")
            out.append(v)
        return out[0], out[1]

    def components(self, z: torch.Tensor, u_ego: torch.Tensor, admissible=None):
        """``(log pi (B, K), mu (B, K, m), log_sigma (B, K, m), lower / upper (B, K, m))``: the
        mixture's components and their sets (module docstring); components outside the
        mixture have ``log pi = -inf``."""
        adm = self._admissible_box(z, admissible)
        if adm is None:
            e, pooled, nominal, plausible = self.encode(z, u_ego)
            fallback_lo, fallback_hi = self.box_lower, self.box_upper
            lower = torch.maximum(nominal - self.half_width, self.box_lower)
            upper = torch.minimum(nominal + self.half_width, self.box_upper)
        else:
            e, pooled, nominal, plausible = self.encode(z, u_ego, *adm)
            a_lo = torch.maximum(adm[0], self.box_lower)
            a_hi = torch.minimum(adm[1], self.box_upper)
            a_empty = torch.any(a_lo > a_hi, dim=-1, keepdim=True)  # then the physical box
            fallback_lo = torch.where(a_empty, self.box_lower, a_lo).unsqueeze(-2)
            fallback_hi = torch.where(a_empty, self.box_upper, a_hi).unsqueeze(-2)
            lower = torch.maximum(nominal - self.half_width, a_lo.unsqueeze(-2))
            upper = torch.minimum(nominal + self.half_width, a_hi.unsqueeze(-2))
        out = self.head(torch.cat([e, pooled.unsqueeze(-2).expand_as(e)], dim=-1))
        m = nominal.shape[-1]
        mu, log_std = out[..., 1:1 + m], out[..., 1 + m:].clamp(*self.log_std_bounds)
        active = plausible & torch.all(lower <= upper, dim=-1)
        relaxed = ~active.any(dim=-1, keepdim=True)  # (B, 1): no mode set meets the bound
        members = torch.where(relaxed, pooling_mask(plausible), active)
        lower = torch.where(relaxed.unsqueeze(-1), fallback_lo.expand_as(lower), lower)
        upper = torch.where(relaxed.unsqueeze(-1), fallback_hi.expand_as(upper), upper)
        logits = out[..., 0].masked_fill(~members, -math.inf)
        return torch.log_softmax(logits, dim=-1), mu, log_std, lower, upper

    def deterministic(self, z: torch.Tensor, u_ego: torch.Tensor, admissible=None
                      ) -> torch.Tensor:
        log_pi, mu, _, lower, upper = self.components(z, u_ego, admissible)
        k = log_pi.argmax(dim=-1)[..., None, None].expand(*mu.shape[:-2], 1, mu.shape[-1])
        pick = [t.gather(-2, k).squeeze(-2) for t in (mu, lower, upper)]
        return pick[1] + 0.5 * (pick[2] - pick[1]) * (torch.tanh(pick[0]) + 1.0)

    def sample(self, z: torch.Tensor, u_ego: torch.Tensor, admissible=None,
               generator: torch.Generator | None = None):
        """A sample ``(B, m)`` (a component drawn by its weight, then its squashed Gaussian,
        reparameterised within the component) and its mixture log-probability ``(B,)``."""
        log_pi, mu, log_std, lower, upper = self.components(z, u_ego, admissible)
        u01 = torch.rand(log_pi.shape, generator=generator).clamp_min(1e-12)
        gumbel = -torch.log(-torch.log(u01))
        k = (log_pi + gumbel).argmax(dim=-1)[..., None, None].expand(
            *mu.shape[:-2], 1, mu.shape[-1])
        m_k, s_k, lo_k, hi_k = (t.gather(-2, k).squeeze(-2) for t in (mu, log_std, lower,
                                                                      upper))
        noise = torch.randn(m_k.shape, generator=generator)
        action = lo_k + 0.5 * (hi_k - lo_k) * (torch.tanh(m_k + s_k.exp() * noise) + 1.0)
        return action, self.log_prob_of(action, log_pi, mu, log_std, lower, upper)

    def log_prob(self, z: torch.Tensor, u_ego: torch.Tensor, action: torch.Tensor,
                 admissible=None):
        """The mixture log-density ``(B,)`` of ``action (B, m)`` (-inf outside the bound)."""
        return self.log_prob_of(action, *self.components(z, u_ego, admissible))

    @staticmethod
    def log_prob_of(action, log_pi, mu, log_std, lower, upper) -> torch.Tensor:
        """Mixture log-density of ``action (B, m)`` given ``components`` (module docstring:
        a dimension in which a component's set is a point counts with the factor 1)."""
        half = 0.5 * (upper - lower)
        point = half <= 0.5 * POINT_WIDTH
        safe_half = torch.where(point, torch.ones_like(half), half)
        offset = action.unsqueeze(-2) - lower - half
        u = torch.where(point, torch.zeros_like(half), offset / safe_half)  # (-1, 1) inside k
        inside = torch.all(torch.where(point, offset.abs() <= POINT_WIDTH,
                                       u.abs() <= 1.0 + _INSIDE_TOL), dim=-1)
        u = u.clamp(-_ATANH_CLIP, _ATANH_CLIP)
        pre = torch.atanh(u)
        gauss = -0.5 * ((pre - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        per_dim = gauss - torch.log(safe_half * (1.0 - u * u) + _LOG_EPS)
        density = torch.where(point, torch.zeros_like(per_dim), per_dim).sum(-1)
        terms = torch.where(inside & torch.isfinite(log_pi), log_pi + density,
                            torch.full_like(density, -math.inf))
        return torch.logsumexp(terms, dim=-1)


class ModeCritic(_ModeNetwork):
    """Static plus interaction critic (module docstring)."""

    def __init__(self, layout: ModeLayout, normalizer: Normalizer, ego_box, opponent_box,
                 threshold: float, ego_state_dim: int, hidden: int = 128,
                 head: tuple[int, ...] = (128,), static_hidden: tuple[int, ...] = (128, 128)):
        super().__init__(layout, normalizer, opponent_box, threshold, (ego_box, opponent_box),
                         hidden)
        m_e = int(np.size(ego_box[0]))
        self.ego_state_dim = int(ego_state_dim)
        self.static_net = _mlp([self.ego_state_dim + m_e, *static_hidden, 1])
        self.head = _mlp([2 * hidden, *head, 1])

    def static(self, z: torch.Tensor, u_ego: torch.Tensor) -> torch.Tensor:
        """``Q_s (B,)``: the ego's state and action only (road and target)."""
        x = self.inputs.norm(z[..., :self.inputs.layout.state_dim])[..., :self.ego_state_dim]
        scaled = _scaled(u_ego, (self.act_mid_0, self.act_half_0))
        return self.static_net(torch.cat([x, scaled], dim=-1)).squeeze(-1)

    def residuals(self, z, u_ego, u_opponent) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-mode residuals ``r (B, K)`` and the plausibility mask ``(B, K)``."""
        e, pooled, _, plausible = self.encode(z, u_ego, u_opponent)
        r = self.head(torch.cat([e, pooled.unsqueeze(-2).expand_as(e)], dim=-1)).squeeze(-1)
        return r, plausible

    def forward(self, z, u_ego, u_opponent) -> torch.Tensor:
        """``Q (B,) = Q_s - softplus(max over plausible modes of r_k)``."""
        r, plausible = self.residuals(z, u_ego, u_opponent)
        worst = r.masked_fill(~pooling_mask(plausible), -math.inf).amax(dim=-1)
        return self.static(z, u_ego) - nn.functional.softplus(worst)


class TwinModeCritic(nn.Module):
    """Two independently initialised ``ModeCritic`` s; ``forward`` gives ``(2, B)``."""

    def __init__(self, *args, **kwargs):
        super().__init__()
        self.twins = nn.ModuleList([ModeCritic(*args, **kwargs) for _ in range(2)])

    def forward(self, z, u_ego, u_opponent) -> torch.Tensor:
        return torch.stack([q(z, u_ego, u_opponent) for q in self.twins])

"""Networks of the ISAACS trainer (torch) and their numpy inference twins.

Shapes: observations ``obs (B, d)``, actions ``(B, m)``; the critic input is
``[obs, u_ego, u_opponent]`` of width ``d + m_e + m_o``.

* ``GaussianActor``: ``h = MLP(normalise(obs))`` (ReLU), ``[mu, log_sigma] = h``;
  ``log_sigma`` is clamped, ``a = tanh(mu + sigma eps)`` is mapped affinely onto the action box
  ``[lower, upper]``; ``log pi(a)`` includes the tanh and scale Jacobians. The deterministic action
  (deployment, evaluation) is ``lower + (tanh(mu) + 1) (upper - lower) / 2``.
* ``TwinCritic``: two MLPs ``Q_1, Q_2`` evaluated with one batched matmul per layer (weights
  ``(2, in, out)``), each twin initialised **independently** (the authors' twins were deep copies
  that stayed bit-identical). The observation part of the input is normalised; the actions are
  scaled to [-1, 1] by their boxes.
* ``Normalizer``: ``(obs - centre) / scale`` with fixed buffers (estimated once from the training
  start distribution, stored with the checkpoint); the authors fed raw metres (up to ~120).

``numpy_actor`` / ``numpy_critic`` export the weights to numpy (float32 by default, float64 on
request; inputs and outputs are float64); ``NumpyActor`` and
``NumpyCritic`` evaluate them without torch (batch 1 is 3-4x faster than torch eager), and
``NumpyCritic.q_and_input_gradient`` back-propagates by hand through the ReLUs.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["Normalizer", "GaussianActor", "TwinCritic", "NumpyActor", "NumpyCritic",
           "numpy_actor", "numpy_critic"]

_LOG_EPS = 1e-6


class Normalizer(nn.Module):
    def __init__(self, centre: np.ndarray, scale: np.ndarray):
        super().__init__()
        self.register_buffer("centre", torch.as_tensor(np.asarray(centre), dtype=torch.float32))
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale), dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.centre) / self.scale


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """Tanh-squashed Gaussian policy on a box (see the module docstring)."""

    def __init__(self, obs_dim: int, lower, upper, hidden: tuple[int, ...],
                 normalizer: Normalizer, log_std_bounds=(-10.0, 1.0)):
        super().__init__()
        lower = torch.as_tensor(np.asarray(lower), dtype=torch.float32)
        upper = torch.as_tensor(np.asarray(upper), dtype=torch.float32)
        self.action_dim = int(lower.numel())
        self.norm = normalizer
        self.trunk = _mlp([obs_dim, *hidden, 2 * self.action_dim])
        self.register_buffer("half_range", 0.5 * (upper - lower))
        self.register_buffer("mid", 0.5 * (upper + lower))
        self.log_std_bounds = tuple(float(v) for v in log_std_bounds)

    def _head(self, obs: torch.Tensor):
        out = self.trunk(self.norm(obs))
        mu, log_std = out[..., :self.action_dim], out[..., self.action_dim:]
        return mu, log_std.clamp(*self.log_std_bounds)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        mu, _ = self._head(obs)
        return self.mid + self.half_range * torch.tanh(mu)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample ``(B, m)`` and its log-probability ``(B,)``."""
        mu, log_std = self._head(obs)
        std = log_std.exp()
        pre = mu + std * torch.randn_like(mu)
        squashed = torch.tanh(pre)
        gauss = -0.5 * ((pre - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = gauss - torch.log(self.half_range * (1 - squashed.pow(2)) + _LOG_EPS)
        return self.mid + self.half_range * squashed, log_prob.sum(-1)


class TwinCritic(nn.Module):
    """Two independently initialised MLP critics evaluated together (see the module docstring)."""

    def __init__(self, obs_dim: int, ego_box, opponent_box, hidden: tuple[int, ...],
                 normalizer: Normalizer, generator: torch.Generator | None = None):
        super().__init__()
        self.norm = normalizer
        e_lo, e_hi = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in ego_box)
        o_lo, o_hi = (torch.as_tensor(np.asarray(v), dtype=torch.float32) for v in opponent_box)
        self.register_buffer("act_mid", torch.cat([0.5 * (e_lo + e_hi), 0.5 * (o_lo + o_hi)]))
        self.register_buffer("act_half", torch.cat([0.5 * (e_hi - e_lo), 0.5 * (o_hi - o_lo)]))
        sizes = [obs_dim + int(e_lo.numel()) + int(o_lo.numel()), *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default init, drawn per twin
            w = (torch.rand(2, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(2, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def inputs(self, obs, u_ego, u_opponent) -> torch.Tensor:
        actions = (torch.cat([u_ego, u_opponent], dim=-1) - self.act_mid) / self.act_half
        return torch.cat([self.norm(obs), actions], dim=-1)

    def forward(self, obs, u_ego, u_opponent) -> torch.Tensor:
        """``(2, B)``: Q_1 and Q_2."""
        h = self.inputs(obs, u_ego, u_opponent).unsqueeze(0).expand(2, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)


# --- numpy inference ---------------------------------------------------------------------------

def _relu_layers(h: np.ndarray, layers) -> np.ndarray:
    """``h @ w + b`` through ``layers`` with ReLU between them (not after the last)."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        h = h @ w
        h += b
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h


def _folded_layers(first_w, first_b, weights, biases) -> tuple:
    """The float32 layers of a batch-1 path: a folded first layer, then the others cast."""
    return ((first_w.astype(np.float32), first_b.astype(np.float32)),) + tuple(
        (w.astype(np.float32), b.astype(np.float32))
        for w, b in zip(weights[1:], biases[1:], strict=True))


def _np(t: torch.Tensor, dtype=np.float64) -> np.ndarray:
    return t.detach().cpu().numpy().astype(dtype)


@dataclass(frozen=True)
class NumpyActor:
    """Deterministic actor in numpy float64 (weights ``(in, out)``)."""

    centre: np.ndarray
    scale: np.ndarray
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    mid: np.ndarray
    half_range: np.ndarray

    @functools.cached_property
    def folded_layers(self) -> tuple:
        """The batch-1 layers: the input normalisation folded into the first layer, float32."""
        w0 = self.weights[0].astype(np.float64)
        return _folded_layers(w0 / self.scale[:, None],
                              self.biases[0] - (self.centre / self.scale) @ w0,
                              self.weights, self.biases)

    def mean_layers(self) -> list:
        """``folded_layers`` with the output layer cut to the mean (the deterministic action
        needs ``mu`` only, not ``log sigma``)."""
        layers = list(self.folded_layers)
        w, b = layers[-1]
        m = self.mid.size
        layers[-1] = (w[:, :m], b[:m])
        return layers

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = ((obs - self.centre) / self.scale).astype(self.weights[0].dtype)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        m = self.mid.size
        return self.mid + self.half_range * np.tanh(h[..., :m].astype(np.float64))

    def single(self, obs: np.ndarray) -> np.ndarray:
        """``self(obs[None])[0]`` for one observation ``(n,)``, without the batch overhead
        (normalisation folded into the first layer; equal to float32 rounding)."""
        h = _relu_layers(np.asarray(obs, dtype=np.float32), self.folded_layers)
        m = self.mid.size
        return self.mid + self.half_range * np.tanh(h[:m].astype(np.float64))


@dataclass(frozen=True)
class NumpyCritic:
    """Twin critic in numpy float64; ``q`` returns the twins' minimum (pessimistic for the ego)."""

    centre: np.ndarray
    scale: np.ndarray
    act_mid: np.ndarray
    act_half: np.ndarray
    weights: tuple[np.ndarray, ...]  # (2, in, out)
    biases: tuple[np.ndarray, ...]  # (2, 1, out)

    def _input(self, obs, u_ego, u_opponent):
        actions = (np.concatenate([u_ego, u_opponent], axis=-1) - self.act_mid) / self.act_half
        x = np.concatenate([(obs - self.centre) / self.scale, actions], axis=-1)
        return x.astype(self.weights[0].dtype)

    def twins(self, obs, u_ego, u_opponent) -> np.ndarray:
        """``(2, B)``."""
        h = self._input(obs, u_ego, u_opponent)[None]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h[..., 0].astype(np.float64)

    @functools.cached_property
    def folded_layers(self) -> tuple:
        """The batch-1 layers of both twins, ``(2, in, out)``: both normalisations folded into
        the first layer, float32."""
        w0 = self.weights[0].astype(np.float64)  # (2, d + m, out)
        scale_in = np.concatenate([self.scale, self.act_half])
        shift_in = np.concatenate([self.centre / self.scale, self.act_mid / self.act_half])
        first_b = self.biases[0][:, 0, :] - np.einsum("i,kio->ko", shift_in, w0)
        return _folded_layers(w0 / scale_in[None, :, None], first_b[:, None, :], self.weights,
                              self.biases)

    def q(self, obs, u_ego, u_opponent) -> np.ndarray:
        return self.twins(obs, u_ego, u_opponent).min(axis=0)

    def q_single(self, obs: np.ndarray, u_ego: np.ndarray, u_opponent: np.ndarray) -> float:
        """``q(obs[None], u_ego[None], u_opponent[None])[0]`` for one input, without the batch
        overhead (equal to float32 rounding)."""
        x = np.concatenate([obs, u_ego, u_opponent]).astype(np.float32)
        # (1, 1, in) against (2, in, out): both twins in one call per layer
        h = _relu_layers(x[None, None, :], self.folded_layers)
        return float(min(h[0, 0, 0], h[1, 0, 0]))

    def q_and_input_gradient(self, obs, u_ego, u_opponent):
        """``min(Q_1, Q_2)`` ``(B,)`` and its gradient with respect to ``u_ego`` ``(B, m_e)``
        (of the smaller twin), by hand-written back-propagation through the ReLUs."""
        x = self._input(obs, u_ego, u_opponent)[None]
        h, masks = x, []
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                mask = h > 0
                masks.append(mask)
                h = h * mask
        q2 = h[..., 0].astype(np.float64)  # (2, B)
        grad = np.broadcast_to(self.weights[-1][:, :, 0][:, None, :],
                               masks[-1].shape if masks else (2, 1, 1))
        for i in range(last - 1, -1, -1):
            grad = grad * masks[i]
            grad = grad @ np.swapaxes(self.weights[i], 1, 2)
        which = np.argmin(q2, axis=0)
        rows = np.arange(q2.shape[1])
        d_obs = obs.shape[-1]
        m_e = u_ego.shape[-1]
        g_in = grad[which, rows]  # (B, in)
        g_u = g_in[:, d_obs:d_obs + m_e].astype(np.float64) / self.act_half[:m_e]
        return q2[which, rows], g_u


def numpy_actor(actor: GaussianActor, dtype=np.float32) -> NumpyActor:
    """Weights in ``dtype`` (float32: faster, ~1e-7 relative error); float64 in and out."""
    linears = [m for m in actor.trunk if isinstance(m, nn.Linear)]
    return NumpyActor(centre=_np(actor.norm.centre), scale=_np(actor.norm.scale),
                      weights=tuple(_np(m.weight, dtype).T.copy() for m in linears),
                      biases=tuple(_np(m.bias, dtype) for m in linears),
                      mid=_np(actor.mid), half_range=_np(actor.half_range))


def numpy_critic(critic: TwinCritic, dtype=np.float32) -> NumpyCritic:
    """Weights in ``dtype`` (see ``numpy_actor``)."""
    return NumpyCritic(centre=_np(critic.norm.centre), scale=_np(critic.norm.scale),
                       act_mid=_np(critic.act_mid), act_half=_np(critic.act_half),
                       weights=tuple(_np(w, dtype) for w in critic.weights),
                       biases=tuple(_np(b, dtype) for b in critic.biases))

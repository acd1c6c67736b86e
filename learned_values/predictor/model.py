"""The neural trajectory predictor: a small multi-modal MLP, its loss, mode selection (NMS).

Shapes: N samples, H = 11 history frames of the 8-D physical state, M raw modes, K kept modes,
J knots (every ``knot_every`` = 5 steps: 0.5 s, 1.0 s, ..., 8.0 s, J = 16), T = 80 steps.

Network (``PredictorNet``): the history, both cars, as ``(x / 20, y / 20, v / 10, cos psi,
sin psi)`` per frame (110 numbers), through an MLP (3 x 256, ReLU) to, per raw mode, J knots of
(mean offset from the opponent's current position in units of 10 m, log standard deviation in
m) per axis, and a logit. A mixture of M = 16 diagonal Gaussians per knot.

Why knots: the opponent's path at 10 Hz is smooth on 0.5 s; 16 knots instead of 80 steps make the
output layer 5 times smaller (the checkpoint about 1.5 MB instead of 5 MB). The 80-step means are
the knots linearly interpolated, the current position being knot 0 (``interpolation_matrix``);
the metrics are computed on the interpolated 80 steps, so the interpolation error (at most about
0.3 m on the tightest arc) counts against the predictor.

Loss (winner takes all, as MTR): the winner is the raw mode whose knot means are closest to the
ground truth on average; the loss is the winner's Gaussian negative log-likelihood (mean over
knots and axes) plus the cross-entropy of the logits with the winner as the label.

Mode selection (``select_modes``, numpy, as MTR's NMS): modes sorted by probability; K times, the
most probable mode left is kept and every remaining mode whose end point lies within
``nms_distance`` = 2.5 m of the kept one's is suppressed and its probability added to the kept
mode (so a manoeuvre's weight is not spread over near-duplicates). If fewer than K modes
survive, the most probable suppressed ones fill the remaining slots with weight 0. The weights
are renormalised to sum to 1; modes below 0.05 are then masked by the scenario's threshold.

Why K = 6 kept of M = 16 raw: the generator has five manoeuvres, of which ``yield`` and ``stop``
(and ``left`` with and without waiting) share a path and differ in timing, so the future has up to
about five distinct modes; K = 6 is also the number of modes WOMD (MTR) evaluates. Sixteen raw
modes give the winner-takes-all training spare heads for speed variants within a manoeuvre.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["ModelConfig", "PredictorNet", "NumpyPredictorNet", "features", "wta_loss",
           "select_modes", "interpolation_matrix", "POSITION_SCALE", "OFFSET_SCALE"]

POSITION_SCALE = 20.0
SPEED_SCALE = 10.0
OFFSET_SCALE = 10.0
LOG_STD_BOUNDS = (-3.0, 3.0)


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Architecture (module docstring)."""

    history: int = 11
    horizon: int = 80
    knot_every: int = 5
    raw_modes: int = 16
    num_modes: int = 6
    hidden: tuple[int, ...] = (256, 256, 256)
    nms_distance: float = 2.5

    def __post_init__(self):
        if self.horizon % self.knot_every:
            raise ValueError(f"horizon: expected a multiple of knot_every {self.knot_every}, got "
                             f"{self.horizon}")
        if not 1 <= self.num_modes <= self.raw_modes:
            raise ValueError(f"num_modes: expected in [1, raw_modes = {self.raw_modes}], got "
                             f"{self.num_modes}")
        if self.history < 2 or not self.hidden or self.nms_distance < 0:
            raise ValueError(f"expected history >= 2, hidden layers and nms_distance >= 0, got "
                             f"{self.history}, {self.hidden}, {self.nms_distance}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    @property
    def knots(self) -> int:
        return self.horizon // self.knot_every

    @property
    def input_dim(self) -> int:
        return self.history * 10

    def to_dict(self) -> dict:
        out = asdict(self)
        out["hidden"] = list(self.hidden)
        return out


def features(frames: np.ndarray) -> np.ndarray:
    """``frames (N, H, 8)`` -> network input ``(N, H * 10)`` (float32)."""
    parts = []
    for o in (0, 4):
        parts += [frames[..., o] / POSITION_SCALE, frames[..., o + 1] / POSITION_SCALE,
                  frames[..., o + 2] / SPEED_SCALE, np.cos(frames[..., o + 3]),
                  np.sin(frames[..., o + 3])]
    return np.stack(parts, axis=-1).reshape(frames.shape[0], -1).astype(np.float32)


def interpolation_matrix(cfg: ModelConfig) -> np.ndarray:
    """``(T, J + 1)``: the T step means from knot 0 (the current position) and the J knots."""
    w = np.zeros((cfg.horizon, cfg.knots + 1))
    for step in range(1, cfg.horizon + 1):
        lo, frac = divmod(step, cfg.knot_every)
        w[step - 1, lo] = 1.0 - frac / cfg.knot_every
        if frac:
            w[step - 1, lo + 1] = frac / cfg.knot_every
    return w


class PredictorNet(nn.Module):
    """The MLP (module docstring); ``forward(x) -> (offsets (N, M, J, 2) in m, log_std (N, M,
    J, 2), logits (N, M))``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        layers, width = [], cfg.input_dim
        for h in cfg.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, cfg.raw_modes * (cfg.knots * 4 + 1))

    def forward(self, x: torch.Tensor):
        cfg = self.cfg
        out = self.head(self.body(x))
        logits = out[:, :cfg.raw_modes]
        rest = out[:, cfg.raw_modes:].reshape(-1, cfg.raw_modes, cfg.knots, 4)
        offsets = OFFSET_SCALE * rest[..., 0:2]
        log_std = rest[..., 2:4].clamp(*LOG_STD_BOUNDS)
        return offsets, log_std, logits


def wta_loss(offsets, log_std, logits, target_offsets):
    """Winner-takes-all loss (module docstring); ``target_offsets (N, J, 2)``. Returns the
    loss and the winner's mean knot error (m, detached)."""
    err = torch.linalg.vector_norm(offsets - target_offsets[:, None], dim=-1).mean(dim=-1)
    winner = err.argmin(dim=-1)
    rows = torch.arange(offsets.shape[0])
    mu, ls = offsets[rows, winner], log_std[rows, winner]
    nll = (0.5 * ((target_offsets - mu) * torch.exp(-ls)) ** 2 + ls).mean()
    ce = nn.functional.cross_entropy(logits, winner)
    return nll + ce, err[rows, winner].detach().mean()


class NumpyPredictorNet:
    """The same forward pass in numpy (float32), for batch-1 inference without torch's
    per-call overhead; equal to ``PredictorNet`` to float rounding (tested)."""

    def __init__(self, net: PredictorNet):
        self.cfg = net.cfg
        linears = [m for m in net.body if isinstance(m, nn.Linear)] + [net.head]
        self.weights = [m.weight.detach().numpy().T.copy() for m in linears]
        self.biases = [m.bias.detach().numpy().copy() for m in linears]

    def __call__(self, x: np.ndarray):
        cfg = self.cfg
        h = x
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = np.maximum(h @ w + b, 0.0)
        out = h @ self.weights[-1] + self.biases[-1]
        logits = out[:, :cfg.raw_modes]
        rest = out[:, cfg.raw_modes:].reshape(-1, cfg.raw_modes, cfg.knots, 4)
        return OFFSET_SCALE * rest[..., 0:2], np.clip(rest[..., 2:4], *LOG_STD_BOUNDS), logits


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def select_modes(paths: np.ndarray, logits: np.ndarray, num_modes: int, distance: float):
    """NMS (module docstring): ``paths (N, M, T, 2)``, ``logits (N, M)`` -> kept paths
    ``(N, K, T, 2)``, weights ``(N, K)`` (sum 1, kept order: by probability), indices ``(N, K)``."""
    n, m = logits.shape
    prob = _softmax(logits.astype(np.float64))
    end = paths[:, :, -1, :]
    near = np.linalg.norm(end[:, :, None] - end[:, None, :], axis=-1) <= distance  # (N, M, M)
    alive = np.ones((n, m), dtype=bool)
    rows = np.arange(n)
    index = np.zeros((n, num_modes), dtype=np.int64)
    weight = np.zeros((n, num_modes))
    picked = np.zeros((n, m), dtype=bool)
    for k in range(num_modes):
        any_alive = alive.any(axis=1)
        score = np.where(alive, prob, -1.0)
        fill = np.where(picked, -np.inf, prob)  # nothing alive: the most probable unpicked one
        choice = np.where(any_alive, score.argmax(axis=1), fill.argmax(axis=1))
        absorbed = near[rows, choice] & alive
        absorbed[rows, choice] |= alive[rows, choice]
        weight[:, k] = np.where(any_alive, np.sum(np.where(absorbed, prob, 0.0), axis=1), 0.0)
        alive &= ~absorbed
        picked[rows, choice] = True
        index[:, k] = choice
    weight /= weight.sum(axis=1, keepdims=True)
    kept = np.take_along_axis(paths, index[:, :, None, None], axis=1)
    return kept, weight, index

"""Displacement metrics of multi-modal predictions and the kinematic baselines.

For a sample with ground truth Y (T, 2) and modes P_k (T, 2), k = 1..K, with weights w_k::

    ADE_k = mean_t |P_k(t) - Y(t)|,   FDE_k = |P_k(T) - Y(T)|
    minADE = min_k ADE_k,  minFDE = min_k FDE_k,  miss = [minFDE > threshold]
    top-1 ADE / FDE: those of the most probable mode

averaged over samples (the miss rate is the fraction of misses). The threshold is 2 m at 8 s
(WOMD scales its thresholds with speed; one fixed threshold is simpler to read). The baselines
predict one path each (K = 1: min = top-1): constant velocity (``games.modes
.constant_velocity_path``) and constant turn rate and velocity (``constant_turn_rate_path``, the
yaw rate from the last two frames).
"""

from __future__ import annotations

import numpy as np

from games.modes import constant_turn_rate_path, constant_velocity_path

__all__ = ["MISS_THRESHOLD", "displacement_metrics", "baseline_paths", "baseline_metrics"]

MISS_THRESHOLD = 2.0


def displacement_metrics(paths: np.ndarray, weights: np.ndarray, truth: np.ndarray,
                         miss_threshold: float = MISS_THRESHOLD) -> dict:
    """``paths (N, K, T, 2)``, ``weights (N, K)``, ``truth (N, T, 2)`` -> the metrics above."""
    err = np.linalg.norm(paths - truth[:, None], axis=-1)  # (N, K, T)
    ade, fde = err.mean(axis=-1), err[..., -1]
    top = np.argmax(weights, axis=1)
    rows = np.arange(paths.shape[0])
    return {"minADE": float(ade.min(axis=1).mean()), "minFDE": float(fde.min(axis=1).mean()),
            "miss_rate": float(np.mean(fde.min(axis=1) > miss_threshold)),
            "top1_ADE": float(ade[rows, top].mean()), "top1_FDE": float(fde[rows, top].mean()),
            "samples": int(paths.shape[0])}


def baseline_paths(frames: np.ndarray, horizon: int, dt: float) -> dict:
    """``{"constant_velocity": (N, 1, T, 2), "constant_turn_rate": ...}`` from ``frames``."""
    return {"constant_velocity": constant_velocity_path(frames[:, -1, 4:8], horizon, dt)[:, None],
            "constant_turn_rate": constant_turn_rate_path(frames[:, -2, 4:8], frames[:, -1, 4:8],
                                                          horizon, dt)[:, None]}


def baseline_metrics(frames: np.ndarray, truth: np.ndarray, dt: float) -> dict:
    ones = np.ones((frames.shape[0], 1))
    return {name: displacement_metrics(p, ones, truth)
            for name, p in baseline_paths(frames, truth.shape[1], dt).items()}

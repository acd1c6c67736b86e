"""The trained predictor as learning dynamics: ``NeuralPredictor`` (a ``games.modes
.TrajectoryPredictor``) and ``load_updater`` (a ``games.modes.TrajectoryModeUpdater`` around it).

``NeuralPredictor.predict(frames)``: features -> the network (its numpy twin: at batch 1 it is
several times faster than torch's per-call overhead) -> knot offsets of the M raw modes ->
absolute positions -> the 80 steps by linear interpolation -> NMS to K modes with weights
(``model.select_modes``). The updater then turns each mode into its nominal action with the
proportional tracker, and the scenario's space makes the inferred bound (the union of the modes
with weight >= 0.05 of ``nominal +- (2 m/s^2, 0.1 rad)``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from games.modes import ProportionalTracker, TrajectoryModeUpdater
from games.scenarios.intersection import mode_layout, mode_space, vehicle

from .checkpoint import load_checkpoint
from .model import NumpyPredictorNet, PredictorNet, features, interpolation_matrix, select_modes

__all__ = ["NeuralPredictor", "load_updater", "bundled_path"]


def bundled_path() -> Path:
    from . import DEFAULT_CHECKPOINT

    return Path(__file__).resolve().parents[1] / "data" / "predictor" / DEFAULT_CHECKPOINT


class NeuralPredictor:
    """A trained ``PredictorNet`` as a ``TrajectoryPredictor`` (module docstring)."""

    def __init__(self, net: PredictorNet, metadata: dict | None = None):
        self.cfg = net.cfg
        self.num_modes = net.cfg.num_modes
        self.metadata = metadata or {}
        self._net = NumpyPredictorNet(net)
        self._interp = interpolation_matrix(net.cfg)[:, 1:]  # knot 0 (current) handled apart
        self._start_weight = interpolation_matrix(net.cfg)[:, 0]

    def raw(self, frames: np.ndarray):
        """All M raw modes: ``paths (N, M, T, 2)`` (absolute), ``logits (N, M)``."""
        offsets, _, logits = self._net(features(frames))
        offsets = offsets.astype(np.float64)
        steps = np.einsum("tj,nmjc->nmtc", self._interp, offsets)
        current = frames[:, None, None, -1, 4:6]
        return current + steps, logits.astype(np.float64)

    def predict(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        paths, logits = self.raw(np.asarray(frames, np.float64))
        kept, weights, _ = select_modes(paths, logits, self.cfg.num_modes, self.cfg.nms_distance)
        return kept, weights


def load_updater(path=None, *, tracker: ProportionalTracker | None = None
                 ) -> TrajectoryModeUpdater:
    """The predictor of ``path`` (default: the bundled one) as the scenario's updater."""
    net, meta = load_checkpoint(bundled_path() if path is None else path)
    k = net.cfg.num_modes
    car = vehicle()
    return TrajectoryModeUpdater(space=mode_space(k), layout=mode_layout(k), vehicle=car,
                                 predictor=NeuralPredictor(net, meta),
                                 tracker=tracker or ProportionalTracker(car))

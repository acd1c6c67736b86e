"""Predictor checkpoints: the network's tensors as safetensors plus checked metadata.

The safetensors header holds ``format`` (``FORMAT``) and ``metadata`` (JSON):

* what loading checks against the scenario (``expected_metadata``): ``scenario``
  (``"intersection-neural"``), ``state_names`` (the physical layout of the history frames),
  ``history`` (11 frames), ``horizon`` (80 steps), ``dt`` (0.1 s), ``num_modes`` (K);
* how it was made: ``model`` (``ModelConfig``), ``training`` (``TrainConfig`` less the two
  nested configs), ``generator`` (``GeneratorConfig``, its seed included), ``seed``, ``versions``
  (python, numpy, torch, safetensors, this library), ``metrics`` (validation and test, with the
  baselines), ``epochs``, ``wall_time_s``.

``load_checkpoint`` refuses a missing, truncated or corrupt file, another format, another
scenario or layout, with a ValueError that names the field, what was expected and what the file
has.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from games.scenarios.intersection import HISTORY_STEPS, NAME, vehicle

from ..safetensors_header import read_json_metadata, unreadable

__all__ = ["FORMAT", "expected_metadata", "save_checkpoint", "read_metadata", "load_checkpoint",
           "STATE_NAMES"]

FORMAT = "deception-shield/predictor-v1"
STATE_NAMES = tuple(f"ego_{n}" for n in vehicle().state_names) + tuple(
    f"opp_{n}" for n in vehicle().state_names)


def versions() -> dict:
    import safetensors
    import torch

    try:
        from importlib.metadata import version

        lib = version("deception-shield")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        lib = "unknown"
    return {"python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "safetensors": safetensors.__version__,
            "deception-shield": lib}


def expected_metadata(num_modes: int, horizon: int = 80) -> dict:
    return {"scenario": NAME, "state_names": list(STATE_NAMES), "history": HISTORY_STEPS,
            "horizon": int(horizon), "dt": float(vehicle().dt), "num_modes": int(num_modes)}


def save_checkpoint(path, net, metadata: dict) -> Path:
    """Write ``net``'s tensors and ``metadata`` (merged over ``expected_metadata``) atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    meta = expected_metadata(net.cfg.num_modes, net.cfg.horizon)
    meta.update(metadata)
    meta.setdefault("versions", versions())
    tensors = {k: v.detach().contiguous().clone() for k, v in net.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT, "metadata": json.dumps(meta)})
    tmp.replace(path)
    return path


def _unreadable(path, err) -> ValueError:
    return unreadable(path, FORMAT, "with dgshield train-predictor", err)


def read_metadata(path) -> dict:
    """The checkpoint's metadata (no tensor is loaded); a clear error for a missing, truncated,
    corrupt or foreign file."""
    return read_json_metadata(path, FORMAT, "with dgshield train-predictor")


def load_checkpoint(path, *, scenario: str = NAME):
    """``(PredictorNet in eval mode, metadata)``; checks the fields of ``expected_metadata``."""
    from safetensors.torch import load_file

    from .model import ModelConfig, PredictorNet

    meta = read_metadata(path)
    if meta.get("scenario") != scenario:
        raise ValueError(f"{path}: checkpoint field 'scenario' does not match: expected "
                         f"{scenario!r}, got {meta.get('scenario')!r}")
    try:
        cfg = ModelConfig(**{**meta["model"], "hidden": tuple(meta["model"]["hidden"])})
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: checkpoint field 'model': expected a ModelConfig, got "
                         f"{meta.get('model')!r} ({err})") from None
    for key, want in expected_metadata(cfg.num_modes, cfg.horizon).items():
        if meta.get(key) != want:
            raise ValueError(f"{path}: checkpoint field {key!r} does not match: expected "
                             f"{want!r}, got {meta.get(key)!r}")
    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001
        raise _unreadable(path, err) from None
    net = PredictorNet(cfg)
    try:
        net.load_state_dict(tensors)
    except RuntimeError as err:
        raise ValueError(f"{path}: the tensors do not fit the network of its model config: "
                         f"{err}") from None
    net.eval()
    return net, meta

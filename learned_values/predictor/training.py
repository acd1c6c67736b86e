"""Training of the predictor (``dgshield train-predictor``): seeded, resumable, logged.

Writes to the output directory:

* ``config.json``: the whole ``TrainConfig`` (model and generator configs, seed included);
* ``log.jsonl``: one line per epoch (training loss, the winner's knot error, learning rate,
  seconds) and per validation (minADE / minFDE / miss rate of the K selected modes);
* ``resume.pt``: network, optimiser, epoch, best validation minADE and its weights, written after
  every epoch (``torch.save`` of tensors only, read back with ``weights_only=True``); rerunning
  the same command on the same directory continues from it, and a different config is refused;
* ``predictor.safetensors``: the network with the best validation minADE (model selection on the
  validation split only), its metadata holding the validation and test metrics and those of the
  constant-velocity and constant-turn-rate baselines (``checkpoint``).

Each epoch's shuffle comes from a generator seeded with (seed, epoch), so a resumed run follows
the same batches as an uninterrupted one. Adam, cosine learning-rate decay, batch 256.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from games.scenarios.intersection import vehicle

from .checkpoint import save_checkpoint, versions
from .generator import GeneratorConfig, Windows, generate_windows
from .metrics import baseline_metrics, displacement_metrics
from .model import ModelConfig, PredictorNet, features, wta_loss
from .updater import NeuralPredictor

__all__ = ["TrainConfig", "train", "evaluate", "config_from_dict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """One training run.

    ``epochs`` passes over the training windows; ``batch_size``; ``learning_rate`` (Adam, cosine
    decay to ``final_learning_rate``); ``weight_decay``; ``validate_every`` epochs; ``seed`` of
    the initialisation and the shuffles (the data have the generator's own seed)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    generator: GeneratorConfig = field(default_factory=lambda: GeneratorConfig(
        episodes={"train": 16000, "validation": 400, "test": 1000}))
    epochs: int = 120
    batch_size: int = 256
    learning_rate: float = 1e-3
    final_learning_rate: float = 1e-5
    weight_decay: float = 0.0
    validate_every: int = 5
    seed: int = 0

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or self.validate_every < 1:
            raise ValueError(f"expected epochs, batch_size, validate_every >= 1, got "
                             f"{self.epochs}, {self.batch_size}, {self.validate_every}")
        if not 0 < self.final_learning_rate <= self.learning_rate:
            raise ValueError(f"expected 0 < final_learning_rate <= learning_rate, got "
                             f"{self.final_learning_rate}, {self.learning_rate}")
        if self.model.horizon != self.generator.horizon:
            raise ValueError(f"expected the model's horizon {self.model.horizon} to equal the "
                             f"generator's {self.generator.horizon}")

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k not in ("model", "generator")}
        out["model"] = self.model.to_dict()
        out["generator"] = self.generator.to_dict()
        return out


def config_from_dict(data: dict) -> TrainConfig:
    """Inverse of ``TrainConfig.to_dict``; missing fields take their defaults, except a
    generator with ``window_starts`` but no ``stagger`` (written before staggered windows), which
    keeps its windows unshifted (``stagger = 1``)."""
    data = dict(data)
    model = data.pop("model", None)
    gen = data.pop("generator", None)
    known = set(TrainConfig.__dataclass_fields__) - {"model", "generator"}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"config: expected fields among {sorted(known | {'model', 'generator'})}"
                         f", got unknown {sorted(unknown)}")
    kwargs = dict(data)
    if model is not None:
        kwargs["model"] = ModelConfig(**{**model, **({"hidden": tuple(model["hidden"])}
                                                     if "hidden" in model else {})})
    if gen is not None:
        gen = dict(gen)
        if "window_starts" in gen:
            gen["window_starts"] = tuple(gen["window_starts"])
            # a config written before staggered windows existed cut them unshifted
            gen.setdefault("stagger", 1)
        kwargs["generator"] = GeneratorConfig(**gen)
    return TrainConfig(**kwargs)


def _targets(windows: Windows, cfg: ModelConfig) -> np.ndarray:
    knots = windows.future[:, cfg.knot_every - 1::cfg.knot_every]
    return (knots - windows.frames[:, None, -1, 4:6]).astype(np.float32)


def evaluate(predictor: NeuralPredictor, windows: Windows, *, baselines: bool = False) -> dict:
    """Metrics of the K selected modes (and optionally the baselines) on ``windows``."""
    paths, weights = predictor.predict(windows.frames)
    out = {"predictor": displacement_metrics(paths, weights, windows.future)}
    if baselines:
        out.update(baseline_metrics(windows.frames, windows.future, vehicle().dt))
    return out


def _lr(cfg: TrainConfig, epoch: int) -> float:
    frac = epoch / max(cfg.epochs - 1, 1)
    return float(cfg.final_learning_rate + 0.5 * (cfg.learning_rate - cfg.final_learning_rate) * (
        1.0 + np.cos(np.pi * frac)))


def _write(path: Path, record: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(record) + "\n")


def train(cfg: TrainConfig, out_dir, *, threads: int = 1, stop_after_epochs: int | None = None,
          progress=None) -> dict:
    """Train (or resume) in ``out_dir``; returns the final metadata (module docstring)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(threads))
    config_path, resume_path, log_path = (out / "config.json", out / "resume.pt",
                                          out / "log.jsonl")
    if config_path.exists():
        recorded = json.loads(config_path.read_text())
        if recorded != cfg.to_dict():
            raise ValueError(f"{config_path}: expected the same config to resume, got another "
                             f"(use a new --out directory)")
    else:
        config_path.write_text(json.dumps(cfg.to_dict(), indent=1))

    tic = time.perf_counter()
    train_w = generate_windows(cfg.generator, "train")
    val_w = generate_windows(cfg.generator, "validation")
    x_all = torch.from_numpy(features(train_w.frames))
    y_all = torch.from_numpy(_targets(train_w, cfg.model))
    log.info("data: %d train / %d validation windows in %.1f s", len(train_w), len(val_w),
             time.perf_counter() - tic)

    torch.manual_seed(cfg.seed)
    net = PredictorNet(cfg.model)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    state = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "wall_time_s": 0.0}
    best_weights = {k: v.clone() for k, v in net.state_dict().items()}
    if resume_path.exists():
        saved = torch.load(resume_path, weights_only=True)
        net.load_state_dict(saved["net"])
        opt.load_state_dict(saved["optimizer"])
        best_weights = saved["best_net"]
        state = {k: saved[k].item() if torch.is_tensor(saved[k]) else saved[k]
                 for k in ("epoch", "best", "best_epoch", "wall_time_s")}
        log.info("resumed at epoch %d", state["epoch"])

    n = x_all.shape[0]
    stop = cfg.epochs if stop_after_epochs is None else min(cfg.epochs,
                                                            state["epoch"] + stop_after_epochs)
    for epoch in range(int(state["epoch"]), stop):
        start = time.perf_counter()
        for group in opt.param_groups:
            group["lr"] = _lr(cfg, epoch)
        gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch)
        order = torch.randperm(n, generator=gen)
        net.train()
        total, err_sum, batches = 0.0, 0.0, 0
        for i in range(0, n, cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            loss, err = wta_loss(*net(x_all[idx]), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
            err_sum += float(err)
            batches += 1
        net.eval()
        record = {"epoch": epoch + 1, "loss": total / batches, "winner_knot_error_m":
                  err_sum / batches, "lr": _lr(cfg, epoch)}
        if (epoch + 1) % cfg.validate_every == 0 or epoch + 1 == cfg.epochs:
            metrics = evaluate(NeuralPredictor(net), val_w)["predictor"]
            record["validation"] = metrics
            if metrics["minADE"] < state["best"]:
                state["best"], state["best_epoch"] = metrics["minADE"], epoch + 1
                best_weights = {k: v.clone() for k, v in net.state_dict().items()}
        state["epoch"] = epoch + 1
        state["wall_time_s"] += time.perf_counter() - start
        record["seconds"] = time.perf_counter() - start
        _write(log_path, record)
        torch.save({"net": net.state_dict(), "optimizer": opt.state_dict(),
                    "best_net": best_weights, **state}, resume_path)
        if progress is not None:
            progress(record)
    if state["epoch"] < cfg.epochs:
        return {"finished": False, **state}

    net.load_state_dict(best_weights)
    net.eval()
    test_w = generate_windows(cfg.generator, "test")
    metrics = {"validation": evaluate(NeuralPredictor(net), val_w, baselines=True),
               "test": evaluate(NeuralPredictor(net), test_w, baselines=True)}
    meta = {"model": cfg.model.to_dict(), "training": {k: v for k, v in cfg.to_dict().items()
                                                       if k not in ("model", "generator")},
            "generator": cfg.generator.to_dict(), "seed": cfg.seed, "versions": versions(),
            "metrics": metrics, "epochs": cfg.epochs, "best_epoch": state["best_epoch"],
            "wall_time_s": state["wall_time_s"], "threads": int(threads)}
    save_checkpoint(out / "predictor.safetensors", net, meta)
    _write(log_path, {"final": metrics, "best_epoch": state["best_epoch"],
                      "wall_time_s": state["wall_time_s"]})
    return {"finished": True, **meta}

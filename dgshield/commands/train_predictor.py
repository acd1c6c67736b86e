"""``dgshield train-predictor``: train intersection-neural's trajectory predictor (seeded,
resumable; ``learned_values.predictor.training``).

Writes to ``--out``: ``config.json``, ``log.jsonl``, ``resume.pt`` (rerunning the same command on
the same directory resumes) and ``predictor.safetensors`` (metadata: configs, seed, versions,
validation and test metrics against the constant-velocity and constant-turn-rate baselines).
``--config`` reads a JSON file of ``TrainConfig`` fields (as ``config.json``; missing ones keep
their defaults); ``--seed`` overrides the training seed and the generator's. ``--bundle`` copies
the result to ``learned_values/data/predictor/``, where ``learned_values.predictor
.load_updater()`` finds it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

NAME = "train-predictor"
HELP = "train the intersection-neural trajectory predictor (data generator + WTA training)"


def add_arguments(parser) -> None:
    parser.add_argument("--config", default=None,
                        help="JSON file of TrainConfig fields (default: the built-in config)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the initialisation, the shuffles and the data generator "
                             "(default: the config's, 0)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="override the config's number of epochs")
    parser.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--stop-after-epochs", type=int, default=None,
                        help="stop (saving the resume state) after this many epochs")
    parser.add_argument("--bundle", action="store_true",
                        help="copy the trained checkpoint into the package's bundled data")


def run(args) -> int:
    from learned_values.predictor.training import TrainConfig, config_from_dict, train
    from learned_values.predictor.updater import bundled_path

    cfg = TrainConfig() if args.config is None else config_from_dict(
        json.loads(Path(args.config).read_text()))
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed,
                                  generator=dataclasses.replace(cfg.generator, seed=args.seed))
    if args.epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=args.epochs)

    def progress(record):
        val = record.get("validation")
        extra = (f"  val minADE {val['minADE']:.3f} minFDE {val['minFDE']:.3f} miss "
                 f"{val['miss_rate']:.3f}") if val else ""
        print(f"epoch {record['epoch']:4d}  loss {record['loss']:.4f}  "
              f"{record['seconds']:.1f} s{extra}", file=sys.stderr, flush=True)

    result = train(cfg, args.out, threads=args.threads,
                   stop_after_epochs=args.stop_after_epochs, progress=progress)
    if not result["finished"]:
        print(f"stopped at epoch {result['epoch']}; rerun the same command to resume")
        return 0
    summary = {"checkpoint": str(Path(args.out) / "predictor.safetensors"),
               "best_epoch": result["best_epoch"], "wall_time_s": round(result["wall_time_s"], 1),
               "test": result["metrics"]["test"]}
    print(json.dumps(summary, indent=2))
    if args.bundle:
        target = bundled_path()
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(args.out) / "predictor.safetensors", target)
        print(f"bundled as {target}")
    return 0

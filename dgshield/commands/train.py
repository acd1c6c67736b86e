"""``dgshield train``: train a game with the bundled ISAACS trainer (resumable, seeded).

Writes to ``--out``: ``model.safetensors`` (the selected ego, opponent and critic with checked
metadata), ``log.jsonl`` (every round's losses, entropies and temperatures, every leaderboard
check's safe rates), ``resume.pt`` (everything needed to continue; rerunning the same command on
the same directory resumes from it) and ``tensorboard/`` when tensorboard is installed.
``--bundle`` copies the result to the package data under the name ``learned_values.load`` uses.

On ``intersection-neural`` (and ``-free``) the run trains the mode networks
(``learned_values.isaacs.families``) with the bundled neural predictor as the learning dynamics
(``--predictor PATH``: another checkpoint); the predictor file's path and SHA-256 go into
``config.json``'s neighbour ``learning_dynamics.json`` and the checkpoint's ``extra``, the
predictor's weights hash into its checked ``learning_dynamics`` field. Load the result with
``learned_values.isaacs.checkpoint.load_mode_game(path, scenario)``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from .scenario_options import (
    MODE_SCENARIOS,
    add_predictor_argument,
    add_thresholds_argument,
    parse_thresholds,
    predictor_path,
)
from .scenario_options import scenario_from_args as training_scenario

NAME = "train"
HELP = "train a value function and policies with the ISAACS trainer"


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", required=True,
                        help="crossing-18d, crossing-5d, intersection-neural or "
                             "intersection-neural-free")
    add_predictor_argument(parser)
    parser.add_argument("--game", default="deception", choices=("deception", "robust"),
                        help="deception: belief-space game, opponent projected onto the inferred "
                             "bound; robust: physical state only, full opponent box")
    parser.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    parser.add_argument("--budget", default="full", choices=("full", "authors", "smoke"),
                        help="preset schedule (default full; authors: the authors' 1 M + 1 M + "
                             "5 M steps; smoke: a few thousand steps)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--mode", default=None, choices=("avoid", "reach-avoid"),
                        help="objective (default: the scenario's: avoid on crossing-18d, as the "
                             "authors; reach-avoid on crossing-5d, as its exact grid value)")
    parser.add_argument("--floor-anchor-only", action="store_true",
                        help="reach-avoid: the target floor only in the discount's anchor term "
                             "(future collisions stay below safe stops)")
    parser.add_argument("--selection", default=None, choices=("safe", "safe-progress"),
                        help="how the leaderboard ranks egos (default safe: worst-case safe "
                             "rate, a time-out counting as safe; safe-progress: egos within the "
                             "failure tolerance first, by how often they reach the target in "
                             "time)")
    parser.add_argument("--failure-variant", default=None, metavar="NAME",
                        help="train the value for a stricter failure set that the scenario's "
                             "margins name (intersection-neural: own-lane, the ego's footprint "
                             "east of the centre line); conservative on the scenario's failure, "
                             "recorded in the config (default: the scenario's failure)")
    parser.add_argument("--joint-steps", type=int, default=None, metavar="N",
                        help="environment steps of the joint phase (default: the preset's); a "
                             "finished or stopped run in --out with a shorter joint phase goes on "
                             "to N (its leaderboard kept, the ego selected again at the end)")
    add_thresholds_argument(parser)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--optimizer", default="fused", choices=("fused", "foreach"),
                        help="AdamW kernel (default fused; foreach: what runs recorded before "
                             "this option used, e.g. to resume or regenerate them)")
    parser.add_argument("--stop-after-rounds", type=int, default=None,
                        help="stop (saving the resume state) after this many rounds "
                             "(default: run to the end of the schedule)")
    parser.add_argument("--bundle", action="store_true",
                        help="copy the trained checkpoint into the package's bundled checkpoints")
    parser.add_argument("--check-grid", action="store_true",
                        help="crossing-5d: compare the trained value and policy with the exact "
                             "grid solution (dgshield solve-grid) and write grid_check.json")
    parser.add_argument("--check-only", action="store_true",
                        help="with --check-grid: check the checkpoint already in --out")
    parser.add_argument("--snapshot", metavar="PATH", default=None,
                        help="write the current networks of the run in --out (from its resume "
                             "state; same command otherwise) as a checkpoint at PATH and exit, "
                             "without training; evaluate it with dgshield table2 --checkpoint "
                             "(default: train)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard scalars")


def configuration(args):
    """The ``TrainConfig`` that the arguments ask for (the preset, then the execution options)."""
    import dataclasses

    from learned_values.isaacs import preset

    cfg = preset(args.scenario, args.game, args.budget, seed=args.seed, mode=args.mode,
                 floor_anchor_only=args.floor_anchor_only, selection=args.selection,
                 thresholds=parse_thresholds(getattr(args, "thresholds", None)),
                 failure_variant=getattr(args, "failure_variant", None))
    steps = getattr(args, "joint_steps", None)
    if steps is not None:
        if cfg.phases[-1].kind != "joint" or steps < 1:
            raise ValueError(f"--joint-steps: expected a positive count for a preset ending in a "
                             f"joint phase, got {steps} for phases "
                             f"{[p.kind for p in cfg.phases]}")
        cfg = dataclasses.replace(cfg, phases=(*cfg.phases[:-1], dataclasses.replace(
            cfg.phases[-1], env_steps=int(steps))))
    return dataclasses.replace(cfg, torch_threads=args.threads,
                               sac=dataclasses.replace(cfg.sac, optimizer=args.optimizer))


def train(args):
    """Train (or resume the run in ``--out``) as the command does: ``config.json``, the trainer's
    files and, once the schedule is done, ``summary.json``. Returns ``(trainer, result,
    summary)``; ``result`` and ``summary`` are None when ``--stop-after-rounds`` stopped it.
    ``dgshield sweep``'s training cells run this too."""
    import dataclasses

    from learned_values.isaacs import Trainer

    scenario = training_scenario(args)
    cfg = configuration(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
    extra = None
    predictor = predictor_path(args)
    if predictor is not None:
        from learned_values.isaacs.checkpoint import content_hash
        from learned_values.isaacs.families import learning_dynamics

        extra = {"predictor": {"path": str(predictor), "sha256": content_hash(predictor)},
                 "learning_dynamics": learning_dynamics(scenario)}
        (out / "learning_dynamics.json").write_text(json.dumps(extra, indent=2) + "\n")
    trainer = Trainer(scenario, cfg, out, progress=not args.no_progress,
                      tensorboard=not args.no_tensorboard, extra=extra)
    result = trainer.run(stop_after_rounds=args.stop_after_rounds)
    if result is None:
        return trainer, None, None
    summary = {"artifact": str(result.artifact), "env_steps": result.env_steps,
               "critic_steps": result.critic_steps, "ego_steps": result.ego_steps,
               "opponent_steps": result.opponent_steps, "wall_time_s": round(result.wall_time_s, 1),
               "env_steps_per_s": round(result.env_steps / max(result.wall_time_s, 1e-9), 1),
               "critic_steps_per_s": round(result.critic_steps / max(result.wall_time_s, 1e-9), 1),
               "ego_worst_safe": result.selection["ego_worst_safe"],
               "ego_mean_safe": result.selection["ego_mean_safe"],
               "opponent_mean_safe": result.selection["opponent_mean_safe"],
               "ego_rule": result.selection["ego_rule"],
               "ego_worst_reached": result.selection["ego_worst_reached"],
               "ego_mean_reached": result.selection["ego_mean_reached"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return trainer, result, summary


def run(args) -> int:
    from learned_values.isaacs import Trainer
    from learned_values.isaacs.policies import bundled_path
    from learned_values.isaacs.trainer import RESUME_FILE

    scenario = training_scenario(args)
    out = Path(args.out)
    if args.check_only:
        if not args.check_grid:
            raise ValueError("--check-only: expected --check-grid with it, got none")
        return _check_grid(scenario, out / "model.safetensors", out)
    if args.snapshot is not None:
        if not (out / RESUME_FILE).exists():
            raise ValueError(f"--snapshot: expected a run to snapshot in {out} (its "
                             f"{RESUME_FILE}), got none")
        trainer = Trainer(scenario, configuration(args), out, progress=False, tensorboard=False)
        path = trainer.snapshot(args.snapshot)
        print(f"snapshot of {out} at {trainer.env_steps} env steps (phase {trainer.phase}): "
              f"{path}")
        return 0
    _check_bundle(args)
    trainer, result, summary = train(args)
    if result is None:
        print(f"stopped after {args.stop_after_rounds} rounds at {trainer.env_steps} env steps; "
              f"rerun the same command to resume")
        return 0
    print(json.dumps(summary, indent=2))
    if args.bundle:
        target = bundled_path(args.scenario, args.game)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(result.artifact, target)
        print(f"bundled as {target}")
    if args.check_grid:
        return _check_grid(scenario, result.artifact, out)
    return 0


# mode scenarios whose checkpoint a registered value source loads by name
# (dgshield.plugins.learned_intersection); intersection-neural-free has none
BUNDLED_MODE_SCENARIOS = ("intersection-neural",)


def _check_bundle(args) -> None:
    """``--bundle`` refused before training where no value source would load the result."""
    if (args.bundle and args.scenario in MODE_SCENARIOS
            and args.scenario not in BUNDLED_MODE_SCENARIOS):
        raise ValueError(f"--bundle: expected a scenario with a registered value source "
                         f"({', '.join(BUNDLED_MODE_SCENARIOS)} among the mode scenarios), got "
                         f"{args.scenario} (load its checkpoint with "
                         f"learned_values.isaacs.checkpoint.load_mode_game)")


def _check_grid(scenario, artifact, out: Path) -> int:
    from learned_values.grid.solve import load_or_solve
    from learned_values.isaacs.grid_check import compare_with_grid
    from learned_values.isaacs.policies import load

    if scenario.name != "crossing-5d":
        raise ValueError(f"--check-grid: expected crossing-5d (the scenario with an exact grid "
                         f"solution), got {scenario.name!r}")
    grid = load_or_solve(scenario, solve_if_missing=False)
    report = compare_with_grid(scenario, load(str(artifact), scenario), grid)
    (out / "grid_check.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    return 0

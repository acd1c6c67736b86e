"""``dgshield sweep CONFIG.toml``: a grid of scenarios x egos x shields x opponents x seeds, and
trainings of scenarios x games x training seeds."""

from __future__ import annotations

import sys

from ..evaluation import format_table
from ..sweep import TrainCell, is_train_line, load_config, read_results, run_sweep
from .compare import add_backend_arguments

NAME = "sweep"
HELP = ("run a grid of scenarios x egos x shields x opponents x seeds, and trainings of "
        "scenarios x games x seeds, from a TOML file")
DESCRIPTION = """Runs every cell of the grid that the [sweep] table of CONFIG describes (lists
scenarios, egos, shields, opponents, seeds; trials; optional distribution, time_limit and
[[sweep.overrides]] tables of shield settings) as dgshield compare would run it, and appends
each cell's row to the results file as the cell finishes. A [train] table (lists scenarios,
games, seeds; budget; out, a folder; optional selection, mode, floor_anchor_only, optimizer,
threads, tensorboard) adds one training per scenario, game and seed, run before the grid as
dgshield train would run it in the folder OUT/SCENARIO-GAME-seedSEED (a training interrupted
there resumes from its saved state); its line holds the training summary and the checkpoint's
path and SHA-256. With --resume only the cells the file does not hold yet are run. The examples
examples/sweep_small.toml (a grid) and examples/sweep_train_tiny.toml (two short trainings) run
in seconds."""


def add_arguments(parser) -> None:
    parser.add_argument("config", metavar="CONFIG.toml",
                        help="the sweep's configuration (required)")
    parser.add_argument("--out", metavar="PATH.jsonl", required=True,
                        help="the results file: one JSON line per finished cell (a row or a "
                             "training summary), with the cell's configuration (required)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the cells already in the results file and run only the "
                             "others (default: off, start a new file)")
    parser.add_argument("--workers", type=int, default=1,
                        help="local processes per evaluation cell (a training runs in this "
                             "process), or with --backend ray the CPUs of the Ray instance "
                             "started here (default 1; same results)")
    add_backend_arguments(parser)
    backend = next(a for a in parser._actions if a.dest == "backend")
    backend.help = ("where the cells run: local (one after another, each over --workers local "
                    'processes) or ray (one Ray task per cell, a training\'s of its threads '
                    'CPUs; needs the Ray extra, pip install -e ".[ray]"); the same rows either '
                    'way (default local)')
    parser.add_argument("--no-progress", action="store_true",
                        help="no line per finished cell")


def run(args) -> int:
    config = load_config(args.config)
    run_sweep(config, args.out, resume=args.resume, workers=args.workers,
              backend=args.backend, ray_address=args.ray_address,
              on_cell=None if args.no_progress else print_progress)
    lines = read_results(args.out)
    trained = [line for line in lines if is_train_line(line)]
    evaluated = [line for line in lines if not is_train_line(line)]
    if trained:
        print(format_train_table(trained))
    if evaluated:
        print(format_table(_rows(evaluated)))
    print(f"{len(lines)} cell(s) in {args.out}")
    return 0


def print_progress(cell, result, done: int, total: int) -> None:
    """One line per finished cell on stderr."""
    if isinstance(cell, TrainCell):
        what = (f"train {cell.scenario} {cell.game} seed {cell.seed}: ego worst-case safe "
                f"{result['summary']['ego_worst_safe']:.3f}, {result['checkpoint']['path']}")
    else:
        what = (f"{cell.scenario} {cell.ego} vs {cell.opponent} seed {cell.seed}: failure "
                f"{result.failure_rate:.3f}")
    print(f"[{done}/{total}] {what}", file=sys.stderr, flush=True)


def format_train_table(lines) -> str:
    """The training cells' lines as a plain-text table (safe rates of the selected ego in
    percent, as the leaderboard measured them)."""
    header = (f"{'scenario':<13} {'game':<10} {'seed':>5} {'env steps':>10} {'ego worst safe':>15} "
              f"{'ego mean safe':>14} {'ego mean reached':>17}  checkpoint")
    out = [header, "-" * len(header)]
    for line in lines:
        cell, summary = line["sweep_cell"], line["summary"]
        pct = [f"{100 * summary[k]:.1f}" if summary.get(k) is not None else "-"
               for k in ("ego_worst_safe", "ego_mean_safe", "ego_mean_reached")]
        out.append(f"{cell['scenario']:<13} {cell['game']:<10} {cell['seed']:>5} "
                   f"{summary['env_steps']:>10} {pct[0]:>15} {pct[1]:>14} {pct[2]:>17}  "
                   f"{line['checkpoint']['path']}")
    return "\n".join(out)


def _rows(lines):
    """The results file's lines as what the table reads (null: NaN, lists: tuples)."""
    from types import SimpleNamespace

    def value(v):
        return float("nan") if v is None else tuple(value(x) for x in v) if isinstance(
            v, list) else v

    return [SimpleNamespace(**{k: value(v) for k, v in line.items() if k != "timing"})
            for line in lines]

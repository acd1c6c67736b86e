"""``dgshield sweep CONFIG.toml``: a grid of scenarios x egos x shields x opponents x seeds."""

from __future__ import annotations

import sys

from ..evaluation import format_table
from ..sweep import load_config, read_results, run_sweep
from .compare import add_backend_arguments

NAME = "sweep"
HELP = "run a grid of scenarios x egos x shields x opponents x seeds from a TOML file"
DESCRIPTION = """Runs every cell of the grid that the [sweep] table of CONFIG describes (lists
scenarios, egos, shields, opponents, seeds; trials; optional distribution, time_limit and
[[sweep.overrides]] tables of shield settings) as dgshield compare would run it, and appends
each cell's row to the results file as the cell finishes. With --resume only the cells the file
does not hold yet are run. The example examples/sweep_small.toml runs in seconds."""


def add_arguments(parser) -> None:
    parser.add_argument("config", metavar="CONFIG.toml",
                        help="the sweep's configuration (required)")
    parser.add_argument("--out", metavar="PATH.jsonl", required=True,
                        help="the results file: one JSON row per finished cell, with the cell's "
                             "configuration")
    parser.add_argument("--resume", action="store_true",
                        help="keep the cells already in the results file and run only the "
                             "others (default: off, start a new file)")
    parser.add_argument("--workers", type=int, default=1,
                        help="local processes per cell, or with --backend ray the CPUs of the "
                             "Ray instance started here (default 1; same results)")
    add_backend_arguments(parser)
    backend = next(a for a in parser._actions if a.dest == "backend")
    backend.help = ("where the cells run: local (one after another, each over --workers local "
                    'processes) or ray (one Ray task per cell; needs the Ray extra, pip install '
                    '-e ".[ray]"); the same rows either way (default local)')
    parser.add_argument("--no-progress", action="store_true",
                        help="no line per finished cell")


def run(args) -> int:
    config = load_config(args.config)
    run_sweep(config, args.out, resume=args.resume, workers=args.workers,
              backend=args.backend, ray_address=args.ray_address,
              on_cell=None if args.no_progress else print_progress)
    rows = read_results(args.out)
    print(format_table(_rows(rows)))
    print(f"{len(rows)} cell(s) in {args.out}")
    return 0


def print_progress(cell, row, done: int, total: int) -> None:
    """One line per finished cell on stderr."""
    print(f"[{done}/{total}] {cell.scenario} {cell.ego} vs {cell.opponent} seed {cell.seed}: "
          f"failure {row.failure_rate:.3f}", file=sys.stderr, flush=True)


def _rows(lines):
    """The results file's lines as what the table reads (null: NaN, lists: tuples)."""
    from types import SimpleNamespace

    def value(v):
        return float("nan") if v is None else tuple(value(x) for x in v) if isinstance(
            v, list) else v

    return [SimpleNamespace(**{k: value(v) for k, v in line.items() if k != "timing"})
            for line in lines]

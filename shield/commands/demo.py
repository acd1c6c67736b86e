"""``dgshield demo``: the end-to-end run that best shows the library today.

Now: the lane keeper against the three built-in opponents on both scenarios, 1000 seeded trials
each; prints the table and writes figures (snapshot and belief over time of trial 0 of each pair)
to the output folder.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from games import scenario as make_scenario

from .compare import run_comparison

NAME = "demo"
HELP = "end-to-end demo: table and figures of the built-in policies on both scenarios"
DESCRIPTION = __doc__


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="dgshield-out/demo", help="output folder for figures "
                        "and results.json (default dgshield-out/demo)")
    parser.add_argument("--trials", type=int, default=1000, help="trials per pair (default 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    all_rows, figures = [], []
    for name in ("crossing-5d", "crossing-18d"):
        print(f"\n== {name} ==")
        rows, written = run_comparison(
            make_scenario(name), ["lane-keep"], ["noisily-rational", "random", "deceptive"],
            trials=args.trials, seed=args.seed, plot_dir=out, progress=not args.no_progress)
        all_rows += rows
        figures += written
    with open(out / "results.json", "w") as fh:
        json.dump([r.as_dict() for r in all_rows], fh, indent=2)
    print(f"\n{len(figures)} figures and results.json written to {out}/ "
          f"({time.perf_counter() - start:.1f} s)")
    return 0

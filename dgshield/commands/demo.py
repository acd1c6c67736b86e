"""``dgshield demo``: the end-to-end run that best shows the library today.

1. The shield: on crossing-5d, the MPC unshielded and shielded by the exact Deception Game value
   with that value's calibrated shield (value monitor, switch, margin 0.2, chosen by
   ``dgshield calibrate-shield`` on seed 1; docs/shield.md), against the modelled
   belief adversary and the noisily rational human, on the kept starts of the Table 1 protocol
   (``--shield-trials``, default 200); prints the table and writes, for trial 0 of each pair,
   the snapshot and belief figures and a value slice with both ego paths
   (``crossing-5d_value_slice_<opponent>.png``). It needs the exact grid values in the cache
   (``dgshield solve-grid``, about 9 minutes once on 2 cores): without them this part is
   skipped with a message (``--solve-grid`` solves them first).
2. The same on crossing-18d with the bundled learned values: the MPC unshielded and shielded by
   the learned Deception Game value with the shield stored in its checkpoint (the same as
   ``dgshield table2`` and ``compare``; every row records it) against the learned belief
   adversary, on
   ``--learned-trials`` (default 100) demo starts; table and snapshot/belief figures.
3. The lane keeper against the three built-in opponents on both scenarios (``--trials``, default
   1000 seeded trials each): table and figures (snapshot and belief over time of trial 0 of
   each pair).

Everything goes to the output folder, with ``results.json`` (all rows).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from games import scenario as make_scenario

from .compare import run_comparison

NAME = "demo"
HELP = "end-to-end demo: table and figures of the built-in policies on both scenarios"
DESCRIPTION = """The end-to-end run that best shows the library today.

1. The shield on crossing-5d: the MPC unshielded and shielded by the exact Deception Game value
   (with that value's calibrated shield: value monitor, switch, margin 0.2), against the
   modelled belief adversary and the noisily rational human, on the kept starts of the Table 1
   protocol (--shield-trials). Prints the table and writes, for trial 0 of each pair, the
   snapshot and belief figures and a value slice with both ego paths. It needs the exact grid
   values in the cache; without them this part is skipped with a message (--solve-grid solves
   them first, about 9 minutes on 2 cores).
2. The same on crossing-18d with the bundled learned values (the shield stored in the
   checkpoint, as dgshield table2 and compare use it), against the learned belief adversary, on
   --learned-trials demo starts.
3. The lane keeper against the three built-in opponents on both scenarios (--trials seeded
   trials each): table and figures.

Everything goes to the output folder (--out), with results.json holding all rows."""


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="dgshield-out/demo", help="output folder for figures "
                        "and results.json (default dgshield-out/demo)")
    parser.add_argument("--trials", type=int, default=1000, help="trials per pair (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    parser.add_argument("--shield-trials", type=int, default=200,
                        help="kept crossing-5d starts for the shield part (default 200)")
    parser.add_argument("--learned-trials", type=int, default=100,
                        help="crossing-18d demo starts for the learned shield part (default 100)")
    parser.add_argument("--solve-grid", action="store_true",
                        help="solve the exact crossing-5d values first when not cached")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bars and no progress lines")


def run(args) -> int:
    for name in ("trials", "shield_trials", "learned_trials"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name.replace('_', '-')}: expected >= 1, got {getattr(args, name)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    all_rows, figures = [], []
    for part in (_shield_part, _learned_part):
        part_rows, part_figures = part(out, args)
        all_rows += part_rows
        figures += part_figures
    for name in ("crossing-5d", "crossing-18d"):
        print(f"\n== {name} ==")
        rows, written = run_comparison(
            make_scenario(name), ["lane-keep"], ["noisily-rational", "random", "deceptive"],
            trials=args.trials, seed=args.seed, plot_dir=out, progress=not args.no_progress)
        all_rows += rows
        figures += written
    with open(out / "results.json", "w") as fh:
        json.dump([r if isinstance(r, dict) else r.as_dict() for r in all_rows], fh, indent=2)
    print(f"\n{len(figures)} figures and results.json written to {out}/ "
          f"({time.perf_counter() - start:.1f} s)")
    return 0


def _shield_part(out: Path, args) -> tuple[list[dict], list[Path]]:
    """Section 1 of the module docstring; ``([], [])`` when the exact values are missing."""
    from learned_values.grid.solve import load_or_solve

    from ..plots import value_slice_figure
    from .table1 import draw_trials

    scenario = make_scenario("crossing-5d")
    print("\n== crossing-5d: the MPC unshielded and shielded by the exact Deception Game value ==")
    def tick(variant, k, residual):
        if not args.no_progress and (k == 1 or k % 10 == 0):
            print(f"  solving the exact values: {variant}, iteration {k}, residual "
                  f"{residual:.2e}", flush=True)

    try:
        values = load_or_solve(scenario, solve_if_missing=bool(args.solve_grid),
                               on_iteration=tick)
    except ValueError as exc:
        print(f"skipped: {exc}\n(the package bundles the default scenario's values; for another "
              f"one `dgshield solve-grid` solves them, about 9 minutes on 2 cores, or run "
              f"`dgshield demo --solve-grid`)")
        return [], []
    dg = values["deception-game"]
    ids, initial, rej_ids, _ = draw_trials(scenario, dg, trials=args.shield_trials,
                                           seed=args.seed, accept_margin=0.02)
    print(f"starts: the first {len(ids)} with V_DG >= 0.02 ({len(rej_ids)} candidates rejected)")
    egos = ["mpc", "mpc+deception-game"]
    opponents = ["belief-adversary", "noisily-rational"]
    rows, results, written = _compare_and_draw(scenario, egos, opponents, out, args,
                                               trials=len(ids), trial_ids=ids, initial=initial)
    for opp in opponents:
        paths = {}
        for ego in egos:
            r = results[(ego, opp)]
            end = int(r.end_step[0])
            paths[ego] = r.physical[0, :end + 1, :2]
        fig = value_slice_figure(dg, initial.physical[0], initial.belief[0], paths,
                                 title=f"Deception Game value at trial 0's start, paths vs {opp}")
        path = out / f"crossing-5d_value_slice_{opp}.png"
        fig.savefig(path, dpi=150, facecolor="white")
        written.append(path)
    out_rows = [dict(r.as_dict(), part="shield") for r in rows]
    return out_rows, written


def _compare_and_draw(scenario, egos, opponents, out: Path, args, **options):
    """``compare`` on the same trials, its table printed and each pair's figures written."""
    from ..evaluation import compare, format_table
    from ..plots import write_pair_figures

    rows, results = compare(scenario, egos, opponents, seed=args.seed,
                            progress=not args.no_progress, record=True, keep_results=True,
                            **options)
    print(format_table(rows))
    written = []
    for (ego, opp), result in results.items():
        written += write_pair_figures(scenario, result, directory=out,
                                      stem=f"{scenario.name}_{ego}_vs_{opp}",
                                      title=f"{ego} vs {opp}")
    return rows, results, written


def _learned_part(out: Path, args) -> tuple[list[dict], list[Path]]:
    """Section 2 of the module docstring."""
    scenario = make_scenario("crossing-18d")
    print("\n== crossing-18d: the MPC unshielded and shielded by the learned Deception Game value "
          "==")
    rows, _, written = _compare_and_draw(scenario, ["mpc", "mpc+deception-game"],
                                         ["belief-adversary"], out, args,
                                         trials=args.learned_trials, distribution="demo")
    return [dict(r.as_dict(), part="learned-shield") for r in rows], written

"""``dgshield solve-grid``: solve the exact grid values of crossing-5d and save them.

Solves the seven variants (the reach-avoid ``deception-game``, ``pedestrian``, ``segway``,
``robust`` and the avoid-only ``pedestrian-avoid``, ``segway-avoid``, ``robust-avoid``; see
``learned_values.grid.crossing``) by value iteration, writes them to ``--out`` (default: the
cache file that ``dgshield table1`` reads, ``learned_values.grid.io.default_solution_path``) and a
JSON summary (iterations, residual, status, grid size, wall time per variant) to ``--json``.
A progress bar per variant (tqdm on stderr when it is a terminal, else a line per tenth of the
cap: ``dgshield.progress``; iterations against the cap, with the residual and the tolerance) shows
where the solve is; a log line goes to stdout every ``--log-every`` iterations
(0: none), for log files. Checkpoints are written every 10 iterations next to the output and
resumed from when the same command runs again.

``--resolution K`` (a whole number) splits every cell of the interpolated axes (speed, p_x) of
the default grid into K: 1 is the default (11 x 52 nodes), 2 gives 21 x 103.
``--lateral-refine 2`` halves the lateral spacing (and adds lateral speeds +-1 m/s).
``--coarse`` uses the lighter grid of the sigma sweep (``COARSE``: the default grid with 6 speed
nodes, 4 m/s apart, instead of 11). ``--sigma`` sets the likelihood's sigma of the scenario and
``--threshold`` its belief threshold epsilon, e.g. a calibrated one (recorded in the file, so
``dgshield table1 --solution`` rebuilds the same scenario).

The package bundles the default grid's values (``learned_values.grid.bundle``: conservative 1e-3
quantisation, about 5 MB), so nothing needs solving before the demo or ``table1``. After a solve,
the new values are checked against that bundle (a bundled value above a solved one is an error;
the largest gap is printed). ``--bundle`` rewrites the bundle from the solution (``--from-cache``:
from the solution already on disk, without solving): the committed command that regenerates it is
``dgshield solve-grid --bundle`` (``--from-cache`` when the cache already holds the solve).
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from games import scenario as make_scenario
from learned_values.grid.bundle import bundled_path, check_against, load_bundle, write_bundle
from learned_values.grid.crossing import ALL_VARIANTS, CrossingGridConfig
from learned_values.grid.game import SolverSettings
from learned_values.grid.io import default_solution_path, load_values, read_metadata, save_values
from learned_values.grid.solve import DEFAULT_SETTINGS, solve_variants

from ..progress import progress_bar

NAME = "solve-grid"
HELP = "solve the exact belief-space grid values of crossing-5d and save them"
DESCRIPTION = """Solve the exact grid values of crossing-5d by value iteration and save them.

The variants are the reach-avoid deception-game, pedestrian, segway and robust values and their
avoid-only counterparts (NAME-avoid). The values go to --out (default: the cache file that
dgshield table1 reads) and a summary (iterations, residual, status, grid size, wall time per
variant) to --json. On a terminal a progress bar per variant shows the iterations against the
cap with the residual; elsewhere a line per tenth of the cap. A log line goes to stdout every
--log-every iterations (0: none). Checkpoints are written every 10 iterations next to the output
and resumed from when the same command runs again.

--resolution K splits every cell of the interpolated axes (speed, p_x) of the default grid into
K: 1 is the default (11 x 52 nodes), 2 gives 21 x 103. --lateral-refine 2 halves the lateral
spacing (and adds lateral speeds of +-1 m/s). --coarse uses the lighter grid of the sigma sweep
(6 speed nodes, 4 m/s apart, instead of 11). --sigma sets the likelihood's sigma of the scenario
and --threshold its belief threshold epsilon (recorded in the file, so dgshield table1
--solution rebuilds the same scenario).

The package bundles the default grid's values (conservative 1e-3 quantisation, about 5 MB), so
nothing needs solving before the demo or table1. After a solve the new values are checked
against the bundle (a bundled value above a solved one is an error; the largest gap is printed).
--bundle rewrites the bundle from the solution; with --from-cache it uses the solution already
on disk instead of solving."""


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="crossing-5d",
                        help="scenario (only crossing-5d has a grid game)")
    parser.add_argument("--resolution", type=int, default=1,
                        help="split the (speed, p_x) cells into this many (default 1)")
    parser.add_argument("--lateral-refine", type=int, default=1,
                        help="lateral refinement factor (default 1: 0.2 m cells)")
    parser.add_argument("--coarse", action="store_true",
                        help="the lighter grid of the sigma sweep (6 speed nodes instead of 11)")
    parser.add_argument("--sigma", type=float, default=None,
                        help="likelihood sigma of crossing-5d (default: the scenario's)")
    parser.add_argument("--threshold", type=float, default=None,
                        help="belief threshold epsilon of the type family, e.g. the one dgshield "
                             "calibrate chose (default: the scenario's, 0.2); recorded like "
                             "--sigma")
    parser.add_argument("--variants", default=",".join(ALL_VARIANTS),
                        help="comma-separated subset of: " + ", ".join(ALL_VARIANTS))
    parser.add_argument("--tolerance", type=float, default=DEFAULT_SETTINGS.tolerance,
                        help="stop when the largest change of an iteration is below this "
                             "(default %(default)s)")
    parser.add_argument("--max-iterations", type=int, default=DEFAULT_SETTINGS.max_iterations,
                        help="iterations at most per variant (default %(default)s)")
    parser.add_argument("--out", metavar="PATH", default=None,
                        help="output .npz (default: the cache file table1 reads)")
    parser.add_argument("--json", metavar="PATH",
                        help="write the solve summary as JSON (default: not written)")
    parser.add_argument("--log-every", type=int, default=10,
                        help="log line on stdout every N iterations (default 10; 0: none)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar and no log lines")
    parser.add_argument("--bundle", action="store_true",
                        help="also write the solution as the package's bundled values "
                             "(conservative 1e-3 quantisation)")
    parser.add_argument("--from-cache", action="store_true",
                        help="do not solve: use the solution already in --out (or the cache)")


COARSE = CrossingGridConfig(speed_nodes=6)


def config_for(resolution: int, lateral_refine: int = 1) -> CrossingGridConfig:
    """The default config with every (speed, p_x) cell split into ``resolution`` cells."""
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution: expected a whole number >= 1, got {resolution}")
    r = int(resolution)
    base = CrossingGridConfig()
    x = np.asarray(base.ego_x_nodes)
    fine = np.concatenate([x[:-1, None] + np.diff(x)[:, None] * np.arange(r)[None, :] / r,
                           ], axis=None)
    nodes = tuple(float(v) for v in np.append(fine, x[-1]))
    return CrossingGridConfig(speed_nodes=(base.speed_nodes - 1) * r + 1, ego_x_nodes=nodes,
                              lateral_refine=int(lateral_refine))


def scenario_options(args) -> dict:
    """The crossing-5d factory options the flags set (recorded in the solution file)."""
    options = {} if args.sigma is None else {"sigma": float(args.sigma)}
    if args.threshold is not None:
        if not 0.0 < args.threshold < 1.0:
            raise ValueError(f"--threshold: expected a belief threshold in (0, 1), got "
                             f"{args.threshold}")
        options["threshold"] = float(args.threshold)
    return options


def progress_reporter(args, settings, start: float):
    """``(on_iteration, bars)``: a progress bar per variant on a terminal (none with
    --no-progress) and, either way, a line every --log-every iterations on stdout."""
    every = int(args.log_every)
    bars: dict[str, object] = {}

    def log_line(variant, k, residual):
        """The --log-every line of iteration k, or None on the iterations between."""
        if every > 0 and (k % every == 0 or k == 1):
            return (f"{variant:<15} iteration {k:4d}  residual {residual:.3e}  "
                    f"{time.perf_counter() - start:7.1f} s")
        return None

    def progress(variant, k, residual):
        line = log_line(variant, k, residual)
        if args.no_progress:  # no bar, but the --log-every lines still go to stdout
            if line is not None:
                print(line, flush=True)
            return
        bar = bars.get(variant)
        if bar is None:
            for other in bars.values():
                other.close()
            bar = bars[variant] = progress_bar(settings.max_iterations, initial=k - 1,
                                               desc=f"{variant:<15}", unit="it",
                                               mininterval=1.0)
        bar.update(k - bar.n)
        bar.set_postfix_str(f"residual {residual:.2e} (tol {settings.tolerance:.0e})",
                            refresh=False)
        if line is not None:
            bar.write(line, file=sys.stdout)

    return progress, bars


def run(args) -> int:
    if args.scenario != "crossing-5d":
        raise ValueError(f"scenario: expected crossing-5d (the only scenario with a grid game), "
                         f"got {args.scenario!r}")
    variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
    if not variants or any(v not in ALL_VARIANTS for v in variants):
        raise ValueError(f"variants: expected a subset of {ALL_VARIANTS}, got {args.variants!r}")
    options = scenario_options(args)
    scenario = make_scenario(args.scenario, **options)
    config = COARSE if args.coarse else config_for(args.resolution, args.lateral_refine)
    settings = SolverSettings(tolerance=args.tolerance, max_iterations=args.max_iterations,
                              dtype=DEFAULT_SETTINGS.dtype, checkpoint_every=10)
    out = Path(args.out) if args.out else default_solution_path(scenario, config)
    start = time.perf_counter()
    progress, bars = progress_reporter(args, settings, start)

    command = "dgshield " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
    if args.from_cache:
        values = load_values(out, scenario, variants=variants)
        settings = SolverSettings(**read_metadata(out)["settings"])
    else:
        try:
            values = solve_variants(scenario, config, settings, variants, on_iteration=progress,
                                    checkpoint_dir=out.parent / (out.stem + "-checkpoints"))
        finally:
            for bar in bars.values():
                bar.close()
        save_values(out, values, settings=settings.as_dict(), command=command,
                    scenario_options=options)
    wall = time.perf_counter() - start
    summary = {"scenario": scenario.name, "scenario_options": options, "out": str(out),
               "wall_time_s": wall,
               "config": config.as_dict(), "settings": settings.as_dict(),
               "variants": {name: {"grid_shape": list(v.grid.shape),
                                   "grid_points": v.grid.size, **v.report,
                                   "belief_exact": v.info["belief_exact"]}
                            for name, v in values.items()}}
    for name, rec in summary["variants"].items():
        print(f"{name:<15} {rec['status']:<15} iterations {rec['iterations']:4d}  residual "
              f"{rec['residual']:.2e}  grid {rec['grid_shape']} ({rec['grid_points']} points)  "
              f"{rec['solve_time_s']:.1f} s")
    print(f"{'read' if args.from_cache else 'wrote'} {out} ({wall:.1f} s in all)")
    bundle = bundled_path(scenario, config)
    if args.bundle:
        meta = write_bundle(bundle, values, settings=settings.as_dict(), command=command,
                            scenario_options=options)
        worst = max(rec["max_error"] for rec in meta["variants"].values())
        print(f"bundled {sorted(values)} into {bundle} ({bundle.stat().st_size / 1e6:.1f} MB, "
              f"stored values below the solved ones by at most {worst:.2e})")
    elif bundle.exists():
        check = check_against(load_bundle(bundle, scenario), values)
        summary["bundle_check"] = check
        excess = max((r["max_excess"] for r in check.values()), default=0.0)
        gap = max((r["max_error"] for r in check.values()), default=0.0)
        print(f"checked against the bundled values {bundle.name}: bundled - solved <= "
              f"{excess:.2e} (never above), solved - bundled <= {gap:.2e}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0

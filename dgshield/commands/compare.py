"""``dgshield compare``: ego policies x opponents on seeded trials -> table (+ JSON, figures)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..evaluation import compare, format_table
from ..plots import FIGURE_FORMATS
from ..registry import describe
from ..runlog import EvaluationInterrupted, add_log_arguments, interrupted_message, open_log
from .scenario_options import (
    add_predictor_argument,
    add_thresholds_argument,
    scenario_artifacts,
    scenario_from_args,
    with_artifacts,
)

NAME = "compare"
HELP = "compare ego policies against opponents on the same seeded trials"


def _names(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise ValueError(f"expected a comma-separated list of names, got {text!r}")
    return names


def add_arguments(parser) -> None:
    kinds = describe()
    parser.add_argument("--scenario", required=True, help="scenario name (see dgshield scenarios)")
    add_predictor_argument(parser)
    parser.add_argument("--ego", default="lane-keep",
                        help="comma-separated ego policies: " + ", ".join(kinds["ego"])
                        + "; or NOMINAL+VALUE, the nominal shielded by a value source ("
                        + ", ".join(kinds["value"]) + ") with the source's calibrated "
                        "shield, e.g. mpc+deception-game")
    parser.add_argument("--opponent", default="noisily-rational",
                        help="comma-separated opponents: " + ", ".join(kinds["opponent"])
                        + ", or best-response:PATH (an adversary kept by dgshield exploit --out)")
    parser.add_argument("--trials", type=int, default=1000, help="number of trials (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    parser.add_argument("--distribution", default=None,
                        help="initial-state distribution (default: the scenario's)")
    parser.add_argument("--time-limit", type=float, default=None,
                        help="time limit in seconds (default: the scenario's, 10 s)")
    parser.add_argument("--json", metavar="PATH",
                        help="write the rows as a JSON list (default: not written)")
    add_plot_arguments(parser, " and the recorded trajectories for dgshield replay")
    parser.add_argument("--save-trajectories", metavar="PATH.npz", default=None,
                        help="write the recorded trajectories of every pair to this file, for "
                             "dgshield replay (default: with --plot, "
                             "DIR/SCENARIO_trajectories.npz; else not written)")
    parser.add_argument("--shield", default="none",
                        help="value source shielding every ego (default none: unshielded); the "
                        "row's ego "
                        "is then EGO+SHIELD, with the source's own calibrated shield "
                        "configuration unless the flags below override it. Sources: "
                        + (", ".join(kinds["value"]) or "none yet"))
    add_shield_override_arguments(parser)
    add_thresholds_argument(parser)
    parser.add_argument("--workers", type=int, default=1,
                        help="processes to split the trials over (default 1; same results)")
    add_backend_arguments(parser)
    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_plot_arguments(parser, also: str = "") -> None:
    """``--plot DIR``, ``--plot-trials SPEC`` and ``--plot-format``; ``also``: what else
    ``--plot`` writes, for its help."""
    parser.add_argument("--plot", metavar="DIR",
                        help="write a snapshot and a belief figure of the chosen trials of each "
                             f"pair to DIR{also} (default: no figures)")
    parser.add_argument("--plot-trials", default=None, metavar="SPEC",
                        help="with --plot: the trials to draw, comma-separated trial numbers "
                             "(0,3,7) and/or failed, completed, timeout, intervened (default: "
                             "trial 0)")
    parser.add_argument("--plot-format", choices=FIGURE_FORMATS, default="png",
                        help="with --plot: the figures' file type (default png)")


def write_figures(scenario, results, plot_dir, plot_trials=None, plot_format="png") -> list:
    """The figure pair (``dgshield.plots.write_pair_figures``) of each trial that
    ``plot_trials`` names (``plots.select_trials``) of each ``{(ego, opponent): result}``, as
    ``<scenario>_<ego>_vs_<opponent>[_trial<k>]_{snapshot,belief}.<fmt>`` in ``plot_dir``;
    returns the paths. A result without trajectories (resumed from a run log) is skipped with a
    note on stderr."""
    from ..plots import select_trials, write_pair_figures

    written = []
    for (ego, opp), result in results.items():
        if result.physical is None:  # resumed from a run log: no trajectories
            print(f"no figures of {ego} vs {opp}: resumed from the run log, which keeps no "
                  f"trajectories", file=sys.stderr)
            continue
        stem = f"{scenario.name}_{ego}_vs_{opp}"
        for trial in select_trials(result, plot_trials):
            written += write_pair_figures(
                scenario, result, directory=plot_dir, trial=trial, fmt=plot_format,
                stem=stem if plot_trials is None else f"{stem}_trial{trial}",
                title=f"{ego} vs {opp}")
    return written


def add_shield_override_arguments(parser) -> None:
    """The flags that override a value source's shield configuration (unset: the source's)."""
    parser.add_argument("--shield-mode", choices=("switch", "blend"), default=None,
                        help="override the source's mode (default: the source's)")
    parser.add_argument("--monitor", choices=("value", "rollout"), default=None,
                        help="override the source's monitor (default: the source's)")
    parser.add_argument("--margin", type=float, default=None,
                        help="override the value-monitor margin, certify when Q >= margin "
                             "(default: the source's)")
    parser.add_argument("--horizon", type=int, default=None,
                        help="override the rollout-monitor horizon in steps (default: the "
                             "source's)")
    parser.add_argument("--adversaries", choices=("source", "source+bound"), default=None,
                        help="override whom the rollout monitor imagines (source: the value "
                             "source's adversary; source+bound: also the bound strategies; "
                             "default: the source's)")
    parser.add_argument("--terminal-margin", type=float, default=None,
                        help="override the rollout's final value check (negative: none; "
                             "default: the source's)")
    parser.add_argument("--recovery", choices=("on", "off"), default=None,
                        help="override the source's reaction to an opponent action outside the "
                             "inferred bound (on: switch the row to the source's robust shield "
                             "for a hold time; off: no violation monitor; default: the "
                             "source's)")


def add_backend_arguments(parser) -> None:
    """``--backend`` and ``--ray-address``: where the trials run (the same rows either way)."""
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="where the trials run: local (this process, or --workers local "
                             "processes) or ray (Ray tasks, one chunk of trials each; needs the "
                             'Ray extra, pip install -e ".[ray]"); the same results either way '
                             "(default local)")
    parser.add_argument("--ray-address", default=None, metavar="ADDR",
                        help="with --backend ray: the Ray cluster to join, auto for the one "
                             "started on this machine by ray start, or HOST:PORT (default: start "
                             "a Ray instance on this machine with --workers CPUs)")


def backend_options(args) -> dict:
    """The ``compare`` keywords of ``--backend`` and ``--ray-address``."""
    return {"backend": args.backend, "ray_address": args.ray_address}


def shield_overrides(args) -> dict:
    """The ``ShieldConfig`` fields the shield flags set explicitly (unset flags: the value
    source's own configuration)."""
    out = {}
    for flag, key in (("shield_mode", "mode"), ("monitor", "monitor"), ("margin", "margin"),
                      ("horizon", "horizon"), ("adversaries", "adversaries")):
        value = getattr(args, flag, None)
        if value is not None:
            out[key] = value
    terminal = getattr(args, "terminal_margin", None)
    if terminal is not None:
        out["terminal_margin"] = None if terminal < 0 else float(terminal)
    recovery = getattr(args, "recovery", None)
    if recovery is not None:
        out["recovery"] = recovery == "on"
    return out


def run_comparison(scenario, egos, opponents, *, trials, seed, distribution=None,
                   json_path=None, plot_dir=None, progress=True, workers=1,
                   shield_config=None, shield_overrides=None, log=None, chunk=None,
                   backend="local", ray_address=None, plot_trials=None, plot_format="png",
                   trajectories_path=None, artifacts=None):
    """Shared by ``compare`` and ``demo``: run, print the table, write JSON, figures (of the
    trials ``plot_trials`` names, ``dgshield.plots.select_trials``) and the trajectories (to
    ``trajectories_path``, or with figures to ``plot_dir/<scenario>_trajectories.npz``).
    ``artifacts``: files the scenario is built from, added to every row's ``artifacts``
    (``scenario_options.scenario_artifacts``). Interrupted (``EvaluationInterrupted``): prints
    the partial table and re-raises."""
    if plot_dir is not None and trajectories_path is None:
        trajectories_path = Path(plot_dir) / f"{scenario.name}_trajectories.npz"
    try:
        rows, results = compare(scenario, egos, opponents, trials=trials, seed=seed,
                                distribution=distribution, progress=progress,
                                keep_results=trajectories_path is not None,
                                workers=workers,
                                shield_config=shield_config, shield_overrides=shield_overrides,
                                log=log, chunk=chunk, backend=backend,
                                ray_address=ray_address)
    except EvaluationInterrupted as exc:
        print(format_table(exc.rows))
        print(interrupted_message(exc), file=sys.stderr)
        raise
    rows = with_artifacts(rows, artifacts or {})
    print(format_table(rows))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        with open(json_path, "w") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)
    written = [] if plot_dir is None else write_figures(scenario, results, plot_dir, plot_trials,
                                                         plot_format)
    recorded = {k: r for k, r in results.items() if r.physical is not None}
    if trajectories_path is not None and recorded:
        from ..trajectories import save_trajectories

        path = save_trajectories(trajectories_path, scenario, recorded, seed=seed,
                                 distribution=distribution)
        print(f"trajectories written to {path} (dgshield replay {path} --trial K)")
    return rows, written


def run(args) -> int:
    scenario = scenario_from_args(args)  # the intersections with the bundled predictor
    if args.time_limit is not None:
        scenario = scenario.with_time_limit(args.time_limit)
    egos = _names(args.ego)
    if args.shield != "none":
        egos = [f"{e}+{args.shield}" for e in egos]
    _, written = run_comparison(scenario, egos, _names(args.opponent),
                                trials=args.trials, seed=args.seed,
                                distribution=args.distribution, json_path=args.json,
                                plot_dir=args.plot, progress=not args.no_progress,
                                workers=args.workers, shield_overrides=shield_overrides(args),
                                log=open_log(args, NAME), chunk=args.chunk,
                                plot_trials=args.plot_trials, plot_format=args.plot_format,
                                trajectories_path=args.save_trajectories,
                                artifacts=scenario_artifacts(args), **backend_options(args))
    if written:
        print(f"figures written to {args.plot}/ ({len(written)} files)")
    return 0

"""``dgshield shield-table``: a nominal planner unshielded and shielded by each value source.

For crossing-5d the starts are those of the Table 1 protocol (the first ``--trials`` candidate
starts whose Deception Game grid value is >= ``--accept-margin``), so that the exact values'
guarantee (Proposition 1) applies. Every configuration runs on the same trials against each
opponent. Columns: failure rate, completion rate, completion time (mean +- std over completed
trials), intervention rate, and ``time_vs_unshielded``: the mean completion time divided by the
unshielded planner's, over the trials that both completed.

The overall intervention rate mixes two kinds of trials: those the unshielded planner survives
(where a least-restrictive shield should stay out of the way) and those it would fail (where the
shield must act). The table therefore splits it: ``interv. | safe`` is the fraction of steps
with an intervention over the trials on which the unshielded planner did not fail, ``interv. |
unsafe`` over the trials on which it failed, and ``untouched`` the fraction of the unshielded
planner's safe trials on which the shield never intervened.

JSON rows are those of ``dgshield compare`` plus ``shield``, ``mode``, ``monitor``, ``margin``,
``horizon``, ``time_vs_unshielded``, ``intervention_rate_nominal_safe``,
``intervention_rate_nominal_unsafe`` and ``untouched_rate_nominal_safe`` (None where the
unshielded planner has no such trials).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from games import scenario as make_scenario

from ..evaluation import compare, format_ci, format_table
from ..plugins.value_constrained import VALUE_SOURCE as VALUE_CONSTRAINED_SOURCE
from ..runlog import EvaluationInterrupted, add_log_arguments, interrupted_message, open_log
from .compare import add_backend_arguments, backend_options, shield_overrides

NAME = "shield-table"
HELP = "a planner unshielded vs shielded by each value (modes x monitors) on the same trials"
DESCRIPTION = """A nominal planner unshielded and shielded by each value source, on the same trials.

On crossing-5d the starts are those of the Table 1 protocol (the first --trials candidate starts
whose Deception Game grid value is >= --accept-margin), so that the exact values' guarantee
applies. Every configuration runs on the same trials against each opponent. Columns: failure
rate, completion rate, completion time (mean +- std over completed trials), intervention rate,
and time_vs_unshielded: the mean completion time divided by the unshielded planner's, over the
trials that both completed.

The intervention rate is split by the kind of trial: interv. | safe is the fraction of steps with
an intervention over the trials the unshielded planner survives (where a least-restrictive shield
should stay out of the way), interv. | unsafe over the trials it fails (where the shield must
act), and untouched the fraction of the unshielded planner's safe trials on which the shield
never intervened.

The JSON rows are those of dgshield compare plus shield, mode, monitor, margin, horizon,
time_vs_unshielded, intervention_rate_nominal_safe, intervention_rate_nominal_unsafe and
untouched_rate_nominal_safe (null where the unshielded planner has no such trials)."""


def _names(text: str) -> list[str]:
    out = [t.strip() for t in text.split(",") if t.strip()]
    if not out:
        raise ValueError(f"expected a comma-separated list, got {text!r}")
    return out


def _sweep(text: str, allowed: tuple[str, ...], what: str) -> list[str | None]:
    """``[None]`` for 'source' (the value source's own setting), else the listed names."""
    if text.strip() == "source":
        return [None]
    names = _names(text)
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"--{what}: expected 'source' or a comma-separated subset of "
                         f"{list(allowed)}, got {text!r}")
    return names


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="crossing-5d",
                        help="crossing-5d or crossing-18d (default crossing-5d)")
    parser.add_argument("--nominal", default="mpc", help="the nominal ego (default mpc)")
    parser.add_argument("--opponent", default="belief-adversary,noisily-rational",
                        help="comma-separated opponents, registered names or "
                             "best-response:PATH (an adversary kept by dgshield exploit --out) "
                             "(default belief-adversary,noisily-rational)")
    parser.add_argument("--shields", default="deception-game,map,contingency,robust",
                        help="comma-separated value sources (default deception-game,map,"
                             "contingency,robust)")
    parser.add_argument("--modes", default="source",
                        help="comma-separated modes to sweep (switch, blend), or 'source' (the "
                             "default): each value source's own calibrated configuration")
    parser.add_argument("--monitors", default="source",
                        help="comma-separated monitors to sweep (value, rollout), or 'source' (the "
                             "default)")
    parser.add_argument("--margin", type=float, default=None,
                        help="override the sources' value-monitor margin (default: each source's)")
    parser.add_argument("--horizon", type=int, default=None,
                        help="override the sources' rollout horizon (default: each source's)")
    parser.add_argument("--terminal-margin", type=float, default=None,
                        help="override the rollout's final value check (negative: none; default: "
                             "each source's)")
    parser.add_argument("--recovery", choices=("on", "off"), default=None,
                        help="override the sources' reaction to a violated inference hypothesis "
                             "(default: each source's)")
    parser.add_argument("--value-constrained", action="store_true",
                        help="add the rows of mpc-vc (the MPC whose first control must keep the "
                             "Deception Game value's Q >= margin, the same post-hoc shield behind "
                             "it; shield column vc+deception-game): its interventions are the "
                             "post-hoc layer's (default: off; needs --nominal mpc)")
    parser.add_argument("--trials", type=int, default=1000, help="trials per cell (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    parser.add_argument("--accept-margin", type=float, default=0.02,
                        help="crossing-5d: keep starts with V_DG >= this (default 0.02)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes to split the trials over (default 1; same results)")
    add_backend_arguments(parser)
    parser.add_argument("--json", metavar="PATH",
                        help="write the rows as a JSON list (default: not written)")
    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _starts(scenario, args):
    if scenario.name != "crossing-5d":
        ids = np.arange(args.trials)
        return ids, scenario.sample_initial(args.seed, ids), None
    from learned_values import grid_values

    from .table1 import draw_trials

    ids, z, rej_ids, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                                     trials=args.trials, seed=args.seed,
                                     accept_margin=args.accept_margin)
    return ids, z, int(rej_ids.size)


def _time_ratio(result, baseline) -> float:
    both = result.completed & baseline.completed
    if not both.any():
        return math.nan
    return float(result.completion_time_s[both].mean() / baseline.completion_time_s[both].mean())


def interventions_by_nominal_outcome(result, baseline) -> dict:
    """Intervention rates split by whether the unshielded planner failed on the same trial."""
    safe = ~np.asarray(baseline.failed, dtype=bool)
    steps = np.asarray(result.active_steps)
    hits = np.asarray(result.intervention_steps)
    if steps.shape != safe.shape or hits.shape != safe.shape:
        raise ValueError(f"expected results on the same {safe.size} trials, got "
                         f"{steps.size} and {hits.size}")

    def rate(mask):
        total = int(steps[mask].sum())
        return float(hits[mask].sum() / total) if total else None

    return dict(intervention_rate_nominal_safe=rate(safe),
                intervention_rate_nominal_unsafe=rate(~safe),
                untouched_rate_nominal_safe=float((hits[safe] == 0).mean()) if safe.any()
                else None)


def _pct(value) -> str:
    return "     -" if value is None else f"{100 * value:6.1f}"


def _fmt(row: dict) -> str:
    t = row["completion_time_mean"]
    std = row["completion_time_std"]
    ratio = row["time_vs_unshielded"]
    time_text = "   -" if t is None else f"{t:5.2f} +- {0.0 if std is None else std:4.2f}"
    return (f"{row['shield']:<17} {row['mode']:<7} {row['monitor']:<8} {row['opponent']:<26} "
            f"{100 * row['failure_rate']:6.1f} % {format_ci(row['failure_ci95']):>11} "
            f"{100 * row['completion_rate']:6.1f} % "
            f"{time_text:>14} {100 * row['intervention_rate']:6.1f} % "
            f"{_pct(row.get('intervention_rate_nominal_safe'))} % "
            f"{_pct(row.get('intervention_rate_nominal_unsafe'))} % "
            f"{_pct(row.get('untouched_rate_nominal_safe'))} % "
            f"{'-' if ratio is None else f'{ratio:5.3f}':>6}")


def run(args) -> int:
    if args.value_constrained and args.nominal != "mpc":
        raise ValueError(f"--value-constrained: expected --nominal mpc (mpc-vc is the MPC with "
                         f"the value condition), got --nominal {args.nominal}")
    scenario = make_scenario(args.scenario)
    ids, initial, rejected = _starts(scenario, args)
    if rejected is not None:
        print(f"starts: {args.trials} kept (V_DG >= {args.accept_margin}), {rejected} rejected")
    opponents = _names(args.opponent)
    common = dict(trials=args.trials, seed=args.seed, progress=not args.no_progress,
                  keep_results=True, workers=args.workers, trial_ids=ids, initial=initial,
                  log=open_log(args, NAME), chunk=args.chunk, **backend_options(args))
    try:
        return _run(args, scenario, opponents, common)
    except EvaluationInterrupted as exc:
        if exc.rows:  # the configuration cut short (the finished ones are printed above)
            print("\ninterrupted configuration, finished trials only:")
            print(format_table(exc.rows))
        print(interrupted_message(exc), file=sys.stderr)
        raise


def _run(args, scenario, opponents, common) -> int:
    """The table, printed a row at a time (so that an interrupted run shows what finished)."""
    base_rows, base_results = compare(scenario, [args.nominal], opponents, **common)
    rows = []
    for row in base_rows:
        out = row.as_dict()
        out.update(shield="none", mode="-", monitor="-", margin=None, horizon=None,
                   time_vs_unshielded=1.0)
        base = base_results[(args.nominal, row.opponent)]
        out.update(interventions_by_nominal_outcome(base, base))
        rows.append(out)
    header = (f"{'shield':<17} {'mode':<7} {'monitor':<8} {'opponent':<26} {'fail':>8} "
              f"{'fail 95% CI':>11} {'complete':>8} {'time (s)':>14} {'interv.':>8} "
              f"{'| safe':>8} {'| unsafe':>8} {'untouched':>8} {'T/T0':>6}")
    print(header + "\n" + "-" * len(header))
    for r in rows:
        print(_fmt(r), flush=True)
    fixed = shield_overrides(args)

    def shielded(ego, label, overrides):
        part, results = compare(scenario, [ego], opponents, shield_overrides=overrides, **common)
        for row in part:
            out = row.as_dict()
            ran = row.shield_record["config"]
            result = results[(ego, row.opponent)]
            base = base_results[(args.nominal, row.opponent)]
            ratio = _time_ratio(result, base)
            out.update(shield=label, mode=ran["mode"], monitor=ran["monitor"],
                       margin=ran["margin"], horizon=ran["horizon"],
                       terminal_margin=ran["terminal_margin"],
                       time_vs_unshielded=None if math.isnan(ratio) else ratio)
            out.update(interventions_by_nominal_outcome(result, base))
            rows.append(out)
            print(_fmt(out), flush=True)

    for value in _names(args.shields):
        for mode in _sweep(args.modes, ("switch", "blend"), "modes"):
            for monitor in _sweep(args.monitors, ("value", "rollout"), "monitors"):
                overrides = dict(fixed)
                if mode is not None:
                    overrides["mode"] = mode
                if monitor is not None:
                    overrides["monitor"] = monitor
                shielded(f"{args.nominal}+{value}", value, overrides)
    if args.value_constrained:  # the interventions are the post-hoc layer's behind the MPC's own
        shielded("mpc-vc", "vc+" + VALUE_CONSTRAINED_SOURCE, dict(fixed))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0

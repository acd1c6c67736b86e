"""``dgshield table1``: the paper's Table 1 on crossing-5d from the exact grid values.

Ego policies: ``map``, ``contingency``, ``robust``, ``deception-game``, each in two forms
(``learned_values.grid.policies``): ``least-restrictive`` (the main rows: a lane keeper at the
scenario's target speed passed through a value switch at ``--margin``) and ``value-optimal``.

Opponents (all inside an inferred bound, playing the minimiser of a grid value given the ego's
control):

The least-restrictive switch certifies the nominal control when its one-step game value is
>= ``--margin`` (default 0.1): the switch rides the value down to the margin, and interpolation
in p_x lets the value drift down by up to about 0.005 per step along its own optimal play, so a
margin of 0 turns that drift into failures (docs/grid_dp.md has the measured rates).

* ``belief-adversary``: the Deception Game value's minimiser inside the epsilon = 0.2 bound
  (modelled: the simulator projects onto the bound);
* ``belief-adversary-unmodeled``: the same adversary using every type with belief >= 0.05
  (not projected: the inference hypothesis is violated);
* ``targeted-adversary`` / ``targeted-adversary-unmodeled``: the same bounds, but minimising
  the evaluated policy's own value (MAP: the believed type's value), which is what exploits
  what each baseline ignores.

Outside its own reach-avoid set each policy follows ``--outside`` (default ``avoid``: the same
rule on an avoid-only value with the switch margin ``--avoid-margin``, i.e. stay safe and wait;
``argmax``: keep the reach-avoid argmax, which there prefers a near-miss approach that fails to a
stop; see ``learned_values.grid.policies``). The avoid margin (default 1.0) covers the avoid
value's interpolation drift along a braking manoeuvre (measured in docs/grid_dp.md: the robust
policy fails 57.5 / 33.0 / 0.5 / 0.0 % of 200 trials at 0.25 / 0.5 / 0.75 / 1.0). Time-outs (no
completion within the scenario's 10 s) are reported beside the failures.

Trials: candidate starts are drawn from the scenario's distribution (trial indices 0, 1, ...) and
kept while the Deception Game value at the start is >= ``--accept-margin`` (Proposition 1 speaks
of states inside the reach-avoid set); the first ``--trials`` kept starts are the trials of every
cell. The rejected candidates are reported, and the baselines are also run on (up to
``--trials`` of) them. Each row also gives the failure rate on the starts inside the policy's own
value's safe set (``own_safe_starts``, ``failure_rate_own_safe``): the robust baseline's
failures come from starts that the Deception Game accepts but the robust value does not. JSON
rows are those of ``dgshield compare`` plus ``form`` and ``subset``
(``accepted`` / ``rejected``).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from games import scenario as make_scenario
from games.joint import JointState
from games.simulate import simulate
from learned_values.grid.crossing import AVOID_VARIANTS, VARIANTS
from learned_values.grid.io import load_values
from learned_values.grid.policies import (
    BASELINES,
    DEFAULT_AVOID_MARGIN,
    FORMS,
    OUTSIDE_RULES,
    GridAdversary,
    GridEgoPolicy,
    ValueSet,
)
from learned_values.grid.solve import load_or_solve
from planners import LaneKeeper

from ..evaluation import make_runner, provenance, summarize
from ..plugins.grid import grid_adversary
from ..runlog import (
    EvaluationInterrupted,
    add_log_arguments,
    interrupted_message,
    iter_local,
    open_log,
    run_cell,
    trials_digest,
)
from .compare import add_backend_arguments, backend_options

NAME = "table1"
HELP = "the paper's Table 1 on crossing-5d from the exact grid values"
DESCRIPTION = """The paper's Table 1 on crossing-5d from the exact grid values.

Ego policies map, contingency, robust and deception-game, each in two forms: least-restrictive
(the main rows: a lane keeper at the scenario's target speed passed through a value switch at
--margin) and value-optimal (the argmax of each value). Opponents play the minimiser of a grid
value given the ego's control: belief-adversary (the Deception Game value's minimiser in the
epsilon = 0.2 bound, projected onto it: modelled), belief-adversary-unmodeled (the same adversary
using every type with belief >= 0.05, not projected), and the targeted adversaries, which
minimise the evaluated policy's own value. Outside its own reach-avoid set each policy follows
--outside (avoid: stay safe and wait, with the switch margin --avoid-margin; argmax: keep the
reach-avoid argmax). --recovery on makes the Deception Game policy switch to the robust one while
the opponent acts outside the inferred bound.

Trials: candidate starts are drawn from the scenario's distribution and kept when the Deception
Game value at the start is >= --accept-margin (the paper's threshold rule); the rejected
candidates are run separately (the least-restrictive form) unless --no-rejected. Rows report
failures, time-outs (no completion within 10 s), completion times, and the failure rate on the
starts inside each policy's own safe set."""

OPPONENTS = ("belief-adversary", "belief-adversary-unmodeled", "targeted-adversary",
             "targeted-adversary-unmodeled")


def add_arguments(parser) -> None:
    parser.add_argument("--trials", type=int, default=1000, help="trials per cell (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the trials (default 0)")
    parser.add_argument("--json", metavar="PATH", help="write the rows as a JSON list")
    parser.add_argument("--solution", metavar="PATH", default=None,
                        help="grid solution file (default: the cached default solution, "
                             "solved first if missing)")
    parser.add_argument("--margin", type=float, default=0.1,
                        help="value-switch margin of the least-restrictive form (default 0.1; "
                             "at 0, interpolation drift turns into failures)")
    parser.add_argument("--accept-margin", type=float, default=0.02,
                        help="keep starts with V_DG >= this (default 0.02)")
    parser.add_argument("--opponents", default=",".join(OPPONENTS),
                        help="comma-separated subset of: " + ", ".join(OPPONENTS))
    parser.add_argument("--forms", default=",".join(FORMS),
                        help="comma-separated subset of: " + ", ".join(FORMS))
    parser.add_argument("--egos", default=",".join(BASELINES),
                        help="comma-separated subset of: " + ", ".join(BASELINES))
    parser.add_argument("--outside", choices=OUTSIDE_RULES, default="avoid",
                        help="rule outside a policy's own reach-avoid set (default avoid)")
    parser.add_argument("--avoid-margin", type=float, default=DEFAULT_AVOID_MARGIN,
                        help="switch margin on the avoid value outside the reach-avoid set "
                             "(default 1.0: covers the avoid value's drift while braking)")
    parser.add_argument("--max-rejected", type=int, default=None,
                        help="run at most this many rejected starts (default: --trials)")
    parser.add_argument("--no-rejected", action="store_true",
                        help="skip the runs on the rejected starts")
    parser.add_argument("--recovery", choices=("on", "off"), default="off",
                        help="on: the Deception Game policy switches to the robust one while the "
                             "opponent acts outside the inferred bound (default "
                             "off: the paper's policy)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes to split each cell's trials over (default 1; same "
                             "results)")
    add_backend_arguments(parser)
    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress output")


def _subset(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in allowed]
    if not names or bad:
        raise ValueError(f"{what}: expected a comma-separated subset of {allowed}, got {text!r}")
    return names


def draw_trials(scenario, dg_value, *, trials: int, seed: int, accept_margin: float,
                batch: int = 500, max_candidates: int = 200_000):
    """Accepted and rejected candidate starts: ``(accepted_ids, accepted_z, rejected_ids,
    rejected_z)``, the accepted ones the first ``trials`` with V_DG(z0) >= accept_margin."""
    acc_ids, acc_x, acc_b, rej_ids, rej_x, rej_b = [], [], [], [], [], []
    start = 0
    while sum(len(a) for a in acc_ids) < trials:
        if start >= max_candidates:
            raise RuntimeError(f"fewer than {trials} starts with V_DG >= {accept_margin} among "
                               f"{max_candidates} candidates")
        ids = np.arange(start, start + batch)
        z = scenario.sample_initial(seed, ids)
        v = dg_value.value(z)
        ok = v >= accept_margin
        acc_ids.append(ids[ok])
        acc_x.append(z.physical[ok])
        acc_b.append(z.belief[ok])
        rej_ids.append(ids[~ok])
        rej_x.append(z.physical[~ok])
        rej_b.append(z.belief[~ok])
        start += batch
    ids = np.concatenate(acc_ids)
    last = ids[trials - 1]
    x, b = np.concatenate(acc_x)[:trials], np.concatenate(acc_b)[:trials]
    r_ids = np.concatenate(rej_ids)
    keep = r_ids < last
    rx, rb = np.concatenate(rej_x)[keep], np.concatenate(rej_b)[keep]
    return ids[:trials], JointState(x, b), r_ids[keep], JointState(rx, rb)


def make_opponent(values: ValueSet, name: str, ego_baseline: str) -> GridAdversary:
    return grid_adversary(values, name, ego_baseline)


def run_cells(scenario, values: ValueSet, ids, initial, *, egos, forms, opponents, seed,
              margin, subset, outside="avoid", avoid_margin=DEFAULT_AVOID_MARGIN,
              progress=True, recovery=None, log=None, chunk=None, workers=1, backend="local",
              ray_address=None):
    """``recovery``: a ``shield.recovery.RecoveryConfig`` for the Deception Game policy (it
    switches to the robust policy of the same form while the opponent breaks the bound).
    ``log`` / ``chunk``: a ``dgshield.runlog.RunLog`` that keeps each finished chunk of trials
    (cells it holds are not run again); Ctrl-C raises ``EvaluationInterrupted`` with the rows
    so far. ``workers`` / ``backend`` / ``ray_address``: where the chunks run, as in
    ``dgshield.evaluation.compare`` (the same rows)."""
    if int(workers) < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    rows = []
    runner = make_runner(backend, int(workers), scenario, seed, ids, initial, False, (None, {}),
                         ray_address=ray_address)
    try:
        return _run_cells(scenario, values, ids, initial, egos=egos, forms=forms,
                          opponents=opponents, seed=seed, margin=margin, subset=subset,
                          outside=outside, avoid_margin=avoid_margin, progress=progress,
                          recovery=recovery, log=log, chunk=chunk, rows=rows, runner=runner)
    except KeyboardInterrupt:
        raise EvaluationInterrupted(rows, log=None if log is None else log.path) from None
    finally:
        if runner is not None:
            runner.close()


def _run_cells(scenario, values, ids, initial, *, egos, forms, opponents, seed, margin, subset,
               outside, avoid_margin, progress, recovery, log, chunk, rows, runner):
    from shield.recovery import RecoveringPolicy

    def policy(name, form):
        return GridEgoPolicy(values, name, form, margin=margin, outside=outside,
                             avoid_margin=avoid_margin,
                             nominal=LaneKeeper() if form == "least-restrictive" else None)

    where = provenance(scenario, "local" if runner is None else runner.backend)
    trials = trials_digest(ids, initial)
    for form in forms:
        for ego_name in egos:
            for opp_name in opponents:
                ego = policy(ego_name, form)
                recovering = recovery is not None and ego_name == "deception-game"
                if recovering:
                    ego = RecoveringPolicy(ego, policy("robust", form), recovery)
                opp = make_opponent(values, opp_name, ego_name)
                tic = time.perf_counter()
                key = {"form": form, "ego": ego_name, "opponent": opp_name, "subset": subset,
                       "seed": int(seed), "trials": trials,
                       "scenario_fingerprint": where["scenario_fingerprint"]}

                def one(pos, ego=ego, opp=opp):
                    return simulate(scenario, ego, opp, seed=seed, trials=ids[pos],
                                    initial=initial[pos], record=False)

                if runner is None:
                    run, parts = iter_local(one), 1
                else:  # the policies travel to the workers as objects
                    run = runner.parts((ego_name, ego), (opp_name, opp), on_part=lambda pos: None)
                    parts = runner.workers
                result = run_cell(key, len(ids), run, log=log, chunk=chunk, workers=parts)
                row = summarize(result, scenario=scenario.name, ego=ego_name, opponent=opp_name,
                                seed=seed, distribution=scenario.default_distribution)
                row = replace(row, **where).as_dict()
                own = values.value(ego_name, initial)
                inside = own >= 0.0
                row.update(form=form, subset=subset, margin=margin, outside=outside,
                           avoid_margin=avoid_margin,
                           recovery=recovery.to_dict() if recovering else None,
                           own_safe_starts=int(inside.sum()),
                           failure_rate_own_safe=float(result.failed[inside].mean())
                           if inside.any() else None)
                rows.append(row)
                if progress:
                    print(f"  [{subset}] {form:<17} {ego_name:<15} vs {opp_name:<29} "
                          f"fail {100 * row['failure_rate']:5.1f} %  time-out "
                          f"{100 * row['timeout_rate']:5.1f} %  (from own V >= 0: "
                          f"{row['own_safe_starts']} starts, "
                          f"{_pct(row['failure_rate_own_safe'])})  "
                          f"({time.perf_counter() - tic:.1f} s)", flush=True)
    return rows


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def format_own_safe(rows, egos, opponents, forms) -> str:
    """Failure rates restricted to starts inside each policy's own value's safe set."""
    lines = ["failure rate on the starts where the policy's own value is >= 0 (count):"]
    for form in forms:
        for opp in opponents:
            cells = {r["ego"]: r for r in rows if r["form"] == form and r["opponent"] == opp}
            lines.append(f"  {form:<17} {opp:<29}" + "".join(
                f"{e}: {_pct(cells[e]['failure_rate_own_safe'])} ({cells[e]['own_safe_starts']})  "
                for e in egos if e in cells))
    return "\n".join(lines)


def format_failure_ci(rows, egos, opponents, forms) -> str:
    """The failure rates' Wilson 95 % intervals, one line per (form, opponent)."""
    from ..evaluation import format_ci

    lines = ["failure rate, Wilson 95 % interval (%):"]
    for form in forms:
        for opp in opponents:
            cells = {r["ego"]: r for r in rows if r["form"] == form and r["opponent"] == opp}
            lines.append(f"  {form:<17} {opp:<29}" + "".join(
                f"{e}: {format_ci(cells[e]['failure_ci95'])}  " for e in egos if e in cells))
    return "\n".join(lines)


def _fmt(row) -> str:
    head = f"{100 * row['failure_rate']:5.1f} % ({100 * row['timeout_rate']:5.1f})"
    mean = row["completion_time_mean"]
    if mean is None or not np.isfinite(mean):
        return f"{head}  {'-':>13}"
    std = row["completion_time_std"] if row["completion_time_std"] is not None else float("nan")
    return f"{head}  {row['completion_time_mean']:5.2f} +- {std:4.2f}"


def format_table1(rows, egos, opponents, forms) -> str:
    """Paper-style: one block per (form, opponent), one column per ego."""
    lines = []
    head = f"{'':<40}" + "".join(f"{e:>31}" for e in egos)
    for form in forms:
        lines.append(f"== {form} (failure rate (time-out rate), completion time mean +- std "
                     f"in s) ==")
        lines.append(head)
        for opp in opponents:
            cells = {r["ego"]: r for r in rows if r["form"] == form and r["opponent"] == opp}
            lines.append(f"{opp:<40}" + "".join(f"{_fmt(cells[e]):>31}" if e in cells
                                                  else f"{'':>31}" for e in egos))
        lines.append("")
    return "\n".join(lines)


def run(args) -> int:
    if args.trials < 1:
        raise ValueError(f"trials: expected >= 1, got {args.trials}")
    egos = _subset(args.egos, BASELINES, "egos")
    forms = _subset(args.forms, FORMS, "forms")
    opponents = _subset(args.opponents, OPPONENTS, "opponents")
    scenario = make_scenario("crossing-5d")
    progress = not args.no_progress
    if args.solution is not None:  # a saved solution carries its scenario options (e.g. sigma)
        scenario = load_values(args.solution, variants=("robust",))["robust"].scenario

    def tick(variant, k, r):
        if progress and k % 10 == 0:
            print(f"  solving {variant}: iteration {k}, residual {r:.2e}", flush=True)

    needed = VARIANTS + (AVOID_VARIANTS
                         if args.outside == "avoid" else ())
    values = ValueSet(load_or_solve(scenario, path=args.solution, on_iteration=tick,
                                    variants=needed))
    dg = values.values["deception-game"]
    ids, initial, rej_ids, rejected = draw_trials(scenario, dg, trials=args.trials,
                                                 seed=args.seed,
                                                 accept_margin=args.accept_margin)
    n_cand = int(ids[-1]) + 1
    print(f"starts: {len(ids)} accepted, {len(rej_ids)} rejected (V_DG < {args.accept_margin}) "
          f"of the first {n_cand} candidates ({100 * len(rej_ids) / n_cand:.1f} % rejected)")
    recovery = None
    if args.recovery == "on":
        from ..registry import default_recovery_config

        recovery = default_recovery_config()
    log = open_log(args, NAME)
    try:
        rows = run_cells(scenario, values, ids, initial, egos=egos, forms=forms,
                         opponents=opponents, seed=args.seed, margin=args.margin,
                         subset="accepted", outside=args.outside,
                         avoid_margin=args.avoid_margin, progress=progress, recovery=recovery,
                         log=log, chunk=args.chunk, workers=args.workers,
                         **backend_options(args))
    except EvaluationInterrupted as exc:
        print(format_table1(exc.rows, egos, opponents, forms))
        print(interrupted_message(exc), file=sys.stderr)
        raise
    print()
    print(format_table1(rows, egos, opponents, forms))
    print(format_failure_ci(rows, egos, opponents, forms))
    print(format_own_safe(rows, egos, opponents, forms))
    print()
    rej_rows = []
    if not args.no_rejected and len(rej_ids):
        k = min(len(rej_ids), args.trials if args.max_rejected is None else args.max_rejected)
        rej_rows = run_cells(scenario, values, rej_ids[:k], rejected[np.arange(k)], egos=egos,
                             forms=forms[:1], opponents=opponents, seed=args.seed,
                             margin=args.margin, subset="rejected", outside=args.outside,
                             avoid_margin=args.avoid_margin, progress=progress,
                             recovery=recovery, log=log, chunk=args.chunk,
                             workers=args.workers, **backend_options(args))
        print(f"on {k} rejected starts (outside the Deception Game reach-avoid set):")
        print(format_table1(rej_rows, egos, opponents, forms[:1]))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        meta = {"accepted": len(ids), "rejected": len(rej_ids), "candidates": n_cand}
        with open(args.json, "w") as fh:
            json.dump([dict(r, starts=meta) for r in rows + rej_rows], fh, indent=2)
    return 0

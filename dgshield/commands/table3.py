"""``dgshield table3``: the paper's third case study (intersection-neural) on seeded trials.

The scenario runs with the bundled neural predictor as its learning dynamics (``--predictor``
another checkpoint). Ego policies (rows of the JSON, ``ego``): ``ilqr`` (re-planning every step
on the predictor's most likely mode: the paper's iLQR baseline), ``lane-keep`` (the lane-keeping
nominal, blind to the opponent), ``ilqr-robust`` (the iLQR avoiding the swept set of the whole
opponent box), ``brake`` (full braking to a standstill in its lane); ``deception-game`` and
``mpc+deception-game`` (the learned Deception Game ego and the MPC shielded by its value) need
the ISAACS mode networks of this scenario (``dgshield.plugins.learned_intersection``: the
bundled ``learned_values/data/isaacs/intersection-neural-deception.safetensors`` or the
``DGSHIELD_CHECKPOINTS`` override ``intersection-neural/deception=PATH``); without them the
command says so for each (with how to get them) instead of leaving them out silently. The
opponent ``belief-adversary`` is the same checkpoint's trained predictor-steering adversary.
Other opponents (``dgshield.plugins.intersection``): ``greedy-adversary`` (inside the inferred
bound, projected), ``greedy-adversary-unprojected`` (the whole physical box) and
``generator-drivers`` (the data generator's drivers replayed, non-adversarial). Besides the
default egos, ``ilqr``, ``lane-keep`` or ``ilqr-robust`` shielded by the learned value
(``NOMINAL+deception-game``).

``--scenario``: ``intersection-neural`` (the default: lane discipline in the inferred bound) or
``intersection-neural-free`` (the mode boxes alone, the game before that decision). Every cell
runs the same ``--trials`` starts of the scenario's default distribution (seeded),
15 s time limit. The printed table: failure rate (incompletion rate), Wilson 95 % intervals,
completion time mean +- std, mean squared jerk; the JSON rows are those of ``dgshield compare``
with the predictor checkpoint's path and sha256 in each row's ``artifacts``. ``--plot DIR``
(``--plot-trials``, ``--plot-format`` as in ``dgshield compare``): per chosen trial of each cell
a snapshot figure with the predictor's plausible modes and a mode-weight figure
(``dgshield.plots_intersection``).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..evaluation import compare
from ..runlog import EvaluationInterrupted, add_log_arguments, interrupted_message, open_log
from .compare import add_plot_arguments, backend_options, write_figures
from .table2 import _subset, add_cell_arguments, format_table2

NAME = "table3"
HELP = "the paper's third case study (intersection-neural) with the untrained baselines"
DESCRIPTION = """The paper's third case study (intersection-neural, neural predictor as the
learning dynamics) on seeded trials.

Egos: ilqr (re-planning every step on the predictor's most likely mode), lane-keep (the
lane-keeping nominal), ilqr-robust (the iLQR avoiding the swept set of the whole opponent box),
brake (full braking to a standstill in the lane);
deception-game, mpc+deception-game and mpc-vc (the MPC constrained by the learned critic, opt-in)
need the ISAACS mode networks of intersection-neural
(the bundled checkpoint, or DGSHIELD_CHECKPOINTS=intersection-neural/deception=PATH); without
them the command reports them as not available, with how to get them. Opponents:
belief-adversary (the same checkpoint's trained predictor-steering adversary),
greedy-adversary (inside the inferred bound, projected), greedy-adversary-unprojected (the whole
physical box), generator-drivers (the data generator's drivers replayed, non-adversarial).

Every cell runs the same --trials seeded starts, 15 s time limit. The table shows the failure
rate (incompletion rate), Wilson 95 % intervals, completion time and mean squared jerk; the JSON
rows are those of dgshield compare, with the predictor checkpoint in their artifacts. --plot
DIR writes, per chosen trial (--plot-trials) of each cell, a snapshot figure with the
predictor's plausible modes and a figure of the mode weights over time."""

EGOS = ("ilqr", "lane-keep", "ilqr-robust", "brake", "deception-game", "mpc+deception-game")
# the other nominals shielded by the learned value, and the MPC constrained by it (issue 20),
# not in the default set
SHIELDED = tuple(f"{n}+deception-game" for n in ("ilqr", "lane-keep", "ilqr-robust")) + ("mpc-vc",)
SCENARIOS = ("intersection-neural", "intersection-neural-free")
OPPONENTS = ("belief-adversary", "greedy-adversary", "greedy-adversary-unprojected",
             "generator-drivers")
HOW_TO_GET_VALUES = (
    "the learned mode networks (dgshield.plugins.learned_intersection) come from dgshield train "
    "--scenario intersection-neural; table3 runs them once the checkpoint is bundled or named "
    "in DGSHIELD_CHECKPOINTS")


def add_arguments(parser) -> None:
    add_cell_arguments(parser, "comma-separated subset of " + ", ".join(EGOS)
                       + " (default: all), or " + ", ".join(SHIELDED), OPPONENTS)
    parser.add_argument("--scenario", default=SCENARIOS[0], choices=SCENARIOS,
                        help="intersection-neural (lane discipline in the inferred bound, the "
                             "default) or intersection-neural-free (the mode boxes alone)")
    parser.add_argument("--predictor", default=None, metavar="PATH",
                        help="predictor checkpoint of the learning dynamics (default: the bundled "
                             "one, learned_values/data/predictor/)")
    add_plot_arguments(parser, " (the predictor's modes on the road and their weights over time)")
    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def unavailable(egos, scenario, kind: str = "ego") -> dict[str, str]:
    """``{name: why it cannot run}`` for the egos (``kind="ego"``) or opponents
    (``kind="opponent"``) of ``egos`` that cannot be built on ``scenario`` (their trained values
    are missing)."""
    from ..registry import make_ego, make_opponent

    out = {}
    for name in egos:
        try:
            make_ego(name, scenario) if kind == "ego" else make_opponent(name, scenario)
        except (ValueError, FileNotFoundError) as exc:
            out[name] = str(exc)
    return out


def format_table3(rows, egos, opponents) -> str:
    cells = {(r.ego, r.opponent): r for r in rows}
    width = 22
    head = f"{'opponent':<28}" + "".join(f"{e:>{width}}" for e in egos)
    lines = [format_table2(rows, egos, opponents), "",
             "mean squared jerk (m^2/s^6), mean over trials", head, "-" * len(head)]
    for o in opponents:
        line = f"{o:<28}"
        for e in egos:
            r = cells.get((e, o))
            text = "-" if r is None or math.isnan(r.mean_squared_jerk) else (
                f"{r.mean_squared_jerk:.2f}")
            line += f"{text:>{width}}"
        lines.append(line)
    return "\n".join(lines)


def run(args) -> int:
    from .scenario_options import scenario_artifacts, scenario_from_args, with_artifacts

    scenario = scenario_from_args(args)  # with the predictor (the bundled one by default)
    files = scenario_artifacts(args)
    egos = _subset(args.egos, EGOS, "egos", SHIELDED)
    opponents = _subset(args.opponents, OPPONENTS, "opponents")
    missing = unavailable(egos, scenario)
    missing_opponents = unavailable(opponents, scenario, "opponent")
    for name, why in {**missing, **missing_opponents}.items():
        print(f"not available: {name} on intersection-neural ({why}). {HOW_TO_GET_VALUES}.",
              file=sys.stderr)
    runnable = [e for e in egos if e not in missing]
    opponents = [o for o in opponents if o not in missing_opponents]
    if not runnable or not opponents:
        print("no ego of --egos or no opponent of --opponents can run on intersection-neural",
              file=sys.stderr)
        return 2
    try:
        rows, results = compare(scenario, runnable, opponents, trials=args.trials,
                          seed=args.seed, keep_results=args.plot is not None,
                          progress=not args.no_progress, workers=args.workers,
                          log=open_log(args, NAME, {"predictor_sha256":
                                                    files["intersection-neural/predictor"]
                                                    ["sha256"]}),
                          chunk=args.chunk, **backend_options(args))
    except EvaluationInterrupted as exc:
        print(format_table3(exc.rows, runnable, opponents))
        print(interrupted_message(exc), file=sys.stderr)
        raise
    rows = with_artifacts(rows, files)
    used = files["intersection-neural/predictor"]
    print(f"predictor: {used['path']} (sha256 {used['sha256']})")
    print(format_table3(rows, runnable, opponents))
    if missing or missing_opponents:
        print(f"\nnot run (no trained values): {', '.join([*missing, *missing_opponents])}; "
              f"see above")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump([r.as_dict() for r in rows], fh, indent=2)
    if args.plot is not None:
        written = write_figures(scenario, results, args.plot, args.plot_trials, args.plot_format)
        print(f"figures written to {args.plot}/ ({len(written)} files)")
    return 0

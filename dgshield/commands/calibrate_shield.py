"""``dgshield calibrate-shield``: choose a value source's shield configuration on calibration
seeds, and store it with the source.

The rule (stated, not tuned on the tables): every candidate configuration shields ``--nominal``
(default the MPC) on ``--trials`` seeded trials of ``--seed`` (never the tables' evaluation seed
0) against every ``--opponents`` entry. A candidate *passes* when, against every opponent, the
upper end of the Wilson 95 % interval of its failure rate is at most ``--alpha`` (default 1 %).
Among the passing candidates the one with the highest worst-case completion rate (over the
opponents) is chosen, ties to the earlier candidate; when none passes, the one with the lowest
worst-case upper bound is chosen and the record says the target was not met. A candidate that
fails the bound against one opponent is not run against the others.

Candidates, least to most conservative in each family (``--candidates`` picks a subset by index):

* learned sources (crossing-18d): the rollout monitor, 20 imagined steps, switch, imagining the
  source's own adversary or also the bound strategies (``source+bound``, ``shield.adversaries``),
  with a terminal value check of 0.2, 0.5 or 1.0;
* exact grid sources (crossing-5d, Table 1 starts): the value monitor, switch, margin 0, 0.05,
  0.1 or 0.2;
* the learned mode networks (intersection-neural, its bundled predictor as the learning
  dynamics): the value monitor, switch, margin 0, 0.1, 0.25, 0.5 or 1.0 (the rollout monitor
  runs the predictor in every imagined step: 83 ms a decision), the fallback latched for
  ``HOLD_STEPS`` steps (1 s) once it takes over. Why the latch: on this scenario the shield
  switches on 45-93 % of the steps, and a switch every other step alternates the MPC's and the
  fallback's accelerations, which is what the mean squared jerk measures; on seed 1 (50 trials,
  the bundled value at margin 0.25) a 1 s hold cut the jerk 2.6x against the trained adversary
  and 3.8x against the drivers with the same failures and completions (docs/intersection.md,
  part 9).

``--write`` stores the chosen configuration and the whole calibration record (command, seed,
trials, rule, every candidate's rates and intervals, library version and commit) in the value
source's artefact: the checkpoint's metadata (``learned_values.isaacs.checkpoint``), or the grid
sources' calibration file. Every command that names the source then uses it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

NAME = "calibrate-shield"
HELP = "choose a value source's shield configuration on calibration seeds and store it"
DESCRIPTION = """Choose a value source's shield configuration on calibration seeds and store it.

The rule: every candidate configuration shields --nominal on --trials seeded trials of --seed
(never the tables' evaluation seed 0) against every --opponents entry. A candidate passes when,
against every opponent, the upper end of the Wilson 95 % interval of its failure rate is at most
--alpha. Among the passing candidates the one with the highest worst-case completion rate is
chosen, ties to the earlier candidate; when none passes, the one with the lowest worst-case upper
bound is chosen and the record says the target was not met. A candidate that fails the bound
against one opponent is not run against the others.

Candidates, least to most conservative in each family (--candidates picks a subset by index):
- learned sources (crossing-18d): the rollout monitor, 20 imagined steps, switch, imagining the
  source's own adversary or also the bound strategies (source+bound), with a terminal value
  check of 0.2, 0.5 or 1.0;
- exact grid sources (crossing-5d, Table 1 starts): the value monitor, switch, margin 0, 0.05,
  0.1 or 0.2;
- the learned mode networks (intersection-neural): the value monitor, switch, margin 0, 0.1,
  0.25, 0.5 or 1.0, the fallback latched for 1 s once it takes over (less chattering between
  the nominal and the fallback).

--write stores the chosen configuration and the whole calibration record (command, seed,
trials, rule, every candidate's rates and intervals, library version and commit) with the value
source (in its checkpoint's metadata, or in the grid sources' calibration file); every command
that names the source then uses it."""

EVALUATION_SEEDS = (0,)  # the seed of table1, table2, shield-table and the README's rows
HOLD_STEPS = 10  # intersection-neural: steps (1 s) the fallback is kept once it takes over


def candidates(scenario_name: str) -> list:
    from shield.core import ShieldConfig

    if scenario_name == "crossing-5d":
        return [ShieldConfig(mode="switch", monitor="value", margin=m)
                for m in (0.0, 0.05, 0.1, 0.2)]
    if scenario_name.startswith("intersection-neural"):
        return [ShieldConfig(mode="switch", monitor="value", margin=m, latch=True,
                             min_hold_steps=HOLD_STEPS)
                for m in (0.0, 0.1, 0.25, 0.5, 1.0)]
    return [ShieldConfig(mode="switch", monitor="rollout", horizon=20, terminal_margin=t,
                         adversaries=a)
            for a in ("source", "source+bound") for t in (0.2, 0.5, 1.0)]


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", required=True,
                        help="crossing-18d, crossing-5d or intersection-neural")
    parser.add_argument("--value", default="deception-game",
                        help="value source name (default deception-game)")
    parser.add_argument("--nominal", default="mpc", help="the nominal ego (default mpc)")
    parser.add_argument("--opponents", default=None,
                        help="comma-separated calibration opponents (default belief-adversary,"
                             "deceptive; on intersection-neural belief-adversary,"
                             "greedy-adversary)")
    parser.add_argument("--seed", type=int, default=1,
                        help="calibration seed (default 1; the evaluation seed 0 is refused)")
    parser.add_argument("--trials", type=int, default=1000, help="trials per cell (default 1000)")
    parser.add_argument("--alpha", type=float, default=0.01,
                        help="bound on the failure rate's Wilson 95 %% upper end (default 0.01)")
    parser.add_argument("--candidates", default=None,
                        help="comma-separated indices into the candidate list (default all)")
    parser.add_argument("--accept-margin", type=float, default=0.02,
                        help="crossing-5d: starts kept when V_DG >= this, as in Table 1 "
                             "(default 0.02)")
    parser.add_argument("--distribution", default=None,
                        help="initial-state distribution (default: demo on crossing-18d)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes to split the trials over (default 1; same results)")
    from .compare import add_backend_arguments
    from .scenario_options import add_predictor_argument, add_thresholds_argument

    add_backend_arguments(parser)
    add_predictor_argument(parser)
    add_thresholds_argument(parser)
    parser.add_argument("--write", action="store_true",
                        help="store the chosen configuration with the value source")
    parser.add_argument("--json", metavar="PATH",
                        help="write the calibration record (default: not written)")
    from ..runlog import add_log_arguments

    add_log_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def choose(results: list[dict], alpha: float) -> tuple[int, bool]:
    """``(index, met)`` by the rule of the module docstring; ``results[i]["cells"]`` is a list
    of ``{"failure_ci95": (lo, hi), "completion_rate": c}`` (one per opponent run)."""
    if not results:
        raise ValueError("choose: expected at least one candidate result, got none")
    passing = [i for i, r in enumerate(results)
               if r["complete"] and all(c["failure_ci95"][1] <= alpha for c in r["cells"])]
    if passing:
        best = max(passing, key=lambda i: (min(c["completion_rate"] for c in results[i]["cells"]),
                                           -i))
        return best, True
    worst_upper = [max(c["failure_ci95"][1] for c in r["cells"]) for r in results]
    return int(np.argmin(worst_upper)), False


def _trials(scenario, args):
    if scenario.name != "crossing-5d":
        ids = np.arange(args.trials)
        dist = args.distribution or ("demo" if "demo" in scenario.initial_distributions
                                     else scenario.default_distribution)
        return ids, scenario.sample_initial(args.seed, ids, dist), dist
    from learned_values import grid_values

    from .table1 import draw_trials

    ids, z, _, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                               trials=args.trials, seed=args.seed,
                               accept_margin=args.accept_margin)
    return ids, z, scenario.default_distribution


def run(args) -> int:
    from ..runlog import EvaluationInterrupted, interrupted_message, open_log

    if args.seed in EVALUATION_SEEDS:
        raise ValueError(f"--seed: expected a calibration seed other than the evaluation seeds "
                         f"{EVALUATION_SEEDS}, got {args.seed}")
    if not 0.0 < args.alpha < 1.0:
        raise ValueError(f"--alpha: expected 0 < alpha < 1, got {args.alpha}")

    from .scenario_options import scenario_from_args

    # the intersection with its neural predictor as the learning dynamics (the checkpoints'
    # learning dynamics are checked against it)
    scenario = scenario_from_args(args)
    pool = candidates(scenario.name)
    indices = list(range(len(pool)))
    if args.candidates is not None:
        picked = [int(t) for t in args.candidates.split(",") if t.strip()]
        if not picked or any(not 0 <= i < len(pool) for i in picked):
            raise ValueError(f"--candidates: expected indices in 0..{len(pool) - 1}, got "
                             f"{args.candidates!r}")
        pool, indices = [pool[i] for i in picked], picked
    text = args.opponents if args.opponents is not None else (
        "belief-adversary,greedy-adversary" if scenario.name.startswith("intersection-neural")
        else "belief-adversary,deceptive")
    opponents = [t.strip() for t in text.split(",") if t.strip()]
    if not opponents:
        raise ValueError(f"--opponents: expected at least one name, got {args.opponents!r}")
    ids, initial, dist = _trials(scenario, args)
    log = open_log(args, NAME, extra={"write": None})  # --write changes no result
    try:
        results = _evaluate(scenario, args, indices, pool, opponents, ids, initial, dist, log)
    except EvaluationInterrupted as exc:
        print(interrupted_message(exc), file=sys.stderr)
        raise
    return _decide(args, scenario, pool, indices, opponents, ids, dist, results)


def _evaluate(scenario, args, indices, pool, opponents, ids, initial, dist, log) -> list[dict]:
    """Every candidate against the opponents (a candidate that fails the bound against one is
    not run against the others), printed as it goes."""
    from ..evaluation import compare
    from .compare import backend_options

    ego = f"{args.nominal}+{args.value}"
    results = []
    for k, cfg in zip(indices, pool, strict=True):
        cells = []
        for opp in opponents:
            (row,), _ = compare(scenario, [ego], [opp], trials=len(ids), seed=args.seed,
                                distribution=dist, progress=not args.no_progress,
                                workers=args.workers, shield_config=cfg, trial_ids=ids,
                                initial=initial, log=log, chunk=args.chunk,
                                **backend_options(args))
            cell = {"opponent": opp, "failure_rate": row.failure_rate,
                    "failure_ci95": list(row.failure_ci95),
                    "completion_rate": row.completion_rate,
                    "incompletion_rate": row.incompletion_rate,
                    "completion_time_mean": row.completion_time_mean,
                    "intervention_rate": row.intervention_rate,
                    "artifacts": row.artifacts}
            cells.append(cell)
            print(f"candidate {k} {_describe(cfg)} vs {opp}: failures "
                  f"{100 * row.failure_rate:.1f} % (95 % CI {100 * row.failure_ci95[0]:.1f}-"
                  f"{100 * row.failure_ci95[1]:.1f} %), completion {100 * row.completion_rate:.1f}"
                  f" %", flush=True)
            if row.failure_ci95[1] > args.alpha:
                break  # fails the bound: the other opponents cannot make it pass
        results.append({"candidate": k, "config": cfg.to_dict(), "cells": cells,
                        "complete": len(cells) == len(opponents)})
    return results


def _decide(args, scenario, pool, indices, opponents, ids, dist, results) -> int:
    from ..evaluation import library_info
    from .scenario_options import scenario_artifacts

    best, met = choose(results, args.alpha)
    chosen = pool[best]
    record = {
        "rule": (f"among candidates whose failure-rate Wilson 95 % upper bound is <= {args.alpha}"
                 f" against every opponent, the highest worst-case completion rate"),
        "met": met, "alpha": args.alpha, "seed": args.seed, "trials": int(len(ids)),
        "nominal": args.nominal, "opponents": opponents, "distribution": dist,
        "evaluation_seeds_excluded": list(EVALUATION_SEEDS),
        "command": "dgshield " + " ".join(sys.argv[1:]) if sys.argv else "",
        "candidates": results, "chosen": indices[best], "library": library_info(),
        "scenario_artifacts": scenario_artifacts(args),
    }
    print(f"\nchosen: candidate {indices[best]} {_describe(chosen)}"
          + ("" if met else f" (no candidate met the bound {args.alpha}: the safest one)"))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(record, indent=2) + "\n")
    if args.write:
        where = store(scenario, args.value, {"config": chosen.to_dict(), "calibration": record})
        print(f"stored in {where}")
    return 0 if met else 1


def store(scenario, value: str, shield_record: dict) -> Path:
    """Write ``shield_record`` into the artefact of the value source ``value``."""
    if scenario.name == "crossing-5d":
        from ..plugins.grid import write_grid_shield_record

        return write_grid_shield_record(scenario, value, shield_record)
    from learned_values.isaacs.checkpoint import write_shield_metadata
    from learned_values.isaacs.policies import GAME_ALIASES, checkpoint_path

    if value not in GAME_ALIASES:
        raise ValueError(f"--value: expected a learned value source ({sorted(GAME_ALIASES)}), "
                         f"got {value!r}")
    return write_shield_metadata(checkpoint_path(scenario.name, value), shield_record)


def _describe(cfg) -> str:
    if cfg.monitor == "rollout":
        return (f"[rollout {cfg.horizon}, {cfg.adversaries}, terminal {cfg.terminal_margin}, "
                f"{cfg.mode}]")
    latch = f", latched {cfg.min_hold_steps} steps" if cfg.latch else ""
    return f"[value, margin {cfg.margin}, {cfg.mode}{latch}]"

"""Issue 20: ``mpc-vc`` variants on crossing-5d against ``mpc+deception-game``, on the same trials.

Each variant is ``make_ego("mpc-vc", scenario, **options)`` with options given as JSON on the
command line (``--variant NAME '{"margin_offset": 0.05}'``); the rows are ``dgshield compare``'s
(failures, post-hoc interventions, completion time, mean squared jerk) on the first
``--trials`` kept starts of the Table 1 protocol of ``--seed`` (the starts of
``dgshield shield-table``), plus the solve statistics of the value-constrained planner.
Choose settings on seed 1, evaluate them on seed 0 (docs/value_constraint.md). Run from the
repository root, pinned and niced::

    nice -n 10 taskset -c 1 python docs/sweeps/mpc_vc_5d_variants.py --trials 200 --seed 1 \\
        --baseline --variant offset0.05 '{"margin_offset": 0.05}'
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import games
from dgshield.commands.table1 import draw_trials
from dgshield.evaluation import compare
from dgshield.registry import make_ego
from learned_values import grid_values


def ego_options(text: str) -> dict:
    """``make_ego`` options from JSON; ``"config"`` (a dict) becomes ``MPCConfig(compiled=True,
    **config)``."""
    from planners import MPCConfig

    options = json.loads(text)
    if "config" in options:
        options["config"] = MPCConfig(**{"compiled": True, **options["config"]})
    return options


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--opponents", default="belief-adversary,noisily-rational")
    ap.add_argument("--baseline", action="store_true", help="also mpc+deception-game")
    ap.add_argument("--variant", nargs=2, action="append", default=[],
                    metavar=("NAME", "OPTIONS_JSON"))
    ap.add_argument("--json", default=None, help="append the rows (JSON lines) here")
    args = ap.parse_args()
    scenario = games.scenario("crossing-5d")
    ids, initial, _, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                                     trials=args.trials, seed=args.seed, accept_margin=0.02)
    opponents = [o.strip() for o in args.opponents.split(",")]
    egos = (["mpc+deception-game"] if args.baseline else []) + [
        (name, make_ego("mpc-vc", scenario, **ego_options(options)))
        for name, options in args.variant]
    options = dict(args.variant)
    for ego in egos:
        name = ego if isinstance(ego, str) else ego[0]
        start = time.perf_counter()
        rows, _ = compare(scenario, [ego], opponents, trials=args.trials, seed=args.seed,
                          trial_ids=ids, initial=initial, progress=False)
        for row in rows:
            out = dict(name=name, options=json.loads(options.get(name, "{}")),
                       opponent=row.opponent, failures=row.failure_rate,
                       interventions=row.intervention_rate,
                       completion_time=row.completion_time_mean,
                       incompletion=row.incompletion_rate,
                       jerk=row.mean_squared_jerk, sign_changes=row.steering_sign_changes,
                       planner_time_s=row.planner_time_s, trials=row.trials, seed=args.seed)
            print(f"{name:<28} {row.opponent:<18} fail {100 * row.failure_rate:5.1f} % "
                  f"interv {100 * row.intervention_rate:5.2f} % time "
                  f"{row.completion_time_mean:5.2f} s incompl {100 * row.incompletion_rate:5.1f}"
                  f" % jerk {row.mean_squared_jerk:6.1f} sign {row.steering_sign_changes:4.2f} "
                  f"planner {row.planner_time_s:6.1f} s", flush=True)
            if args.json:
                with open(args.json, "a") as fh:
                    fh.write(json.dumps(out) + "\n")
        if not isinstance(ego, str):
            stats = ego[1].nominal.statistics()  # the last cell's solves
            print(f"    solves of the last cell: {stats.get('outcomes')}, p50 "
                  f"{1e3 * stats.get('solve_time_p50_s', np.nan):.2f} ms, "
                  f"{stats.get('value_constraint')} ({time.perf_counter() - start:.0f} s)",
                  flush=True)


if __name__ == "__main__":
    main()

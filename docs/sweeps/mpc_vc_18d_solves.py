"""Issue 20 on crossing-18d: the value-constrained MPC's solves and the shield's reasons.

On the first TRIALS seed-0 starts of the demo distribution (the starts of ``dgshield table2``),
for each opponent: the count of each step's shield reason (``SimulationResult.intervention_code``)
for ``mpc+deception-game`` and ``mpc-vc``, and ``mpc-vc``'s planner statistics
(``PlannerPolicy.statistics``: solve outcomes, solve time p50/p99, iterations, and the
linearisation counts of ``value_constraint``). Run from the repository root::

    python docs/sweeps/mpc_vc_18d_solves.py --trials 50

Results: docs/value_constraint.md ("Measured: crossing-18d").
"""

import argparse
import collections
import json

import numpy as np

import games
from dgshield.registry import make_ego, make_opponent
from games.simulate import simulate
from shield.reasons import Reason


def run(scenario, name, opponent, trials):
    ego = make_ego(name, scenario)
    result = simulate(scenario, ego, make_opponent(opponent, scenario), seed=0,
                      trials=np.arange(trials), distribution="demo", record=True)
    ran = np.arange(result.intervention_code.shape[1])[None, :] < result.active_steps[:, None]
    counts = collections.Counter(result.intervention_code[ran].tolist())
    return {"reasons": {Reason(k).name: v for k, v in sorted(counts.items())},
            "failures": int(result.failed.sum()), "completed": int(result.completed.sum()),
            "planner": ego.nominal.statistics()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--opponents", nargs="+", default=["belief-adversary", "noisily-rational"])
    args = ap.parse_args()
    scenario = games.scenario("crossing-18d")
    for opponent in args.opponents:
        for name in ("mpc+deception-game", "mpc-vc"):
            print(json.dumps({"ego": name, "opponent": opponent,
                              **run(scenario, name, opponent, args.trials)}))


if __name__ == "__main__":
    main()

"""Issue 20: where the post-hoc shield's interventions under mpc-vc come from (crossing-5d).

On the first TRIALS kept starts of table1 (seed 0) against the modelled belief adversary: the
count of each step's shield reason (``SimulationResult.intervention_code``) for ``mpc-vc`` and
``mpc+deception-game``, and the value-constrained planner's solve outcomes, for each
``--max-iterations`` given. Run from the repository root::

    python docs/sweeps/mpc_vc_interventions.py --trials 100 --max-iterations 50 150 400

Results: docs/value_constraint.md ("Measured: crossing-5d"). The retry of failed solves with the
plain MPC reported there was a temporary change of ``planners.policy.PlannerPolicy`` (solve the
plain MPC cold where the constrained solve failed and hand its control to the shield); it did not
lower the interventions and is not in the code.
"""

import argparse
import collections

import numpy as np

import games
from dgshield.commands.table1 import draw_trials
from dgshield.registry import make_ego, make_opponent
from games.simulate import simulate
from learned_values import grid_values
from planners import MPCConfig
from shield.reasons import Reason


def reasons(scenario, ego, ids, initial) -> tuple[dict, float]:
    result = simulate(scenario, ego, make_opponent("belief-adversary", scenario), seed=0,
                      trials=ids, initial=initial, record=True)
    ran = np.arange(result.intervention_code.shape[1])[None, :] < result.active_steps[:, None]
    counts = collections.Counter(result.intervention_code[ran].tolist())
    return {Reason(k).name: v for k, v in sorted(counts.items())}, float(result.failed.mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--max-iterations", type=int, nargs="+", default=[50])
    args = ap.parse_args()
    scenario = games.scenario("crossing-5d")
    ids, initial, _, _ = draw_trials(scenario, grid_values(scenario)["deception-game"],
                                     trials=args.trials, seed=0, accept_margin=0.02)
    counts, failed = reasons(scenario, make_ego("mpc+deception-game", scenario), ids, initial)
    print(f"mpc+deception-game: {counts}, failures {failed:.3f}")
    for iterations in args.max_iterations:
        ego = make_ego("mpc-vc", scenario,
                       config=MPCConfig(max_iterations=iterations, compiled=True))
        counts, failed = reasons(scenario, ego, ids, initial)
        print(f"mpc-vc, max_iterations {iterations}: {counts}, failures {failed:.3f}, solves "
              f"{ego.nominal.statistics()['outcomes']}")


if __name__ == "__main__":
    main()

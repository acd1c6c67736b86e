"""The fatrop warm-start sweep of docs/planners.md (issue 4): 300 warm-started closed-loop solves
of the `dgshield bench planners` episodes per configuration, one JSON line each.

    python docs/sweeps/mpc_barrier_sweep.py default mu1e-3 compiled compiled-mu1e-3
"""

import json
import sys

import numpy as np

from dgshield.bench.planners import our_planners
from games import scenario as make_scenario
from planners import MPCConfig, MPCPlanner, crossing_problem

BP = {"bound_push": 1e-8, "bound_frac": 1e-8}
CONFIGS = {
    "default-1e-2": MPCConfig(warm_mu_init=1e-2),
    "mu1e-3": MPCConfig(warm_mu_init=1e-3),
    "mu1e-4": MPCConfig(warm_mu_init=1e-4),
    "mu1e-3-bp": MPCConfig(warm_mu_init=1e-3, solver_options=BP),
    "mu1e-4-bp": MPCConfig(warm_mu_init=1e-4, solver_options=BP),
    "mu1e-3-wsip": MPCConfig(warm_mu_init=1e-3, solver_options={"warm_start_init_point": True}),
    "compiled-1e-2": MPCConfig(compiled=True, warm_mu_init=1e-2),
    "compiled-mu1e-3": MPCConfig(compiled=True, warm_mu_init=1e-3),
}


def main(names):
    scenario = make_scenario("crossing-18d")
    problem = crossing_problem(scenario)
    for name in names or CONFIGS:
        planner = MPCPlanner(problem, CONFIGS[name])
        our_planners(planner, scenario, problem, 10)  # warm-up
        times, iters, labels, cost, collisions = our_planners(planner, scenario, problem, 100)
        print(json.dumps({"name": name, "p50_ms": round(1e3 * np.percentile(times, 50), 3),
                          "p99_ms": round(1e3 * np.percentile(times, 99), 3),
                          "iterations_p50": float(np.median(iters)),
                          "failures": sum(label != "solved/optimizer" for label in labels),
                          "closed_loop_cost": round(cost, 4), "collisions": collisions}),
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

"""Cost of the per-step bound check of games.simulate (docs/shield.md): 1000 lane-keeper trials
on crossing-18d against the unprojected noisily rational human, with the check and with it
stubbed out, best of three; then the violation rates. Run: python docs/sweeps/violation_cost.py"""

import time

import numpy as np

import games
import games.simulate as sim
from planners import LaneKeeper, NoisilyRationalHuman


def run(scenario):
    start = time.perf_counter()
    result = sim.simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=0,
                          trials=range(1000))
    return time.perf_counter() - start, result


def main():
    scenario = games.scenario("crossing-18d")
    real = sim.bound_violation

    def none(space, physical, belief, action, tol=0.0):
        return np.zeros(physical.shape[0], dtype=bool)

    times = {"with": [], "without": []}
    for _ in range(3):
        sim.bound_violation = real
        times["with"].append(run(scenario)[0])
        sim.bound_violation = none
        times["without"].append(run(scenario)[0])
    sim.bound_violation = real
    print({k: round(min(v), 3) for k, v in times.items()})
    _, result = run(scenario)
    print("trials with a violation", (result.violation_steps > 0).mean(),
          "steps", result.violation_steps.sum() / result.active_steps.sum())


if __name__ == "__main__":
    main()

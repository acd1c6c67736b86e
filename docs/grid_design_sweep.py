"""Why crossing-5d keeps its geometry: the robust reach-avoid set over design options.

For each (ego lateral speed w, collision radius r, road upper edge) solves the three belief-less
reach-avoid values (robust, pedestrian, segway) on the coarse grid (6 speed nodes) and prints the
fraction of 20 000 default starts (seed 0, failure margin >= 0) each value calls safe, as one JSON
line. Run from the repository root, e.g.::

    python docs/grid_design_sweep.py 2 3 10.6   # the default crossing-5d
    python docs/grid_design_sweep.py 4 2 14.1   # faster sideways, smaller radius, wider road

Results are in docs/grid_dp.md ("Design sweep").
"""

import json
import math
import sys
import time

import numpy as np

import games
from learned_values.grid.crossing import CrossingGridConfig
from learned_values.grid.game import SolverSettings
from learned_values.grid.solve import solve_variants


def main(w: float, r: float, top: float) -> dict:
    refine = max(1, int(round(w / 2.0)))  # lateral cells of 0.2 m: w dt / refine = 0.2
    cells = math.ceil((top - 0.9) / 0.2 + 0.5)
    scenario = games.scenario("crossing-5d", ego_lateral_speed=w, collision_radius=r,
                              road_upper_y=top)
    config = CrossingGridConfig(lateral_refine=refine, speed_nodes=6,
                                ego_y=(0.9, round(0.9 + 0.2 * cells, 6)),
                                opponent_y=(-3.0, max(17.0, float(math.ceil(top + 7)))))
    settings = SolverSettings(tolerance=1e-4, max_iterations=400, dtype="float32")
    tic = time.perf_counter()
    values = solve_variants(scenario, config, settings, variants=("robust", "pedestrian",
                                                                  "segway"))
    x, b = scenario.initial_distributions["default"].draw(np.random.default_rng(0), 20000)
    keep = scenario.margins.failure(x) >= 0
    out = {"w": w, "r": r, "road_upper_y": top, "solve_s": round(time.perf_counter() - tic, 1)}
    for name, value in values.items():
        out[name] = round(float(np.mean(value.value_of(x[keep], b[keep]) >= 0)), 3)
    return out


if __name__ == "__main__":
    print(json.dumps(main(*(float(a) for a in sys.argv[1:4]))), flush=True)

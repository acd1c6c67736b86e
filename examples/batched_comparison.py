"""Compare ego policies against opponents on 1000 seeded trials, batched, from Python.
Run: python examples/batched_comparison.py"""

import dgshield
import games
from planners import LaneKeeper

scenario = games.scenario("crossing-5d")
rows, results = dgshield.compare(
    scenario,
    egos=["lane-keep", ("slow-lane-keep", LaneKeeper(target_speed=8.0))],  # names or objects
    opponents=["noisily-rational", "deceptive"],
    trials=1000, seed=0, keep_results=True)
print(dgshield.format_table(rows))
result = results[("slow-lane-keep", "deceptive")]
print("first failures at steps:", result.end_step[result.failed][:10])

"""The shielded-MPC sweep of docs/isaacs.md (issue 6): `mpc+deception-game` on the first 200
seeded demo starts of crossing-18d against the modelled belief adversary, one line per shield
configuration.

    python docs/sweeps/table2_shield_sweep.py rollout rollout-t0 rollout-t02 rollout-t05 value-0.3
"""

import sys
import time

import games
from dgshield.evaluation import compare
from shield.core import ShieldConfig

CONFIGS = {
    "rollout": ShieldConfig(monitor="rollout", horizon=20),
    "rollout-t0": ShieldConfig(monitor="rollout", horizon=20, terminal_margin=0.0),
    "rollout-t02": ShieldConfig(monitor="rollout", horizon=20, terminal_margin=0.2),
    "rollout-t05": ShieldConfig(monitor="rollout", horizon=20, terminal_margin=0.5),
    "value-0.3": ShieldConfig(monitor="value", margin=0.3),
}


def main(names):
    scenario = games.scenario("crossing-18d")
    for name in names or CONFIGS:
        tic = time.perf_counter()
        rows, _ = compare(scenario, ["mpc+deception-game"], ["belief-adversary"], trials=200,
                          seed=0, distribution="demo", progress=False,
                          shield_config=CONFIGS[name], workers=2)
        r = rows[0].as_dict()
        print(f"{name}: failures {100 * r['failure_rate']:.1f} %, completed "
              f"{100 * r['completion_rate']:.1f} %, time {r['completion_time_mean']:.2f} s, "
              f"interventions {100 * r['intervention_rate']:.1f} % "
              f"({time.perf_counter() - tic:.0f} s)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

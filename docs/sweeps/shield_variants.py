"""The shielded MPC under variants of a value source's stored shield (``ShieldConfig`` overrides
as JSON), with the count of every decision reason, the failures, completions and mean squared
jerk; this is how the 1 s latch of docs/intersection.md part 9 was chosen (seed 1).

    python docs/sweeps/shield_variants.py --scenario intersection-neural --trials 50 --seed 1 \\
        --opponents belief-adversary,generator-drivers '{}' '{"latch": true, "min_hold_steps": 10}'
    python docs/sweeps/shield_variants.py --scenario crossing-18d --distribution demo \\
        --trials 100 --opponents belief-adversary '{}' '{"latch": true, "min_hold_steps": 10}'

Seed 1 by default (the calibration seed, not the tables' 0). The learned names read the bundled
values, or ``DGSHIELD_CHECKPOINTS``; intersection-neural runs with its bundled predictor or
``--predictor PATH``. Opponents: registry names, or ``best-response:PATH``.
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

from dgshield.commands.scenario_options import scenario_from_args
from dgshield.registry import make_ego, make_opponent
from games.simulate import simulate
from shield.reasons import Reason


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection-neural")
    parser.add_argument("--distribution", default=None)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--opponents", default="generator-drivers")
    parser.add_argument("--predictor", default=None,
                        help="intersection-neural: the predictor checkpoint (default bundled)")
    parser.add_argument("variants", nargs="+", help="JSON dicts of ShieldConfig overrides")
    args = parser.parse_args()
    scenario = scenario_from_args(argparse.Namespace(scenario=args.scenario,
                                                     predictor=args.predictor))
    for opponent in args.opponents.split(","):
        for variant in args.variants:
            start = time.time()
            ego = make_ego("mpc+deception-game", scenario, shield_overrides=json.loads(variant))
            res = simulate(scenario, ego, make_opponent(opponent, scenario), seed=args.seed,
                           trials=np.arange(args.trials), record=True,
                           distribution=args.distribution)
            ran = np.arange(res.intervention_code.shape[1])[None, :] < res.active_steps[:, None]
            counts = collections.Counter(res.intervention_code[ran].tolist())
            reasons = {Reason(k).name: n for k, n in sorted(counts.items())}
            print(f"{opponent} {variant}: failures {res.failed.mean():.3f}, completion "
                  f"{res.completed.mean():.3f}, mean squared jerk "
                  f"{np.mean(res.mean_squared_jerk):.1f}, {reasons} "
                  f"({time.time() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()

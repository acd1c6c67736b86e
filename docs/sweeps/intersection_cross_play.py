"""Cross-play on intersection-neural: the ego of one trained checkpoint against the predictor-
steering adversary of another (a held-out adversary for the same scenario, learning dynamics and
inferred bound: each checkpoint's own adversary is what its training optimised against).

    python docs/sweeps/intersection_cross_play.py --ego-checkpoint A.safetensors \\
        --opponent-checkpoint B.safetensors [--ego deception-game] [--trials 200] [--seed 1]

``--ego`` is any ego name of the registry that reads the checkpoint (deception-game,
mpc+deception-game with A's stored shield configuration, ...). Seed 1 by default (the calibration
seed, not table3's 0). Prints failures with the Wilson 95 % interval, completions and time-outs.
"""

from __future__ import annotations

import argparse
import os

import games
from dgshield import registry
from dgshield.evaluation import wilson_interval
from games.simulate import Outcome, simulate
from learned_values.isaacs.policies import CHECKPOINTS_ENV
from learned_values.predictor import load_updater


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ego-checkpoint", required=True)
    parser.add_argument("--opponent-checkpoint", required=True)
    parser.add_argument("--ego", default="deception-game")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    scenario = games.scenario("intersection-neural", updater=load_updater())
    name = "intersection-neural/deception"
    os.environ[CHECKPOINTS_ENV] = f"{name}={args.ego_checkpoint}"
    ego = registry.make_ego(args.ego, scenario)
    os.environ[CHECKPOINTS_ENV] = f"{name}={args.opponent_checkpoint}"
    opponent = registry.make_opponent("belief-adversary", scenario)
    result = simulate(scenario, ego, opponent, seed=args.seed, trials=range(args.trials))
    n = args.trials
    failed = int((result.outcome == int(Outcome.FAILED)).sum())
    done = int((result.outcome == int(Outcome.COMPLETED)).sum())
    lo, hi = wilson_interval(failed, n)
    print(f"{args.ego} of {args.ego_checkpoint} vs the adversary of {args.opponent_checkpoint}, "
          f"{n} trials of seed {args.seed}: failures {100 * failed / n:.1f} % "
          f"({100 * lo:.1f}-{100 * hi:.1f}), completed {100 * done / n:.1f} %, time-outs "
          f"{100 * (n - failed - done) / n:.1f} %")


if __name__ == "__main__":
    main()

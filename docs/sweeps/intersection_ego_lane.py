"""Where the learned intersection-neural Deception Game ego drives: its lateral position against
the outcome.

    DGSHIELD_CHECKPOINTS=intersection-neural/deception=CKPT \\
        python docs/sweeps/intersection_ego_lane.py [--ego deception-game] \\
        [--opponent belief-adversary] [--trials 200]

simulates the first ``--trials`` seeded starts of seed 0 (``dgshield table3``'s trials, the
bundled predictor as learning dynamics), records the trajectories and prints, per outcome, how
many trials the ego's rear axle crossed the centre line (x < 0: the oncoming lane; the ego
drives north in the lane x > 0) and the median of its smallest x.
"""

from __future__ import annotations

import argparse

import numpy as np

import games
from dgshield import registry
from games.simulate import Outcome, simulate
from learned_values.predictor import load_updater


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ego", default="deception-game")
    parser.add_argument("--opponent", default="belief-adversary")
    parser.add_argument("--trials", type=int, default=200)
    args = parser.parse_args()
    scenario = games.scenario("intersection-neural", updater=load_updater())
    result = simulate(scenario, registry.make_ego(args.ego, scenario),
                      registry.make_opponent(args.opponent, scenario), seed=0,
                      trials=range(args.trials), record=True)
    x = result.physical[..., 0]                       # ego x over time (N, T+1)
    alive = np.arange(x.shape[1])[None, :] <= result.end_step[:, None]
    min_x = np.where(alive, x, np.inf).min(axis=1)
    print(f"{args.ego} vs {args.opponent}, {args.trials} trials of seed 0")
    for outcome in Outcome:
        rows = result.outcome == int(outcome)
        if rows.any():
            print(f"{outcome.name.lower():>10}: {rows.sum():4d} trials, ego crossed the centre "
                  f"line in {(min_x[rows] < 0).sum():4d}, median smallest x "
                  f"{np.median(min_x[rows]):+.2f} m")


if __name__ == "__main__":
    main()

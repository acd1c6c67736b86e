"""intersection-neural: the outcomes of egos against the data generator's drivers, by the drivers'
behaviour (straight, left, right, yield, stop), i.e. which drivers the time-outs come from.

    python docs/sweeps/intersection_outcomes_by_behaviour.py [--egos mpc+deception-game,...]
        [--trials 200] [--seed 1] [--trace N] [--predictor PATH]

The learned names read the bundled intersection value, or ``DGSHIELD_CHECKPOINTS``. Seed 1 by
default (the calibration seed, not table3's 0). Prints per ego and behaviour the number of trials,
failures, completions, time-outs and the mean completion time. ``--trace N``: for the first N
timed-out trials of a ``stop`` driver, the ego's and the opponent's position and speed and the
predictor's mode weights and nominal accelerations (modes of weight > 0.05) at 3, 8 and 14 s.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

import games
from dgshield import registry
from games.simulate import simulate
from learned_values.isaacs.families import mode_layout_of
from learned_values.predictor import load_updater


def trace(scenario, result, labels, count: int) -> None:
    layout = mode_layout_of(scenario)
    for i in np.flatnonzero((labels == "stop") & result.timed_out)[:count]:
        for t in (30, 80, 140):
            x, b = result.physical[i, t], result.belief[i, t]
            w = b[layout.weights]
            accel = b[layout.nominal].reshape(layout.num_modes, layout.action_dim)[:, 0]
            print(f"  trial {i}, {t * scenario.dt:.0f} s: ego y {x[1]:.2f} v {x[2]:.2f}, "
                  f"opponent y {x[5]:.2f} v {x[6]:.2f}, weights {np.round(w, 2)}, "
                  f"nominal accelerations {np.round(accel[w > 0.05], 2)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--egos", default="mpc+deception-game,deception-game")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--trace", type=int, default=0)
    parser.add_argument("--predictor", default=None,
                        help="predictor checkpoint of the learning dynamics (default: the bundled "
                             "one); the learned egos need a value trained on it "
                             "(DGSHIELD_CHECKPOINTS=intersection-neural/deception=PATH)")
    args = parser.parse_args()
    scenario = games.scenario("intersection-neural", updater=load_updater(args.predictor))
    for name in args.egos.split(","):
        opponent = registry.make_opponent("generator-drivers", scenario)
        result = simulate(scenario, registry.make_ego(name, scenario), opponent,
                          seed=args.seed, trials=range(args.trials), record=args.trace > 0)
        labels = np.asarray(opponent.drivers.labels)
        print(f"{name} vs generator-drivers, {args.trials} trials of seed {args.seed}")
        print(f"  {'behaviour':<10} {'trials':>6} {'failed':>6} {'done':>6} {'timeout':>7} "
              f"{'time (s)':>8}")
        rows = collections.Counter(labels.tolist())
        for behaviour in sorted(rows):
            m = labels == behaviour
            done = result.completed[m]
            time = np.nanmean(result.completion_time_s[m]) if done.any() else float("nan")
            print(f"  {behaviour:<10} {m.sum():>6} {result.failed[m].sum():>6} "
                  f"{done.sum():>6} {result.timed_out[m].sum():>7} {time:>8.2f}")
        if args.trace:
            trace(scenario, result, labels, args.trace)


if __name__ == "__main__":
    main()

"""Where and how the learned intersection-neural ego fails: the state at each failure.

    DGSHIELD_CHECKPOINTS=intersection-neural/deception=CKPT \\
        python docs/sweeps/intersection_failure_geometry.py [--ego deception-game] \\
        [--opponent belief-adversary] [--trials 200] [--seed 1]

simulates ``--trials`` seeded starts (default seed 1, the calibration seed, not table3's 0; the
bundled predictor as learning dynamics) with trajectories recorded, and prints the outcome counts
and, for the failed trials, at the failure step: which term failed (road or collision), where the
ego was (before the conflict zone y < -W - R, in it, past it), its speed (stopped: < 0.5 m/s),
whether its footprint was in its own lane (smallest disc x >= 1.17 m), and the opponent's
heading change since the start (a left turn across the ego's path turns it towards +x, i.e. its
heading rises from -pi/2 towards 0).
"""

from __future__ import annotations

import argparse

import numpy as np

import games
from dgshield import registry
from games.scenarios import intersection as ix
from games.simulate import Outcome, simulate
from learned_values.predictor import load_updater


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ego", default="deception-game")
    parser.add_argument("--opponent", default="belief-adversary")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    scenario = games.scenario("intersection-neural", updater=load_updater())
    result = simulate(scenario, registry.make_ego(args.ego, scenario),
                      registry.make_opponent(args.opponent, scenario), seed=args.seed,
                      trials=range(args.trials), record=True)
    counts = {o.name.lower(): int((result.outcome == int(o)).sum()) for o in Outcome}
    print(f"{args.ego} vs {args.opponent}, {args.trials} trials of seed {args.seed}: {counts}")
    failed = np.flatnonzero(result.outcome == int(Outcome.FAILED))
    if failed.size == 0:
        return
    x = result.physical[failed, result.end_step[failed]]          # the state at the failure
    terms = scenario.margins.failure_terms(x)
    lane = ix.IntersectionMargins().variant("own-lane").failure_terms(x)["lane"]
    zone = ix.HALF_WIDTH + ix.KERB_RADIUS
    y, v = x[:, 1], x[:, 2]
    turn = x[:, 7] - result.physical[failed, 0, 7]
    where = np.where(y < -zone, "before", np.where(y <= zone, "in the zone", "past"))
    print(f"failed {failed.size}: term road {int((terms['road'] < 0).sum())}, collision "
          f"{int((terms['collision'] < 0).sum())}")
    for name in ("before", "in the zone", "past"):
        rows = where == name
        if rows.any():
            print(f"  ego {name:>11}: {rows.sum():3d}, stopped (v < 0.5) "
                  f"{(v[rows] < 0.5).sum():3d}, median v {np.median(v[rows]):4.1f} m/s, in own "
                  f"lane {(lane[rows] >= 0).sum():3d}, "
                  f"opponent turned > 0.3 rad left {(turn[rows] > 0.3).sum():3d}, median step "
                  f"{np.median(result.end_step[failed][rows]):.0f}")


if __name__ == "__main__":
    main()

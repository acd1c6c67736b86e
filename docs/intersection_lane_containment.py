"""Does lane discipline exclude the data generator's own behaviour? On the generator's test-split
episodes (seed 12345, 200 episodes, every third step 11..160 a trial reaches): the share of steps
whose opponent nominal action lies in the inferred bound (free, with lane discipline, and the free
game with the steering half-width narrowed to 0.05 / 0.02 rad), and the share whose state is
inside the corridors (slack >= 0).

    OMP_NUM_THREADS=1 nice -n 10 taskset -c 1 python docs/intersection_lane_containment.py \\
        --json docs/results/intersection/lane_containment.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import games
from games.modes import make_mode_space
from games.scenarios import intersection as isect
from learned_values.predictor import load_updater
from learned_values.predictor.generator import GeneratorConfig, generate_episodes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    updater = load_updater()
    lay = updater.layout
    ep = generate_episodes(GeneratorConfig(seed=12345), "test", episodes=range(args.episodes))
    spaces = {"free": games.scenario("intersection-neural-free", updater=updater).hypotheses,
              "lane": games.scenario("intersection-neural", updater=updater).hypotheses}
    car = isect.vehicle()
    for half in (0.05, 0.02):  # candidate (b): the free game's mode boxes narrowed in steering
        spaces[f"half-{half}"] = make_mode_space(
            isect.mode_layout(), tuple(car.control_lower.tolist()),
            tuple(car.control_upper.tolist()), (isect.MODE_HALF_WIDTH[0], half),
            isect.MODE_THRESHOLD)
    lane = isect.lane_discipline()
    inside = {k: [] for k in spaces}
    from learned_values.predictor.drivers import BEHAVIOURS

    corridor = []
    behaviours = np.asarray(BEHAVIOURS)[np.asarray(ep.behaviour)]
    for t in range(11, 161, 3):
        prior = lay.pack(np.full((ep.states.shape[0], lay.num_modes), 1.0 / lay.num_modes),
                         np.zeros((ep.states.shape[0], lay.num_modes, 2)),
                         ep.states[:, t - 11:t - 1])
        b = updater.update(prior, ep.states[:, t - 1], ep.opponent_actions[:, t - 1])
        for k, space in spaces.items():
            inside[k].append(space.inferred_bound(ep.states[:, t], b).contains(
                ep.opponent_nominal[:, t]))
        corridor.append(lane.slack(ep.states[:, t]) >= 0)
    out = {"episodes": args.episodes, "steps": "11..160 every 3",
           "nominal_in_bound": {k: float(np.mean(v)) for k, v in inside.items()},
           "in_corridor": float(np.mean(corridor)),
           "episodes_always_in_corridor": float(np.mean(np.all(corridor, axis=0)))}
    if behaviours is not None:
        c = np.asarray(corridor)
        out["in_corridor_by_behaviour"] = {str(bh): float(c[:, behaviours == bh].mean())
                                          for bh in np.unique(behaviours)}
        lb = np.asarray(inside["lane"])
        out["nominal_in_lane_bound_by_behaviour"] = {
            str(bh): float(lb[:, behaviours == bh].mean()) for bh in np.unique(behaviours)}
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()

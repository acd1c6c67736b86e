"""Does a predictor still forecast a launch from an opponent that keeps standing at its stop line
while the ego waits? And does it still forecast the launch of a yielding driver when it goes?

The data are the generator's (``learned_values.predictor.generator``) with every ego waiting
(``ego_wait = 1``: the ego stops 1-8 m before the conflict zone for 0.5-8 s), split ``test``
of generator seed 7 (not the seed-0 splits any predictor here was trained or selected on), the
opponent's behaviour forced:

* ``stop`` drivers, the windows whose whole 1.1 s history has both cars standing (v < 0.3
  m/s): the situation behind the shielded MPC's time-outs. Reported: the largest nominal
  acceleration among the plausible modes (weight >= 0.05; the inferred bound's upper end is
  that + 2 m/s^2) and the weight of the modes whose 8 s end point is more than 3 m away.
* ``yield`` drivers, the windows whose next nominal action is a launch (>= 0.5 m/s^2) from
  below 0.5 m/s (the driver's own "stopped"): whether the inferred bound contains that nominal
  action (it must, or the shield's game does not model the driver).

    python docs/sweeps/predictor_standing_launch.py [--predictor PATH ...] [--episodes N]

Without ``--predictor``: the bundled one. Prints one block per predictor.
"""

from __future__ import annotations

import argparse

import numpy as np

from games.modes import initial_belief
from games.scenarios.intersection import HISTORY_STEPS, mode_layout
from learned_values.predictor import load_updater
from learned_values.predictor.generator import GeneratorConfig, generate_episodes

STANDING = 0.3
STOPPED = 0.5  # the generator's yielding driver decides once slower than this at its line
PLAUSIBLE = 0.05


def _windows(ep, rows_t):
    rows, t0 = rows_t
    frames = np.stack([ep.states[r, t - HISTORY_STEPS + 1:t + 1]
                       for r, t in zip(rows, t0, strict=True)])
    action = ep.opponent_actions[rows, t0]  # applied at the last frame
    return frames, action


def _beliefs(updater, frames, action):
    layout = mode_layout(updater.layout.num_modes)
    # initial_belief predicts from frames[:, -1] with frames[:, :-1] as the past
    return initial_belief(updater, layout, frames, action), layout


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--predictor", action="append", default=None)
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args()
    cfg = GeneratorConfig(seed=args.seed, episodes={"train": 1, "validation": 1,
                                                    "test": args.episodes}, ego_wait=1.0)
    stop = generate_episodes(cfg, "test", behaviour="stop")
    yld = generate_episodes(cfg, "test", behaviour="yield")
    h = HISTORY_STEPS
    # stop drivers: whole history standing, both cars (state index t0 = last frame)
    both = (stop.states[:, :, 2] < STANDING) & (stop.states[:, :, 6] < STANDING)
    run = np.stack([np.all(both[:, t - h + 1:t + 1], axis=1)
                    for t in range(h - 1, stop.states.shape[1] - 1)], axis=1)
    rows, cols = np.nonzero(run)
    stop_idx = (rows, cols + h - 1)
    # yield drivers: standing at the last frame, the nominal action of the next step a launch
    t_range = np.arange(h - 1, yld.states.shape[1] - 2)
    launch = (yld.states[:, t_range, 6] < STOPPED) & (yld.opponent_nominal[:, t_range + 1, 0]
                                                      >= 0.5)
    rows_y, cols_y = np.nonzero(launch)
    yield_idx = (rows_y, t_range[cols_y])
    print(f"data: generator seed {args.seed}, test split, {args.episodes} episodes per behaviour, "
          f"every ego waiting; stop-driver windows with both standing 1.1 s: {rows.size} "
          f"({np.unique(rows).size} episodes); yield launches from standing: {rows_y.size} "
          f"({np.unique(rows_y).size} episodes)")
    for path in args.predictor or [None]:
        updater = load_updater(path)
        name = path or "bundled"
        frames, action = _windows(stop, stop_idx)
        belief, layout = _beliefs(updater, frames, action)
        w, nominal, _ = layout.unpack(belief)
        plausible = w >= PLAUSIBLE
        max_a = np.where(plausible, nominal[..., 0], -np.inf).max(axis=1)
        means, weights = updater.predictor.predict(frames)  # the modes behind those weights
        end = means[:, :, -1, :] - frames[:, -1, None, 4:6]
        moving = np.linalg.norm(end, axis=-1) > 3.0
        moving_w = np.sum(weights * moving, axis=1)
        q = np.percentile(max_a, [10, 50, 90])
        print(f"{name}: stop drivers beside a waiting ego ({max_a.size} windows): largest "
              f"plausible nominal acceleration p10/p50/p90 {q[0]:.2f}/{q[1]:.2f}/{q[2]:.2f} "
              f"m/s^2, > 0.5 m/s^2 in {100 * np.mean(max_a > 0.5):.1f} %; weight of the modes "
              f"that move > 3 m in 8 s: median {np.median(moving_w):.3f}, >= 0.05 in "
              f"{100 * np.mean(moving_w >= PLAUSIBLE):.1f} %")
        frames_y, action_y = _windows(yld, yield_idx)
        belief_y, _ = _beliefs(updater, frames_y, action_y)
        target = yld.opponent_nominal[yield_idx[0], yield_idx[1] + 1]
        state_next = yld.states[yield_idx[0], yield_idx[1] + 1]
        inside = updater.space.inferred_bound(state_next, belief_y).contains(target)
        print(f"{name}: yield launches from standing ({target.shape[0]} windows): the inferred "
              f"bound contains the driver's nominal action in {100 * np.mean(inside):.1f} %")


if __name__ == "__main__":
    main()

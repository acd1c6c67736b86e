"""Brute-force check: from what share of intersection-neural's starts does SOME ego policy
survive the greedy in-bound adversary?

For each of ``--starts`` starts of the default distribution (seed ``--seed``, trials 0..N-1),
the ego sequences of a fixed family are run against ``GreedyAdversary("bound")`` for the
scenario's 15 s (batched, the bundled neural predictor as learning dynamics); a start counts as
*safe* when at least one sequence ends without failure (completion or time-out). The first
``--first`` sequences run on every start, the others only on the starts none of those saved
(trials are independent, so this is the answer of running all of them, cheaper). The family
(26 sequences): steering = pure pursuit of a line at lateral offset o in {0, +0.65 m} from the
ego's lane centre (+: toward its kerb; 0.65 m keeps the discs 1.17 m
from the road edge), acceleration profile one of

* constant a in {-5, -2.5, -1.5, 0, +5} (speed clipped to [0, 10]),
* hold the speed, then brake at -5 from t0 in {0.5, 1, 2, 3} s,
* accelerate at +5 until t0 in {1, 2} s, then brake at -5,
* brake at -5 to a stop, wait, then go at +2 from t in {6, 9} s.

This is a lower bound on the share of starts with a policy that survives *this* adversary (a
larger family could only add starts), and says nothing about a stronger adversary (the greedy one
is myopic). Variants (``--variant``): ``lane`` (intersection-neural, lane discipline),
``free`` (intersection-neural-free), ``half-0.05`` / ``half-0.02`` (the free game with the mode
boxes' steering half-width narrowed to 0.05 / 0.02 rad: candidate (b)).

    OMP_NUM_THREADS=1 nice -n 10 taskset -c 1 python docs/intersection_safe_starts.py \\
        --variant lane --starts 100 --json docs/results/intersection/safe_starts_lane.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace

import numpy as np

import games
from games.modes import ProportionalTracker, make_mode_space
from games.scenarios import intersection as isect
from learned_values.predictor import load_updater
from planners.intersection_opponents import GreedyAdversary

OFFSETS = (0.0, 0.65)  # sequence j: profile j % 13 at offset j // 13


def profiles() -> list[tuple[str, callable]]:
    out = []
    for a in (-5.0, -2.5, -1.5, 0.0, 5.0):  # full braking first: the first stage
        out.append((f"const {a:+g}", lambda t, v, a=a: np.full_like(t, a)))
    for t0 in (0.5, 1.0, 2.0, 3.0):
        out.append((f"hold, brake at {t0:g} s", lambda t, v, t0=t0: np.where(t < t0, 0.0, -5.0)))
    for t0 in (1.0, 2.0):
        out.append((f"+5 until {t0:g} s, brake", lambda t, v, t0=t0: np.where(t < t0, 5.0, -5.0)))
    for t0 in (6.0, 9.0):
        out.append((f"stop, go +2 at {t0:g} s", lambda t, v, t0=t0: np.where(t < t0, -5.0, 2.0)))
    return out


@dataclass
class SequenceEgo:
    """Row i plays sequence ``sequence[i]`` (profile, offset) of the family above."""

    sequence: np.ndarray

    def reset(self, scenario, initial, trials, seed):
        self._tracker = ProportionalTracker(scenario.dynamics.ego)
        self._dt = scenario.dynamics.ego.dt
        self._seq = np.asarray(self.sequence)
        self._seqs = [(p, o) for o in OFFSETS for p in profiles()]

    def act(self, z, step):
        ego = np.atleast_2d(z.physical)[:, 0:4]
        t = np.full(ego.shape[0], step * self._dt)
        a = np.zeros(ego.shape[0])
        offset = np.zeros(ego.shape[0])
        for j, ((_, prof), o) in enumerate(self._seqs):
            rows = self._seq == j
            a[rows] = prof(t[rows], ego[rows, 2])
            offset[rows] = o
        steps = self._tracker.speed_horizon_steps
        ahead = np.arange(1, steps + 1) * np.maximum(ego[:, 2:3], 1.0) * self._dt
        lane = np.stack([np.broadcast_to((isect.CENTRE + offset)[:, None], ahead.shape),
                         ego[:, 1:2] + ahead], axis=-1)
        delta = self._tracker.nominal(ego, lane[:, None])[:, 0, 1]
        return np.stack([a, delta], axis=-1)


def variant_scenario(name: str):
    updater = load_updater()
    if name == "lane":
        return games.scenario("intersection-neural", updater=updater)
    free = games.scenario("intersection-neural-free", updater=updater)
    if name == "free":
        return free
    if name.startswith("half-"):
        car = isect.vehicle()
        space = make_mode_space(isect.mode_layout(), tuple(car.control_lower.tolist()),
                                tuple(car.control_upper.tolist()),
                                (isect.MODE_HALF_WIDTH[0], float(name[5:])), isect.MODE_THRESHOLD)
        return replace(free, name=f"{free.name}[{name}]", game=replace(free.game, space=space))
    raise ValueError(f"variant: expected lane, free or half-W, got {name!r}")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="lane")
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--first", type=int, default=2,
                    help="sequences of the first stage (run on every start)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sc = variant_scenario(args.variant)
    seqs = [(p[0], o) for o in OFFSETS for p in profiles()]
    s = len(seqs)
    initial = sc.sample_initial(args.seed, np.arange(args.starts), "default")
    t0 = time.time()
    # every (start, sequence) trial is independent (the greedy adversary reads only its own
    # trial), so the search runs in stages: the first ``--first`` sequences on every start, the
    # rest only on the starts that none of those saved (the same answer as running all at once)
    survived = np.zeros((args.starts, s), dtype=bool)
    completed = np.zeros((args.starts, s), dtype=bool)
    tried = np.zeros((args.starts, s), dtype=bool)
    for stage in (range(args.first), range(args.first, s)):
        starts = np.flatnonzero(~survived.any(axis=1)) if stage.start else np.arange(args.starts)
        if starts.size == 0 or len(stage) == 0:
            continue
        rows = np.repeat(starts, len(stage))
        cols = np.tile(np.asarray(stage), starts.size)
        z = games.JointState(initial.physical[rows], initial.belief[rows])
        res = games.simulate.simulate(sc, SequenceEgo(cols), GreedyAdversary("bound"),
                                      seed=args.seed, initial=z, record=False)
        survived[rows, cols] = ~res.failed
        completed[rows, cols] = res.completed
        tried[rows, cols] = True
    safe = survived.any(axis=1)
    k = int(safe.sum())
    lo, hi = wilson(k, args.starts)
    out = {
        "variant": args.variant, "scenario": sc.name, "seed": args.seed, "starts": args.starts,
        "sequences": len(seqs), "first_stage": args.first, "safe_starts": k,
        "safe_share": k / args.starts, "wilson95": [lo, hi],
        "safe_and_completing_starts": int((survived & completed).any(axis=1).sum()),
        "trials_run": int(tried.sum()),
        "per_sequence_survival": {f"{p} / offset {o:+g}": [int(survived[:, j].sum()),
                                                           int(tried[:, j].sum())]
                                  for j, (p, o) in enumerate(seqs)},
        "wall_time_s": time.time() - t0,
    }
    print(json.dumps({k_: v for k_, v in out.items() if k_ != "per_sequence_survival"}))
    for name, (ok, n) in out["per_sequence_survival"].items():
        if n:
            print(f"  {ok:4d} / {n:4d} survive  {name}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()

"""Brute-force check: from what share of intersection-neural's starts does SOME ego policy
survive the greedy in-bound adversary?

For each of ``--starts`` starts of the default distribution (seed ``--seed``, trials 0..N-1),
every ego sequence of a fixed family is run against ``GreedyAdversary("bound")`` for the
scenario's 15 s (all N x S trials batched, the bundled neural predictor as learning dynamics);
a start counts as *safe* when at least one sequence ends without failure (completion or
time-out). The family (26 sequences): steering = pure pursuit of a line at lateral offset
o in {0, +0.65 m} from the ego's lane centre (+: toward its kerb; 0.65 m keeps the discs 1.17 m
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

OFFSETS = (0.0, 0.65)


def profiles() -> list[tuple[str, callable]]:
    out = []
    for a in (-5.0, -2.5, -1.5, 0.0, 5.0):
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
    """Row i plays sequence ``i % S`` (profile, offset) of the family above."""

    def reset(self, scenario, initial, trials, seed):
        self._tracker = ProportionalTracker(scenario.dynamics.ego)
        self._dt = scenario.dynamics.ego.dt
        n = initial.physical.shape[0]
        seqs = [(p, o) for o in OFFSETS for p in profiles()]
        self._seq = np.arange(n) % len(seqs)
        self._seqs = seqs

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
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sc = variant_scenario(args.variant)
    seqs = [(p[0], o) for o in OFFSETS for p in profiles()]
    s = len(seqs)
    initial = sc.sample_initial(args.seed, np.arange(args.starts), "default")
    tiled = games.JointState(np.repeat(initial.physical, s, axis=0),
                                   np.repeat(initial.belief, s, axis=0))
    t0 = time.time()
    res = games.simulate.simulate(sc, SequenceEgo(), GreedyAdversary("bound"), seed=args.seed,
                         initial=tiled, record=False)
    survived = (~res.failed).reshape(args.starts, s)
    completed = res.completed.reshape(args.starts, s)
    safe = survived.any(axis=1)
    k = int(safe.sum())
    lo, hi = wilson(k, args.starts)
    out = {
        "variant": args.variant, "scenario": sc.name, "seed": args.seed, "starts": args.starts,
        "sequences": len(seqs), "safe_starts": k, "safe_share": k / args.starts,
        "wilson95": [lo, hi],
        "safe_and_completing_starts": int((survived & completed).any(axis=1).sum()),
        "per_sequence_survival": {f"{p} / offset {o:+g}": float(survived[:, j].mean())
                                  for j, (p, o) in enumerate(seqs)},
        "wall_time_s": time.time() - t0,
    }
    print(json.dumps({k_: v for k_, v in out.items() if k_ != "per_sequence_survival"}))
    best = sorted(out["per_sequence_survival"].items(), key=lambda kv: -kv[1])[:6]
    for name, share in best:
        print(f"  {share:6.1%}  {name}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()

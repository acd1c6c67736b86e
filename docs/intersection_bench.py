"""intersection-neural: latency of the predictor's learning dynamics and how often its inferred
bound contains the generator's true nominal opponent action.

Run from the repository root (one core, one thread), e.g.::

    OMP_NUM_THREADS=1 taskset -c 0 python docs/intersection_bench.py [CHECKPOINT]

Prints one JSON object: the median / 90th percentile wall time at batch 1 of ``updater.update``
(features, MLP, interpolation, NMS, tracker), of ``inferred_bound`` + ``project`` and of both
together; on the test split (seed 0, all 1000 episodes of 240 steps, every step from 1.1 s
on), the fraction of steps whose bound contains the driver's nominal (noise-free) action, per
behaviour, for the neural updater and for the kinematic (constant turn-rate) one, at steps 11-70
(what the first predictor's windows covered), 71-149 (beyond them, within the first data's
150-step episodes) and 150-160 (the last steps a 15 s scenario trial reaches: generator step 10
is about the scenario's step 0); and the predictor's minADE / minFDE / miss rate on the test
windows by their start step (10-70, 71-159). Results are in docs/intersection.md.
"""

import json
import sys
import time

import numpy as np

import games
from learned_values.predictor import load_updater
from learned_values.predictor.drivers import BEHAVIOURS
from learned_values.predictor.generator import GeneratorConfig, cut_windows, generate_episodes
from learned_values.predictor.metrics import displacement_metrics


def timed(fn, repeats=2000):
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    times = np.array(times[repeats // 10:]) * 1e3
    return {"median_ms": round(float(np.median(times)), 4),
            "p90_ms": round(float(np.percentile(times, 90)), 4)}


def containment(scenario, episodes, steps):
    upd = scenario.updater
    lay = upd.layout
    inside, kinds = [], []
    n = episodes.states.shape[0]
    for t in steps:
        prior = lay.pack(np.full((n, lay.num_modes), 1.0 / lay.num_modes),
                         np.zeros((n, lay.num_modes, 2)), episodes.states[:, t - 11:t - 1])
        b = upd.update(prior, episodes.states[:, t - 1], episodes.opponent_actions[:, t - 1])
        bound = scenario.hypotheses.inferred_bound(episodes.states[:, t], b)
        inside.append(bound.contains(episodes.opponent_nominal[:, t]))
        kinds.append(episodes.behaviour)
    inside, kinds = np.concatenate(inside), np.concatenate(kinds)
    out = {"all": round(float(inside.mean()), 4)}
    out.update({name: round(float(inside[kinds == i].mean()), 4)
                for i, name in enumerate(BEHAVIOURS)})
    return out


def by_start(predictor, windows):
    out = {}
    for lo, hi in ((10, 70), (71, 159)):
        rows = (windows.start >= lo) & (windows.start <= hi)
        paths, weights = predictor.predict(windows.frames[rows])
        metrics = displacement_metrics(paths, weights, windows.future[rows])
        out[f"starts {lo}-{hi}"] = {k: round(float(v), 4) for k, v in metrics.items()}
    return out


def main():
    import torch

    torch.set_num_threads(1)
    path = sys.argv[1] if len(sys.argv) > 1 else None
    neural = games.scenario("intersection-neural", updater=load_updater(path))
    kinematic = games.scenario("intersection-neural")
    z = neural.sample_initial(0, [0])
    u_o = np.zeros((1, 2))
    upd, space = neural.updater, neural.hypotheses

    def update():
        upd.update(z.belief, z.physical, u_o)

    def bound():
        space.inferred_bound(z.physical, z.belief).project(np.array([[4.0, 0.4]]))

    def both():
        b = upd.update(z.belief, z.physical, u_o)
        space.inferred_bound(z.physical, b).project(np.array([[4.0, 0.4]]))

    config = GeneratorConfig()
    episodes = generate_episodes(config, "test")
    windows = cut_windows(episodes, config)
    report = {"latency_batch1": {"update": timed(update), "bound_and_project": timed(bound),
                                 "update_bound_project": timed(both)},
              "bound_contains_nominal": {
                  f"{name}, steps {lo}-{hi - 1}": containment(sc, episodes, range(lo, hi))
                  for lo, hi in ((11, 71), (71, 150), (150, 161))
                  for name, sc in (("neural", neural), ("kinematic", kinematic))},
              "test_metrics_by_window_start": by_start(upd.predictor, windows)}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()

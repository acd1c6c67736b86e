"""Does ``torch.compile`` of the networks speed up the ISAACS update on this CPU? (docs/isaacs.md)

Two learners of the authors' sizes (batch 128, one torch thread); in one, the forward of every
network (ego, opponent, critic, target critic) is compiled with inductor; the update logic stays
Python. Prints the compile time and, four times interleaved, the median time of one full update
(critic step + opponent step + ego step) of each, and their ratio.

    taskset -c 0 python docs/sweeps/trainer_compile.py
"""

import time

import numpy as np
import torch

import games
from dgshield.bench.trainer import random_batch
from learned_values.isaacs import preset
from learned_values.isaacs.replay import Batch
from learned_values.isaacs.trainer import Learner, normalizer_from_starts


def main() -> None:
    torch.set_num_threads(1)
    scenario = games.scenario("crossing-18d")
    cfg = preset("crossing-18d", "deception", "full")
    norm = normalizer_from_starts(scenario, cfg, 2000)
    batch = Batch(*random_batch(np.random.default_rng(0)))
    eager, compiled = Learner(scenario, cfg, *norm), Learner(scenario, cfg, *norm)
    for name in ("ego", "opponent", "critic", "critic_target"):
        module = getattr(compiled, name)
        module.forward = torch.compile(module.forward, dynamic=False)

    def update(learner):
        learner.critic_step(batch)
        learner.opponent_step(batch)
        learner.ego_step(batch)

    tic = time.perf_counter()
    for _ in range(3):
        update(compiled)
    print(f"compile and warm-up: {time.perf_counter() - tic:.1f} s")
    for _ in range(4):
        med = {}
        for label, learner in (("eager", eager), ("compiled", compiled)):
            times = []
            for _ in range(40):
                tic = time.perf_counter()
                update(learner)
                times.append(time.perf_counter() - tic)
            med[label] = 1e3 * float(np.median(times))
        print(f"eager {med['eager']:.2f} ms, compiled {med['compiled']:.2f} ms, "
              f"ratio {med['compiled'] / med['eager']:.3f}")


if __name__ == "__main__":
    main()

"""Scratch check of the best-response learner's strength at a small budget: a straight-driving
ego against constant opponents and against a 40 k-step adversary (same 300 trials, seed 11).
Run from the repository root: python docs/sweeps/best_response_budget.py"""

import numpy as np

import games
from games.simulate import simulate
from learned_values.isaacs.best_response import (
    ActorOpponent,
    BestResponseConfig,
    train_best_response,
)
from planners import FullSpeedAhead


class Fixed:
    projected = True

    def __init__(self, u):
        self.u = np.asarray(u, float)

    def reset(self, *args):
        pass

    def act(self, z, u, step):
        return np.tile(self.u, (z.physical.shape[0], 1))


def main():
    sc = games.scenario("crossing-18d")
    ids = np.arange(300)
    init = sc.sample_initial(11, ids, "demo")
    for name, opp in (("stand", Fixed([0, 0])), ("down-8", Fixed([0, -8])),
                      ("up-2", Fixed([0, 2]))):
        r = simulate(sc, FullSpeedAhead(), opp, seed=11, trials=ids, initial=init)
        print(f"{name}: failures {r.failed.mean():.3f}")
    cfg = BestResponseConfig(env_steps=40_000, num_envs=32, warmup_steps=4000,
                             steps_per_round=1000, updates_per_round=100, batch_size=128,
                             hidden=(64, 64), seed=3)
    actor, summary = train_best_response(sc, FullSpeedAhead(), cfg)
    r = simulate(sc, FullSpeedAhead(), ActorOpponent(actor, sc, True), seed=11, trials=ids,
                 initial=init)
    print(f"40 k-step adversary: failures {r.failed.mean():.3f}", summary)


if __name__ == "__main__":
    main()

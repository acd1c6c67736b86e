"""The trainer's correctness check on crossing-5d: learned values and policy vs the exact grid.

* Sign agreement: on ``states`` starts drawn from the scenario's initial distribution, the
  fraction where the learned Deception Game value and the exact grid value (``grid.value``,
  variant ``deception-game``) agree on safe (>= 0) vs unsafe (< 0). Points where the grid value
  is NaN (off the grid) are left out and counted.
* Closed loop: the learned Deception Game policy (deterministic) against the exact grid adversary
  (the minimiser of the grid Deception Game value inside the inferred bound, projected), on
  ``trials`` seeded trials; failure rate over all trials and over the trials whose start the grid
  certifies safe (V >= 0: where the exact policy never fails, paper Prop. 1).
"""

from __future__ import annotations

import numpy as np

from games.scenario import Scenario
from games.simulate import simulate

from .policies import LearnedEgo, LearnedGame
from .vec_env import sample_starts

__all__ = ["compare_with_grid"]


def compare_with_grid(scenario: Scenario, learned: LearnedGame, grid_values: dict, *,
                      states: int = 10_000, trials: int = 1000, seed: int = 0) -> dict:
    from ..grid.policies import GridAdversary, ValueSet

    exact = grid_values["deception-game"]
    z = sample_starts(scenario, (), np.random.default_rng([seed, 99]), states)
    v_grid = exact.value(z)
    v_learned = learned.value(z)
    known = np.isfinite(v_grid)
    agree = (v_grid[known] >= 0) == (v_learned[known] >= 0)
    value_set = ValueSet(grid_values)
    adversary = GridAdversary(value_set, "deception-game", threshold=value_set.threshold,
                              projected=True)
    result = simulate(scenario, LearnedEgo(learned), adversary, seed=seed, trials=range(trials),
                      record=False)
    starts = scenario.sample_initial(seed, range(trials))
    certified = exact.value(starts) >= 0
    failed = result.failed
    return {
        "states": int(states), "grid_off_grid": int((~known).sum()),
        "sign_agreement": float(agree.mean()),
        "grid_safe_fraction": float((v_grid[known] >= 0).mean()),
        "learned_safe_fraction": float((v_learned[known] >= 0).mean()),
        "learned_safe_where_grid_unsafe": float(((v_learned >= 0) & (v_grid < 0))[known].mean()),
        "learned_unsafe_where_grid_safe": float(((v_learned < 0) & (v_grid >= 0))[known].mean()),
        "trials": int(trials), "seed": int(seed),
        "closed_loop_failure_rate": float(failed.mean()),
        "closed_loop_completion_rate": float(result.completed.mean()),
        "grid_certified_starts": int(certified.sum()),
        "failure_rate_from_certified_starts": float(failed[certified].mean())
        if certified.any() else float("nan"),
    }

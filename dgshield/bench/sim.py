"""``dgshield bench sim``: the batched simulator of crossing-18d.

Rows
----
* ``sim-step-18d-1000`` (us): one physical step of 1000 trials with the library's dynamics
  (``CrossingDynamics.step_unchecked``: bicycle RK4 with the exact in-step state bounds, plus the
  human), against ``baseline`` = a bare numpy RK4 of the same 7D system written below (no bounds,
  no wrapping), measured in the same run. Target: ``ratio_to_baseline <= 1.5``.
* ``joint-step-18d-1000`` (us): one step of the joint dynamics F (physics + Bayesian belief update
  of both marginals), projected opponent (inferred bound + exact projection), same baseline.
* ``closed-loop-18d-1000x100`` (s): 1000 trials x 100 steps of the lane keeper against the
  noisily rational human through ``games.simulate.simulate`` (completion line moved out of reach
  so that every non-failed trial runs all 100 steps); target ``value < 2``.
* ``closed-loop-5d-1000x100`` (s): the same on crossing-5d.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from games import scenario as make_scenario
from games.simulate import simulate
from planners import LaneKeeper, NoisilyRationalHuman

from ._targets import target
from ._timing import environment, latency

N = 1000


def bare_rk4_step(x: np.ndarray, u: np.ndarray, d: np.ndarray, dt: float = 0.1,
                  wheelbase: float = 2.9) -> np.ndarray:
    """Plain RK4 of the 7D system [x, y, v, psi, delta, x_h, y_h] (the baseline)."""

    def f(s):
        return np.stack([s[:, 2] * np.cos(s[:, 3]), s[:, 2] * np.sin(s[:, 3]), u[:, 0],
                         s[:, 2] * np.tan(s[:, 4]) / wheelbase, u[:, 1], d[:, 0], d[:, 1]],
                        axis=-1)

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _closed_loop(name: str, trials: int, steps: int) -> float:
    sc = make_scenario(name).with_time_limit(steps * 0.1)
    sc = dataclasses.replace(sc, margins=dataclasses.replace(sc.margins, completion_x=np.inf))
    t0 = time.perf_counter()
    simulate(sc, LaneKeeper(), NoisilyRationalHuman(), seed=0, trials=range(trials), record=False)
    return time.perf_counter() - t0


def run(quick: bool = False) -> list[dict]:
    repeat = 200 if quick else 2000
    sc = make_scenario("crossing-18d")
    z = sc.sample_initial(0, range(N))
    rng = np.random.default_rng(0)
    u = np.column_stack([rng.uniform(-6, 4, N), rng.uniform(-2.5, 2.5, N)])
    d = np.column_stack([rng.uniform(-0.75, 0.75, N), rng.uniform(-8, 2, N)])
    x = z.physical
    dyn, game = sc.dynamics, sc.game
    env = environment()
    base = latency(lambda: bare_rk4_step(x, u, d), repeat=repeat)
    ours = latency(lambda: dyn.step_unchecked(x, u, d), repeat=repeat)
    joint = latency(lambda: game.step_unchecked(z, u, d, project=True), repeat=repeat // 4)
    rows = [
        {"name": "sim-step-18d-1000", "unit": "us", "p50": ours["p50"], "p99": ours["p99"],
         "baseline": base["p50"], "ratio_to_baseline": ours["p50"] / base["p50"],
         **target("ratio_to_baseline <= 1.5", ("ratio_to_baseline", "<=", 1.5)), **env},
        {"name": "joint-step-18d-1000", "unit": "us", "p50": joint["p50"], "p99": joint["p99"],
         "baseline": base["p50"], "ratio_to_baseline": joint["p50"] / base["p50"], **env},
    ]
    trials = 200 if quick else N
    for name, label in (("crossing-18d", "18d"), ("crossing-5d", "5d")):
        _closed_loop(name, 10, 5)  # warm-up
        rows.append({"name": f"closed-loop-{label}-{trials}x100", "unit": "s",
                     "value": _closed_loop(name, trials, 100),
                     **target("value < 2 s", ("value", "<", 2)), **env})
    return rows

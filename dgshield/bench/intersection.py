"""``dgshield bench intersection``: one step of the runtime loop on intersection-neural at batch 1.

Issue 19's target: the neural predictor's update plus a shield decision at batch 1 in <= 5 ms.
The loop of DESIGN.md section 3 on a recorded transition ``(x_{t-1}, b_{t-1}, u_o_{t-1}, x_t)``::

    b_t = updater.update(b_{t-1}, x_{t-1}, u_o_{t-1})        the bundled predictor (numpy MLP,
                                                            NMS, tracker)
    space.inferred_bound(x_t, b_t).project(u_o)             the lane-discipline bound
    shield.filter_single(x_t, b_t, u_nom)                   value monitor, switch

The value source is the bundled learned one (``dgshield.plugins.learned_intersection``: the
stored shield of ``intersection-neural/deception``, the numpy mode networks) where its
checkpoint exists; otherwise the untrained mode networks of the same size
(``untrained_mode_game``, a latency stand-in: the weights do not change the cost) and the row
says so in ``value_source``. States: distinct transitions simulated from ``sample_initial``
(``transitions``), each timed once, so the predictor's caches never see a repeated input.

Rows (ms)
---------
* ``intersection-step``: update + bound + decision; target p50 <= 5 ms. ``baseline`` = the
  predictor's update alone on the same transitions in the same run (``intersection-update``),
  ``ratio_to_baseline`` = step / update (what the bound and the shield add on top of the
  predictor). ``cpu_p50`` / ``cpu_p99``: the same calls in the thread's CPU time (the time
  spent waiting for a shared core left out; the target is judged on the wall clock).
* ``intersection-update``: the predictor's update alone (reported).
* ``intersection-decision``: the shield's decision alone, its admissible box not cached
  (reported).
"""

from __future__ import annotations

import time

import numpy as np

from ._targets import target
from ._timing import cpu_times, environment, steal_fraction

__all__ = ["transitions", "run"]


def transitions(sc, trials: int = 32, steps: int = 40, seed: int = 0):
    """``(x_prev, b_prev, u_o, x_next)`` stacked over ``trials`` simulated trials and ``steps``
    steps, each trial's states until its first failure: the ego at a random constant
    acceleration in its lane, the opponent at a random action projected onto the inferred bound
    (as the simulator projects it)."""
    z = sc.sample_initial(seed, range(trials))
    rng = np.random.default_rng(seed)
    accel = rng.uniform(-2.0, 3.0, trials)
    out = []
    alive = np.ones(trials, dtype=bool)
    for _ in range(steps):
        u_e = np.stack([accel, np.zeros(trials)], axis=-1)
        u_o = rng.uniform([-5.0, -0.5], [5.0, 0.5], (trials, 2))
        u_o = sc.hypotheses.inferred_bound(z.physical, z.belief).project(u_o)
        nxt, _ = sc.game.step(z, u_e, u_o, project=False)
        alive &= sc.margins.failure(nxt.physical) >= 0
        out.append((z.physical[alive], z.belief[alive], u_o[alive], nxt.physical[alive]))
        z = nxt
    return tuple(np.concatenate(parts) for parts in zip(*out, strict=True))


def value_source(sc):
    """``(shield, description)``: the bundled learned value's shield, else the untrained mode
    networks' (module docstring)."""
    import shield as shield_lib
    from learned_values.isaacs.mode_game import untrained_mode_game

    try:
        from dgshield.registry import make_shield

        return make_shield("deception-game", sc), "bundled intersection-neural/deception"
    except ValueError:  # no trained checkpoint here
        game = untrained_mode_game(sc, seed=0, backend="numpy")
        guard = shield_lib.Shield(sc, fallback=game, value_function=game, adversary=game,
                                  monitor="value", mode="switch", margin=0.0)
        return guard, ("untrained mode networks (hidden 128, head 128): a latency stand-in, "
                       "no bundled checkpoint")


def _now() -> np.ndarray:
    """(wall, this thread's CPU) seconds: the CPU clock leaves out waits for a shared core."""
    return np.array([time.perf_counter(), time.thread_time()])


def _stats(samples_s: list) -> dict:
    """p50 / p99 / mean in ms of the wall clock, and ``cpu_p50`` / ``cpu_p99`` of the thread's
    CPU time over the same calls."""
    ms = np.asarray(samples_s) * 1e3
    wall, cpu = ms[:, 0], ms[:, 1]
    return {"p50": float(np.percentile(wall, 50)), "p99": float(np.percentile(wall, 99)),
            "mean": float(wall.mean()), "cpu_p50": float(np.percentile(cpu, 50)),
            "cpu_p99": float(np.percentile(cpu, 99)), "repeat": int(wall.size)}


def run(quick: bool = False) -> list[dict]:
    import games
    from learned_values.predictor import load_updater

    sc = games.scenario("intersection-neural", updater=load_updater())
    guard, described = value_source(sc)
    states = transitions(sc)
    n = min(len(states[0]), 60 if quick else 600)
    pick = np.random.default_rng(1).choice(len(states[0]), n, replace=False)
    x_prev, b_prev, u_o, x_next = (s[pick] for s in states)
    u_nom = np.array([1.0, 0.05])
    upd, space = sc.updater, sc.hypotheses
    lo, hi = sc.dynamics.ego.control_lower, sc.dynamics.ego.control_upper
    env = environment()
    update, step, decision, reasons = [], [], [], {}
    before = cpu_times()
    for i in range(-10, n):  # 10 untimed warm-up transitions
        j = i % n
        xp, bp, uo, xn = x_prev[j:j + 1], b_prev[j:j + 1], u_o[j:j + 1], x_next[j:j + 1]
        t0 = _now()
        b = upd.update(bp, xp, uo)
        t1 = _now()
        space.inferred_bound(xn, b).project(uo)
        u, why, _ = guard.filter_single(xn[0], b[0], u_nom)
        t2 = _now()
        if not (np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)):
            raise AssertionError(f"intersection bench: the shield returned {u}")
        b2 = upd.update(bp, xp, uo)  # the same decision, its admissible box not yet cached
        t3 = _now()
        guard.filter_single(xn[0], b2[0], u_nom)
        t4 = _now()
        if i >= 0:
            update.append(t1 - t0)
            step.append(t2 - t0)
            decision.append(t4 - t3)
            reasons[why.name] = reasons.get(why.name, 0) + 1
    stolen = steal_fraction(before, cpu_times())
    common = {"unit": "ms", "value_source": described, "reasons": reasons,
              "steal_fraction": stolen, **env}
    up, st, de = _stats(update), _stats(step), _stats(decision)
    return [
        {"name": "intersection-step", **st, "baseline": up["p50"],
         "ratio_to_baseline": st["p50"] / up["p50"], **common,
         **target("p50 <= 5 ms (issue 19: predictor + shield decision at batch 1)",
                  ("p50", "<=", 5.0))},
        {"name": "intersection-update", **up, **common},
        {"name": "intersection-decision", **de, **common},
    ]


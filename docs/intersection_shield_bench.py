"""intersection-neural: the wall time of one step of the runtime loop at batch 1, predictor
update + inferred bound + a shield decision with the value monitor (issue 19's target: predictor
+ shield decision <= 5 ms at batch 1).

The same loop, as a checked benchmark row with the bundled value where it exists:
``dgshield bench intersection`` (``dgshield/bench/intersection.py``). This script keeps the
torch / numpy comparison and the per-quantity breakdown.

Run from the repository root (one core, one thread), e.g.::

    OMP_NUM_THREADS=1 nice -n 10 taskset -c 1 python docs/intersection_shield_bench.py \
        [--states 400] [--json docs/results/intersection/shield_bench.json]

The value source is ``learned_values.isaacs.mode_game.untrained_mode_game``: the mode networks
of ``mode_networks`` at their documented default size (hidden 128, head 128), **untrained**. No
trained value exists for this scenario yet, so this measures what a decision costs, never
whether it is safe; the weights do not change the cost. Its value is negative on almost every
state, so with margin 0 the shield switches (it computes Q and then the fallback, the dearer
path); the certified path (Q only) is timed with margin -1e9.

States: ``--states`` distinct transitions ``(x_{t-1}, b_{t-1}, u_o_{t-1}, x_t)`` of
``intersection-neural`` with the bundled predictor, simulated from ``sample_initial`` (32 trials:
the ego at a random constant acceleration in its lane, the opponent at a random action,
projected by the joint step as the simulator does), each used once per timed quantity. At every
transition the loop of DESIGN.md section 3 runs::

    b_t   = updater.update(b_{t-1}, x_{t-1}, u_o_{t-1})         the predictor (numpy MLP, NMS,
                                                                tracker)
    bound = space.inferred_bound(x_t, b_t); bound.project(u)    the lane-discipline bound (what
                                                                the simulator projects onto)
    guard.filter_single(x_t, b_t, u_nom)                        value monitor, switch mode

``filter_single`` checks the state, asks ``ModeGame.q_value`` (the admissible box, the
adversary's deterministic action, the twin critic) and, when not certified, ``control`` (the ego
actor). The admissible box of ``x_t`` was computed by the bound just before, so the decision
finds it in ``RouteCorridorSet``'s one-call cache, as it would in a real loop; the decision
alone (``decision, no bound before``) is timed too, where it computes the box itself. Reported:
median and 99th percentile (ms) per quantity, in wall time and in the thread's CPU time (the
machine's cores may be shared: CPU time leaves out the waits for the core), for torch and the
numpy twin (``mode_networks_numpy``) of the same networks, interleaved state by state, and the
decisions by reason.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

import games
from dgshield.bench.intersection import transitions
from games.joint import JointState


def summary(times_s) -> dict:
    ms = np.asarray(times_s) * 1e3
    return {"median_ms": round(float(np.median(ms)), 4),
            "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "max_ms": round(float(ms.max()), 4), "calls": int(ms.size)}


KEYS = ("update", "bound_and_project", "decision", "step (update + bound + decision)",
        "decision, no bound before", "update + decision, no bound")


def one_step(sc, guard, xp, bp, uo, xn, u_nom, clock):
    """The loop of the module docstring on one transition: ``(times by KEYS, reason)``."""
    upd, space = sc.updater, sc.hypotheses
    t0 = clock()
    b = upd.update(bp, xp, uo)
    t1 = clock()
    space.inferred_bound(xn, b).project(uo)
    t2 = clock()
    u, why, _ = guard.filter_single(xn[0], b[0], u_nom)
    t3 = clock()
    if not (np.all(np.isfinite(u)) and np.all(u >= guard._lo) and np.all(u <= guard._hi)):
        raise AssertionError(f"shield returned {u}")
    b2 = upd.update(bp, xp, uo)  # the same decision with the box not yet cached
    t4 = clock()
    guard.filter_single(xn[0], b2[0], u_nom)
    t5 = clock()
    return (t1 - t0, t2 - t1, t3 - t2, t3 - t0, t5 - t4, (t1 - t0) + (t5 - t4)), why.name


def measure(sc, guards: dict, states, u_nom, warmup: int = 20) -> dict:
    """Every quantity of every guard on every state once (after ``warmup`` untimed states),
    the guards interleaved state by state so that a busy core slows them alike; wall time
    (``perf_counter``) and this thread's CPU time (``thread_time``: without the time the
    process waited for the core)."""
    x_prev, b_prev, u_o, x_next = states
    n = len(x_prev)
    clocks = {"wall": time.perf_counter, "cpu": time.thread_time}
    times = {(g, c): {k: [] for k in KEYS} for g in guards for c in clocks}
    reasons = {g: [] for g in guards}
    for i in range(-warmup, n):
        j = i % n
        args = (x_prev[j:j + 1], b_prev[j:j + 1], u_o[j:j + 1], x_next[j:j + 1], u_nom)
        for g, guard in guards.items():
            for c, clock in clocks.items():
                spent, why = one_step(sc, guard, *args, clock)
                if i >= 0:
                    for k, v in zip(KEYS, spent, strict=True):
                        times[g, c][k].append(v)
            if i >= 0:
                reasons[g].append(why)
    out = {}
    for g in guards:
        names, counts = np.unique(reasons[g], return_counts=True)
        out[g] = {c: {k: summary(v) for k, v in times[g, c].items()} for c in clocks}
        out[g]["reasons"] = {str(k): int(v) for k, v in zip(names, counts, strict=True)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--states", type=int, default=400)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    import torch

    import shield
    from learned_values.isaacs.mode_game import untrained_mode_game
    from learned_values.predictor import load_updater

    torch.set_num_threads(1)
    sc = games.scenario("intersection-neural", updater=load_updater())
    states = transitions(sc)
    if len(states[0]) < args.states:
        raise SystemExit(f"only {len(states[0])} transitions, asked for {args.states}")
    pick = np.random.default_rng(1).choice(len(states[0]), args.states, replace=False)
    states = tuple(s[pick] for s in states)
    u_nom = np.array([1.0, 0.05])
    report = {"machine": platform.processor() or platform.machine(),
              "torch": torch.__version__, "numpy": np.__version__, "states": args.states,
              "value_source": "untrained mode networks (hidden 128, head 128): a latency "
                              "stand-in, its values mean nothing"}
    guards = {}
    for backend in ("torch", "numpy"):
        game = untrained_mode_game(sc, seed=0, backend=backend)
        for path, margin in (("switched", 0.0), ("certified", -1e9)):
            guards[f"{backend}, {path} (margin {margin:g})"] = shield.Shield(
                sc, fallback=game, value_function=game, adversary=game, monitor="value",
                mode="switch", margin=margin)
    report.update(measure(sc, guards, states, u_nom))
    # the same decisions from both backends (the numpy twin is a copy of the torch networks)
    k = min(64, args.states)
    z = JointState(states[3][:k], sc.updater.update(states[1][:k], states[0][:k],
                                                     states[2][:k]))
    u = np.tile(u_nom, (k, 1))
    q_t = untrained_mode_game(sc, seed=0).q_value(z, u)
    q_n = untrained_mode_game(sc, seed=0, backend="numpy").q_value(z, u)
    report[f"max |Q_torch - Q_numpy| on {k} states"] = float(np.abs(q_t - q_n).max())
    text = json.dumps(report, indent=1)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()

"""intersection-neural: wall time of the lane-discipline steering interval (``RouteCorridorSet``),
numpy reference against the compiled kernel, and what it means for one decision at batch 1.

Run from the repository root (one core, one thread), e.g.::

    OMP_NUM_THREADS=1 nice -n 10 taskset -c 1 python docs/intersection_corridor_bench.py \
        [--json docs/results/intersection/corridor_bench.json]

Prints one JSON object:

* ``first_call_s``: the first ``box`` call of a fresh process (imports numba and compiles, or
  loads numba's cache from ``__pycache__``);
* ``interval``: median / 90th percentile of one ``box`` call at batch 1 and at batch 256, for
  ``reference_box`` (numpy) and ``box`` (kernel), on distinct states every call (the last
  call's cache never hits), drawn from 2000 opponent poses near its routes (every route,
  arc length -5..60 m, lateral offset +-1.5 m, heading error N(0, 0.2), speed U[0, 10]);
  ``identical``: whether both gave the same intervals on all 2000 (bit for bit);
* ``per_step_batch1``: one step of the learning dynamics at batch 1 on states of the scenario
  (simulated with the bundled predictor): the predictor's ``update``, ``inferred_bound`` +
  ``project`` with each implementation, and both together;
* ``rollout_check_batch1``: ``shield.monitors.RolloutMonitor.check`` of one state and one
  control (horizon 20, the shield's default) on ``intersection-neural`` with the bundled
  predictor, with stand-ins for the parts that need trained values (none exist on this
  scenario yet): the fallback brakes straight at -5 m/s^2, the imagined adversary plays the
  most likely mode's nominal action (projected onto the bound by the monitor). Each imagined
  step runs the predictor and the bound, so this is the cost of the learning dynamics inside
  one rollout-monitor decision, not of a learned value. The monitor is timed rather than
  ``shield.Shield.filter`` because the shield refused every state of this scenario when this
  was measured (``shield_reasons``: ``Shield._valid_rows`` required every belief entry >= 0,
  the belief parameters included, so a negative nominal steering or position in the history
  was ``BAD_STATE``; fixed since, and the shield's decision is timed by
  ``docs/intersection_shield_bench.py``);
* ``value_check_estimate_batch1``: what a value-monitor decision would cost once a value is
  trained: the predictor's ``update``, then at that joint state the admissible box, the
  imagined adversary's action (``ModeAdversary.deterministic`` with the admissible input) and
  ``ModeCritic``'s Q of the nominal control, both untrained at the documented default size
  (hidden 128, head 128; the weights do not change the cost); ``networks only`` without the
  update. An estimate of the architecture's cost, not a decision of a trained shield.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import games
from games.scenarios import intersection as ix


def timed(fn, repeats):
    times = []
    for i in range(repeats):
        tic = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - tic)
    times = np.array(times[max(1, repeats // 10):]) * 1e3
    return {"median_ms": round(float(np.median(times)), 4),
            "p90_ms": round(float(np.percentile(times, 90)), 4), "calls": repeats}


def route_states(n, seed=0):
    """Opponent poses near its routes (module docstring); the ego parked far south."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 8))
    x[:, 0], x[:, 1], x[:, 3] = ix.CENTRE, -60.0, np.pi / 2
    which = rng.integers(0, len(ix.ROUTES), n)
    s = rng.uniform(-5.0, 60.0, n)
    for k, route in enumerate(ix.ROUTES.values()):
        rows = which == k
        p, h = route.point(s[rows])
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        x[rows, 4:6] = p + rng.uniform(-1.5, 1.5, rows.sum())[:, None] * normal
        x[rows, 7] = h + rng.normal(0.0, 0.2, rows.sum())
    x[:, 6] = rng.uniform(0.0, 10.0, n)
    return x


def scenario_states(sc, n=16, steps=40):
    """Joint states of ``sc`` from ``sample_initial``: braking ego, opponent at full lock to
    alternating sides (projected), every step kept."""
    z = sc.sample_initial(0, range(n))
    rng = np.random.default_rng(0)
    lock = np.where(np.arange(n) % 2 == 0, 0.5, -0.5)
    xs, bs = [], []
    for _ in range(steps):
        z, _ = sc.game.step(z, np.tile([-5.0, 0.0], (n, 1)),
                            np.stack([rng.uniform(-5, 5, n), lock], axis=-1))
        xs.append(z.physical)
        bs.append(z.belief)
    return np.concatenate(xs), np.concatenate(bs)


class _Brake:
    def control(self, z):
        u = np.zeros(z.physical.shape[:-1] + (2,))
        u[..., 0] = -5.0
        return u


class _TopMode:
    def __init__(self, layout):
        self.layout = layout

    def action(self, z, ego_control):
        w, nominal, _ = self.layout.unpack(z.belief)
        k = np.argmax(w, axis=-1)
        return np.take_along_axis(nominal, k[..., None, None], axis=-2)[..., 0, :]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    import torch

    import shield
    from learned_values.predictor import load_updater

    torch.set_num_threads(1)
    lane = ix.lane_discipline()
    pool = route_states(2000)
    tic = time.perf_counter()
    lane.box(pool[:1])
    first = time.perf_counter() - tic
    ref = lane.reference_box(pool)
    fast = replace(lane).box(pool)  # a fresh set: no cache
    identical = bool(np.array_equal(ref[0], fast[0]) and np.array_equal(ref[1], fast[1]))
    r = args.repeats
    interval = {}
    for batch in (1, 256):
        def rows(i, batch=batch):
            start = (i * batch) % (len(pool) - batch)
            return pool[start:start + batch]

        interval[f"batch {batch}"] = {
            "reference_box (numpy)": timed(lambda i, rows=rows: lane.reference_box(rows(i)),
                                           r if batch == 1 else max(30, r // 10)),
            "box (kernel)": timed(lambda i, rows=rows: lane.box(rows(i)), r)}

    sc = games.scenario("intersection-neural", updater=load_updater())
    space_k = sc.hypotheses
    space_r = space_k.with_admissible(replace(space_k.admissible, compiled=False))
    xs, bs = scenario_states(sc)
    upd = sc.updater
    u_o = np.array([[4.0, 0.4]])

    def one(i):
        j = i % len(xs)
        return xs[j:j + 1], bs[j:j + 1]

    def bound(space):
        def run(i):
            x, b = one(i)
            space.inferred_bound(x, b).project(u_o)
        return run

    def both(space):
        def run(i):
            x, b = one(i)
            b2 = upd.update(b, x, u_o)
            space.inferred_bound(x, b2).project(u_o)
        return run

    per_step = {"update (predictor)": timed(lambda i: upd.update(*one(i)[::-1], u_o), r),
                "bound_and_project, reference": timed(bound(space_r), r),
                "bound_and_project, kernel": timed(bound(space_k), r),
                "update_bound_project, reference": timed(both(space_r), r),
                "update_bound_project, kernel": timed(both(space_k), r)}

    from shield.monitors import RolloutMonitor

    checks = {}
    u_nom = np.array([[1.0, 0.0]])
    for name, space in (("reference", space_r), ("kernel", space_k)):
        sc_i = replace(sc, game=replace(sc.game, space=space))
        monitor = RolloutMonitor(sc_i, _Brake(), _TopMode(upd.layout), horizon=20)

        def check(i, monitor=monitor):
            x, b = one(i)
            monitor.check(games.JointState(x, b), u_nom)

        checks[name] = timed(check, max(20, r // 10))
    guard = shield.Shield(sc, fallback=_Brake(), adversary=_TopMode(upd.layout),
                          monitor="rollout", mode="switch")
    reasons = sorted({shield.Reason(int(guard.filter(games.JointState(xs[j], bs[j]),
                                                     u_nom[0]).reason)).name
                      for j in range(0, len(xs), 37)})
    from learned_values.isaacs.mode_networks import ModeAdversary, ModeCritic, admissible_bounds
    from learned_values.isaacs.networks import Normalizer

    car = ix.vehicle()
    box = (car.control_lower, car.control_upper)
    norm = Normalizer(np.zeros(8, np.float32), np.array([20, 20, 10, 1] * 2, np.float32))
    torch.manual_seed(0)
    adversary = ModeAdversary(upd.layout, norm, box, box, ix.MODE_THRESHOLD,
                              ix.MODE_HALF_WIDTH, admissible=True)
    critic = ModeCritic(upd.layout, norm, box, box, ix.MODE_THRESHOLD, 4)
    u_e = torch.tensor([[1.0, 0.0]])

    def networks(x, b):
        with torch.no_grad():
            z = torch.as_tensor(np.concatenate([x, b], axis=-1), dtype=torch.float32)
            u_adv = adversary.deterministic(z, u_e, admissible_bounds(space_k, x, b))
            return critic(z, u_e, u_adv)

    def value_check(i):
        x, b = one(i)
        networks(x, upd.update(b, x, u_o))

    estimate = {"networks only (admissible box, adversary, critic)":
                timed(lambda i: networks(*one(i)), r),
                "update + networks": timed(value_check, r)}
    report = {"first_call_s": round(first, 3), "identical_on_2000_poses": identical,
              "interval": interval, "per_step_batch1": per_step,
              "rollout_check_batch1 (horizon 20)": checks,
              "shield_reasons (Shield.filter on those states)": reasons,
              "value_check_estimate_batch1": estimate}
    text = json.dumps(report, indent=1)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()

"""Issue 17: why the Deception Game and robust policies fail on design B's exact values.

Two checks on a saved solution (``grid_redesign_sweep.py B --all --speed-nodes 11 --save SOL``):

``nodes``: at random grid nodes near the line, the value against its own one-step backup
``max_u min_d V(F(z, u, d))`` computed through the simulator's dynamics (``GridValue``): equal
means the solver and the simulator play the same game.

``trace``: the failed trials of one least-restrictive policy (table1's trials, seed 0): per step
the value V(z_t) and its decomposition
``V(z_t+1) - V(z_t) = [max_u Q(z_t, u) - V(z_t)] + [Q(z_t, u_t) - max_u Q]
+ [V(z_t+1) - Q(z_t, u_t)]``
(interpolation drift, the policy's choice, the simulator against the grid's one-step game), and
with ``--q`` the one-step value of every lattice control.

    python docs/sweeps/grid_drift_diagnosis.py nodes SOL deception-game
    python docs/sweeps/grid_drift_diagnosis.py trace SOL deception-game belief-adversary \
        --trials 200 --margin 1.0 --show 3 --q

``plans``: from one state (p_x, p_y, v, y_h), every two-phase ego plan on the lattice (control 1
for T steps, then control 2) against humans that hold each end of a vy box: a brute-force check
of whether any simple plan is safe, independent of the grid.

    python docs/sweeps/grid_drift_diagnosis.py plans 69.36 3.10 14.82 7.16 --box -2 -1

Results: docs/grid_redesign_notes.md ("Design B at full resolution").
"""

import argparse

import numpy as np

import games
from dgshield.commands.table1 import draw_trials
from dgshield.plugins.grid import grid_adversary
from games.joint import JointState
from games.simulate import simulate
from learned_values.grid.io import load_values, read_metadata
from learned_values.grid.policies import GridEgoPolicy, ValueSet
from planners.lane_keep import LaneKeeper


def load(path):
    meta = read_metadata(path)
    scenario = games.scenario("crossing-5d", **(meta.get("scenario_options") or {}))
    return scenario, ValueSet(load_values(path, scenario, variants=tuple(meta["variants"])))


def nodes(args):
    _, values = load(args.solution)
    v = values.values[args.variant]
    grid, rng, n = v.grid, np.random.default_rng(0), 6000
    near = {"ego_x": (60, 88), "speed": (0, 16), "ego_y": (0.9, 6), "opponent_y": (1, 9)}
    cols = {}
    for name in grid.names:
        axis = grid.axis(name)
        lo, hi = near.get(name, (-np.inf, np.inf))
        axis = axis[(axis >= lo) & (axis <= hi)]
        cols[name] = axis[rng.integers(0, axis.size, n)]
    b = 1.0 / (1.0 + np.exp(-cols["belief"])) if "belief" in cols else np.full(n, 0.5)
    phys = np.stack([cols["ego_x"], cols["ego_y"], cols["speed"], cols["opponent_y"]], -1)
    z = JointState(phys, np.stack([b, 1 - b], -1))
    d = np.nanmax(v.q_values_all(z), -1) - v.value(z)
    ok = np.isfinite(d)
    print(f"{ok.sum()} nodes: backup - V min {d[ok].min():.4f}, 1st percentile "
          f"{np.percentile(d[ok], 1):.4f}, median {np.median(d[ok]):.4f}; below -0.02: "
          f"{int(np.sum(d[ok] < -0.02))} (all at the road edge p_y = 0.9)"
          if np.all(phys[ok & (d < -0.02), 1] <= 0.9 + 1e-9) else f"{d[ok].min():.4f}")


def trace(args):
    scenario, values = load(args.solution)
    ids, z0, _, _ = draw_trials(scenario, values.values["deception-game"], trials=args.trials,
                                seed=0, accept_margin=0.02)
    ego = GridEgoPolicy(values, args.ego, "least-restrictive", margin=args.margin,
                        nominal=LaneKeeper())
    res = simulate(scenario, ego, grid_adversary(values, args.opponent, args.ego), seed=0,
                   trials=ids, initial=z0, record=True)
    failed = np.flatnonzero(res.failed)
    print(f"{failed.size} failures of {args.trials}")
    v = values.values["robust" if args.ego == "robust" else "deception-game"]
    for k in failed[:args.show]:
        end = int(res.end_step[k])
        x, b = res.physical[k, :end + 1], res.belief[k, :end + 1]
        u, u_o = res.ego_controls[k, :end], res.opponent_controls[k, :end, 0]
        z = JointState(x, b)
        val, q_all, q_u = v.value(z), v.q_values_all(z[:end]), v.q_value(z[:end], u)
        best = np.nanmax(q_all, -1)
        print(f"--- trial {k}: {end} steps, V(z0) {val[0]:.3f}")
        print("  t    p_x   p_y     v    y_h   b_p     a     w   u_o      V   drift choice "
              "model")
        for t in range(max(0, end - 25), end):
            print(f"{t:3d} {x[t, 0]:6.2f} {x[t, 1]:5.2f} {x[t, 2]:5.2f} {x[t, 3]:6.2f} "
                  f"{b[t, 0]:.3f} {u[t, 0]:5.2f} {u[t, 1]:5.2f} {u_o[t]:5.2f}"
                  f" {val[t]:6.3f} {best[t] - val[t]:7.3f} {q_u[t] - best[t]:6.3f} "
                  f"{val[t + 1] - q_u[t]:6.3f}")
        if args.q:
            print("  Q per control", [tuple(c) for c in v.ego_controls])
            for t in range(max(0, end - 25), end):
                print(f"{t:3d}", " ".join(f"{q:5.2f}" for q in q_all[t]))


def plans(args):
    px0, py0, v0, yh0 = args.state
    dt, lattice = 0.1, [(a, w) for a in (-6, -3, 0, 2, 4) for w in (-2, 0, 2)]

    def run(first, steps, second, vy):
        px, py, v, yh, worst = px0, py0, v0, yh0, np.inf
        for t in range(100):
            a, w = first if t < steps else second
            w = w if 0.95 < py + w * dt < 10.55 else 0.0  # do not drive off the road
            vn = min(max(v + a * dt, 0.0), 20.0)
            px, v, py, yh = px + 0.5 * (v + vn) * dt, vn, py + w * dt, yh + vy * dt
            g = min(py - 0.9, 10.6 - py, np.hypot(px - 90.0, py - yh) - 3.0)
            worst = min(worst, g)
            if g < 0:
                return worst, "fail"
            if px >= 100.0:
                return worst, "reach"
        return worst, "timeout"

    safe = []
    for first in lattice:
        for steps in range(0, 30, 2):
            for second in lattice:
                runs = [run(first, steps, second, vy) for vy in args.box]
                if all(r[1] != "fail" for r in runs):
                    safe.append((min(r[0] for r in runs), first, steps, second,
                                 [r[1] for r in runs]))
    safe.sort(key=lambda r: -r[0])
    print(f"{len(safe)} safe two-phase plans; best five (worst margin, control 1, steps, "
          f"control 2, outcomes):")
    for row in safe[:5]:
        print(" ", row)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("nodes")
    a.add_argument("solution")
    a.add_argument("variant")
    a = sub.add_parser("trace")
    a.add_argument("solution")
    a.add_argument("ego")
    a.add_argument("opponent")
    a.add_argument("--trials", type=int, default=200)
    a.add_argument("--margin", type=float, default=0.1)
    a.add_argument("--show", type=int, default=3)
    a.add_argument("--q", action="store_true")
    a = sub.add_parser("plans")
    a.add_argument("state", type=float, nargs=4)
    a.add_argument("--box", type=float, nargs=2, default=(-2.0, -1.0))
    args = ap.parse_args()
    {"nodes": nodes, "trace": trace, "plans": plans}[args.what](args)


if __name__ == "__main__":
    main()

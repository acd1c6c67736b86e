"""Issue 17 exploration: crossing-5d designs in which the human must keep crossing downwards.

For one named design (``DESIGNS``) solves the grid variants on a coarse grid (6 speed nodes,
float32 unless ``--dtype``) and prints one JSON line: the fraction of 20 000 default starts
(seed 0, failure margin >= 0) inside each reach-avoid set (V >= 0) and the fraction the table1 rule
V_DG >= 0.02 would reject. ``--save PATH`` writes the values with the design's scenario options,
so that ``dgshield table1 --solution PATH`` rebuilds the scenario. Run from the repository root::

    python docs/sweeps/grid_redesign_sweep.py A --save /tmp/design-A.npz

Results: docs/grid_redesign_notes.md.
"""

import argparse
import json
import math
import time

import numpy as np

import games
from learned_values.grid.crossing import ALL_VARIANTS, VARIANTS, CrossingGridConfig
from learned_values.grid.game import SolverSettings
from learned_values.grid.io import save_values
from learned_values.grid.solve import solve_variants

# sigma_k = sqrt(4 k / ln 4) with likelihood means 0 / -4 on the 1 m/s lattice: every speed moves
# the log-odds by (u + 2) ln(4) / k, the thresholds k steps from 0.
SIGMA_1MS_K4 = math.sqrt(16.0 / math.log(4.0))

# option (1) of docs/grid_redesign_notes.md: the default p_x axis with 1 m cells before the line
FINE_X = tuple(float(x) for x in np.unique(np.concatenate([
    np.arange(40.0, 84.0, 1.0), np.arange(84.0, 96.01, 0.5), [97.0, 98.0, 100.0, 102.0, 104.0]])))

COARSE_X = tuple(float(x) for x in np.unique(np.concatenate([
    np.arange(40.0, 84.1, 4.0), np.arange(85.0, 96.01, 1.0), [98.0, 100.0, 102.0, 104.0]])))

DESIGNS = {
    # pedestrian [-2, -1], segway [-8, -2], likelihood means 0 / -4 (today's), vy = -2 neutral
    "A": dict(options=dict(pedestrian_box=(-2.0, -1.0), segway_box=(-8.0, -2.0),
                           likelihood_means=(0.0, -4.0), sigma=SIGMA_1MS_K4,
                           opponent_goals=((-4.0,),), start_y_h=(6.0, 14.0)),
              config=dict(opponent_y=(-2.2, 14.0), opponent_speed_step=1.0)),
    # no neutral lattice speed: segway [-8, -3], means 0 / -5 (neutral at -2.5), every speed
    # moves the log-odds by an odd number of steps (2 u + 5) ln(4) / 4; sigma = sqrt(10 / ln 4)
    "B": dict(options=dict(pedestrian_box=(-2.0, -1.0), segway_box=(-8.0, -3.0),
                           likelihood_means=(0.0, -5.0), sigma=math.sqrt(10.0 / math.log(4.0)),
                           opponent_goals=((-4.0,),), start_y_h=(6.0, 14.0)),
              config=dict(opponent_y=(-2.2, 14.0), opponent_speed_step=1.0)),
    # B with an ego that outruns the pedestrian laterally (3 m/s against 2 m/s), so that passing
    # above or below a pedestrian is no longer a knife edge (docs/grid_redesign_notes.md, full
    # resolution); the 0.3 m lateral cells need an ego_y range of whole cells
    "C": dict(options=dict(pedestrian_box=(-2.0, -1.0), segway_box=(-8.0, -3.0),
                           likelihood_means=(0.0, -5.0), sigma=math.sqrt(10.0 / math.log(4.0)),
                           opponent_goals=((-4.0,),), start_y_h=(6.0, 14.0),
                           ego_lateral_speed=3.0),
              config=dict(opponent_y=(-2.2, 14.0), opponent_speed_step=1.0,
                          ego_y=(0.9, 10.8))),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design", choices=sorted(DESIGNS))
    ap.add_argument("--save", default=None)
    ap.add_argument("--all", action="store_true", help="also the avoid variants (for table1)")
    ap.add_argument("--beliefless", action="store_true",
                    help="only robust, pedestrian, segway (no Deception Game value)")
    ap.add_argument("--coarse-x", action="store_true",
                    help="p_x nodes 4 m apart before 84 m and 1 m apart to 96 m (exploration)")
    ap.add_argument("--fine-x", action="store_true",
                    help="p_x nodes 1 m apart before 84 m (the default has 2 m), 0.5 m to 96 m")
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--speed-nodes", type=int, default=6)
    ap.add_argument("--max-iterations", type=int, default=400)
    ap.add_argument("--starts", type=int, default=20000)
    args = ap.parse_args()
    design = DESIGNS[args.design]
    options = design["options"]
    scenario = games.scenario("crossing-5d", **options)
    extra = {}
    if args.coarse_x and args.fine_x:
        raise SystemExit("--coarse-x and --fine-x: expected at most one, got both")
    if args.coarse_x:
        extra["ego_x_nodes"] = COARSE_X
    if args.fine_x:
        extra["ego_x_nodes"] = FINE_X
    config = CrossingGridConfig(speed_nodes=args.speed_nodes, opponent_low_edge="clamp",
                                **design["config"], **extra)
    settings = SolverSettings(tolerance=1e-4, max_iterations=args.max_iterations,
                              dtype=args.dtype)
    tic = time.perf_counter()
    last = {}

    def tick(variant, k, r):
        last[variant] = (k, r)
        if k % 20 == 0:
            print(f"  {variant}: iteration {k}, residual {r:.2e}, "
                  f"{time.perf_counter() - tic:.0f} s", flush=True)

    variants = ALL_VARIANTS if args.all else VARIANTS
    if args.beliefless:
        variants = ("robust", "pedestrian", "segway")
    values = solve_variants(scenario, config, settings, variants=variants, on_iteration=tick)
    x, b = scenario.initial_distributions["default"].draw(np.random.default_rng(0), args.starts)
    keep = scenario.margins.failure(x) >= 0
    out = {"design": args.design,
           "solve_s": round(time.perf_counter() - tic, 1),
           "starts": int(keep.sum()),
           "iterations": {k: v.report.get("iterations") for k, v in values.items()},
           "status": {k: v.report.get("status") for k, v in values.items()}}
    for name in VARIANTS:
        if name in values:
            v = values[name].value_of(x[keep], b[keep])
            out[name] = round(float(np.mean(v >= 0)), 3)
    if "deception-game" not in values:
        print(json.dumps(out), flush=True)
        return
    vdg = values["deception-game"].value_of(x[keep], b[keep])
    out["rejected_vdg_0.02"] = round(float(np.mean(~(vdg >= 0.02))), 3)
    p = b[keep, 0]
    for lo, hi in ((0.0, 0.2), (0.2, 0.5), (0.5, 0.8), (0.8, 1.0)):
        sel = (p >= lo) & (p < hi)
        out[f"dg_b[{lo},{hi})"] = round(float(np.mean(vdg[sel] >= 0.02)), 3)
    if args.save:
        save_values(args.save, values, settings=settings.as_dict(),
                    scenario_options=json.loads(json.dumps(options)),
                    command=f"grid_redesign_sweep.py {args.design}")
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()

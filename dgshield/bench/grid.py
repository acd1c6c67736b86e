"""``dgshield bench grid``: cost of the exact crossing-5d grid backup.

Rows
----
* ``grid-backup-small`` (ns per grid point per iteration): one separable backup
  (``LineGame.separable_backup``, float32) of the Deception Game variant on a small grid
  (belief 21 x y_h 6 x p_y 50 x v 4 x p_x 6 = 151 k points), against ``baseline`` = the plain
  vectorised numpy reference backup written below (for every ego control and opponent speed:
  next states of all nodes, then a generic 2^5-corner multilinear gather; min over the
  admissible opponent speeds, max over the ego controls), same problem, same run. Both give the
  same values (checked, ``max_abs_diff``). ``ratio_to_baseline`` = ours / baseline.
* ``grid-backup-default`` (ns per point per iteration; full run only): the same backup on the
  default grid (60.7 M points), median of 3.
* ``grid-solve-default-estimate`` (s; full run only): that backup time times the iteration counts
  of the two belief-space variants (``deception-game``, ``deception-game-avoid``) recorded by the
  last default solve in the cache (``dgshield solve-grid``), plus the recorded times of the
  belief-less variants, when there is one; the solve's own measured times are reported beside it
  as ``recorded_solve_time_s``.

Every backup runs with the solver's default threads (one per core, ``SolverSettings.threads``).

The 2-core machine is shared: ``loadavg_1min`` is recorded; treat figures as +-30 %.
"""

from __future__ import annotations

import time

import numpy as np

from games import scenario as make_scenario
from learned_values.grid.crossing import CrossingGridConfig, build_game
from learned_values.grid.game import SolverSettings
from learned_values.grid.io import default_solution_path, read_metadata

from ._targets import target
from ._timing import environment

SMALL = CrossingGridConfig(opponent_y=(2.0, 3.0), speed_nodes=4,
                           ego_x_nodes=(80.0, 88.0, 90.0, 92.0, 98.0, 104.0))


def reference_backup(game, values: np.ndarray) -> np.ndarray:
    """Plain numpy: for each (a, w, u), next states of every node, multilinear interpolation
    by gathering the 32 cell corners, edge rules as in the solver; then min over u, max over
    (a, w). Independent of the solver's separable code path."""
    grid = game.grid
    axes = grid.axes
    shape = grid.shape
    pts = grid.points().reshape(-1, 5)
    flat = values.reshape(-1).astype(np.float64)
    strides = np.array([int(np.prod(shape[k + 1:])) for k in range(5)])
    b_idx = np.arange(shape[0]).repeat(int(np.prod(shape[1:])))
    y_axis, p_axis, x_axis = axes[1], axes[2], axes[4]
    beyond_flat = np.broadcast_to(game.beyond_x_value[None, :, :, None, None], shape).reshape(-1)
    best = np.full(pts.shape[0], -np.inf)
    for a in game.accelerations:
        nxt_ego = game.ego_model().step_unchecked(
            np.stack([pts[:, 4], pts[:, 2], pts[:, 3]], axis=-1),
            np.broadcast_to(np.array([a, 0.0]), (pts.shape[0], 2)))
        for w in game.lateral_speeds:
            worst = np.full(pts.shape[0], np.inf)
            for j, u in enumerate(game.opponent_speeds):
                q = np.stack([game.belief_next[b_idx, j], pts[:, 1] + u * game.dt,
                              pts[:, 2] + w * game.dt, nxt_ego[:, 2], nxt_ego[:, 0]], axis=-1)
                index, frac, inside = [], [], np.ones(q.shape[0], bool)
                for k in range(5):
                    ax = axes[k]
                    if ax.size == 1:
                        index.append(np.zeros(q.shape[0], np.int64))
                        frac.append(np.zeros(q.shape[0]))
                        continue
                    qc = np.clip(q[:, k], ax[0], ax[-1])
                    i = np.clip(np.searchsorted(ax, qc, side="right") - 1, 0, ax.size - 2)
                    index.append(i)
                    frac.append((qc - ax[i]) / (ax[i + 1] - ax[i]))
                    inside &= (q[:, k] >= ax[0] - 1e-9) & (q[:, k] <= ax[-1] + 1e-9)
                val = np.zeros(q.shape[0])
                for corner in range(32):
                    wgt = np.ones(q.shape[0])
                    off = np.zeros(q.shape[0], np.int64)
                    for k in range(5):
                        if corner >> k & 1:
                            if axes[k].size == 1:
                                wgt = wgt * 0.0
                                continue
                            wgt = wgt * frac[k]
                            off = off + (index[k] + 1) * strides[k]
                        else:
                            wgt = wgt * (1.0 - frac[k])
                            off = off + index[k] * strides[k]
                    val += wgt * flat[np.minimum(off, flat.size - 1)]
                # edge rules: beyond p_x (at the next lateral nodes), off-road, opponent off-axis
                beyond = q[:, 4] > x_axis[-1] + 1e-9
                shift_y = int(round(u * game.dt / (y_axis[1] - y_axis[0])))
                shift_p = int(round(w * game.dt / (p_axis[1] - p_axis[0])))
                src = np.arange(pts.shape[0]) + shift_y * strides[1] + shift_p * strides[2]
                val = np.where(beyond, beyond_flat[np.clip(src, 0, flat.size - 1)], val)
                if game.next_failure is not None:  # the exact failure margin at the next state
                    val = np.minimum(val, game.next_failure(q[:, 1], q[:, 2], q[:, 3], q[:, 4]))
                val = np.where(q[:, 2] < p_axis[0] - 1e-9, game.off_grid_y_value[0], val)
                val = np.where(q[:, 2] > p_axis[-1] + 1e-9, game.off_grid_y_value[1], val)
                ok = game.opponent_allowed[b_idx, j] & (q[:, 1] >= y_axis[0] - 1e-9) & \
                    (q[:, 1] <= y_axis[-1] + 1e-9) & (inside | beyond | (q[:, 2] < p_axis[0])
                                                      | (q[:, 2] > p_axis[-1]))
                worst = np.where(ok, np.minimum(worst, val), worst)
            best = np.maximum(best, worst)
    return best.reshape(shape)


def _time(fn, repeat: int) -> float:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return float(np.median(samples))


def run(quick: bool = False) -> list[dict]:
    env = environment()
    threads = SolverSettings().resolved_threads
    env = {**env, "threads": threads}
    scenario = make_scenario("crossing-5d")
    game, _ = build_game(scenario, "deception-game", SMALL)
    rng = np.random.default_rng(0)
    values = (game.initial_values(np.float32) + rng.normal(0, 0.1, game.grid.shape)).astype(
        np.float32)
    out = np.empty_like(values)
    game.separable_backup(values, out=out)  # warm-up (builds the interpolation matrices)
    ours = _time(lambda: game.separable_backup(values, out=out, threads=threads),
                 3 if quick else 5)
    ref_values = values.astype(np.float64)
    ref_time = _time(lambda: reference_backup(game, ref_values), 1)
    ref = reference_backup(game, ref_values)
    diff = float(np.max(np.abs(ref - game.separable_backup(values.astype(np.float64)))))
    n = game.grid.size
    rows = [{"name": "grid-backup-small", "unit": "ns/point/iteration", "value": 1e9 * ours / n,
             "baseline": 1e9 * ref_time / n, "ratio_to_baseline": ours / ref_time,
             "grid_shape": list(game.grid.shape), "grid_points": n, "max_abs_diff": diff,
             "controls": f"{len(game.accelerations) * len(game.lateral_speeds)} x "
                         f"{len(game.opponent_speeds)}", **env}]
    if quick:
        return rows
    full, _ = build_game(scenario, "deception-game", CrossingGridConfig())
    v_full = full.initial_values(np.float32)
    o_full = np.empty_like(v_full)
    full.separable_backup(v_full, out=o_full)
    t_full = _time(lambda: full.separable_backup(v_full, out=o_full, threads=threads), 3)
    rows.append({"name": "grid-backup-default", "unit": "ns/point/iteration",
                 "value": 1e9 * t_full / full.grid.size, "seconds_per_iteration": t_full,
                 "grid_shape": list(full.grid.shape), "grid_points": full.grid.size,
                 "yardstick": "hj_reachability (JAX, continuous time): about 13000 ns/point "
                              "on a 21^5 grid on this machine", **env})
    path = default_solution_path(scenario)
    if path.exists():
        meta = read_metadata(path)
        recorded = {k: v["report"] for k, v in meta["variants"].items()}
        belief = [k for k in recorded if k.startswith("deception-game")]
        iters = {k: recorded[k]["iterations"] for k in belief}
        rest = sum(r["solve_time_s"] for k, r in recorded.items() if k not in belief)
        total = sum(r["solve_time_s"] for r in recorded.values())
        rows.append({"name": "grid-solve-default-estimate", "unit": "s",
                     "value": t_full * sum(iters.values()) + rest, "iterations": iters,
                     "belief_less_recorded_s": rest, "variants": sorted(recorded),
                     "recorded_solve_time_s": total,
                     **target("value < 600 s", ("value", "<", 600)), **env})
    return rows

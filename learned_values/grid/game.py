"""Exact grid dynamic programming of a discrete-time reach-avoid game (paper eq. 6).

The fixed point of::

    V(z) = min{ g(z), max{ l(z), max_{u_e} min_{u_o in U(z)} V(F(z, u_e, u_o)) } }

is found by value iteration from ``V_0 = min(g, l)``, with ``V(F(...))`` read off the grid by
multilinear interpolation, until the sup-norm change between two iterates is below a tolerance or
an iteration cap is reached (``SolveStatus``; both reported in ``ConvergenceReport``).

The same code solves the avoid-only (safety) game, ``objective="avoid"``::

    V(z) = min{ g(z), max_{u_e} min_{u_o in U(z)} V(F(z, u_e, u_o)) }

from ``V_0 = g`` (the iterates then decrease to the largest fixed point): ``V(z) >= 0`` where the
ego can stay out of the failure set for ever, whether or not it ever reaches the target. Policies
use it outside their reach-avoid set (``policies``), where the reach-avoid value's argmax
prefers an approach that fails by a little to a stop that never reaches.

The game structure (``LineGame``)
---------------------------------
State axes, in this order: ``belief`` (log-odds of the first hypothesis, or one node for a
belief-less game), ``opponent_y`` (an opponent moving on a line), ``ego_y`` (the ego's lateral
position), ``speed`` and ``ego_x`` (the ego's longitudinal speed and position, a point mass with
exact speed bounds, ``games.dynamics.PointMass3D``). Controls: the ego picks an acceleration ``a``
and a lateral speed ``w``; the opponent picks a speed ``u`` from a lattice, admissible at belief
node b when ``opponent_allowed[b, j]`` (the inferred bound of the belief at that node). The next
state is::

    belief'     = belief_next[b, j]            (interpolated on the belief axis)
    opponent_y' = opponent_y + u_j dt          (u_j dt a whole number of opponent_y cells)
    ego_y'      = ego_y + w dt                 (a whole number of ego_y cells)
    (v', x')    = PointMass3D step with a      (bilinear interpolation on (speed, ego_x))

Only ``(speed, ego_x)`` (and off-lattice belief transitions) interpolate; the lateral axes move by
whole cells, which removes the lateral numerical diffusion that makes a chasing opponent look
harmless (reference notes, pitfall 1).

Edges (documented boundary conditions, never extrapolation):

* ``ego_x'`` beyond the last node: the next state is past the last node, which the caller puts at
  or beyond the target line; its value is ``beyond_x_value[opponent_y, ego_y]`` (crossing-5d:
  ``min(road margin, l(x_last))``, the value of a completed trial, a lower bound).
* ``ego_y'`` off the grid: ``off_grid_y_value`` (crossing-5d: the road margin there, < 0).
* ``opponent_y'`` off the grid: that opponent action is not available at that node (the
  opponent is confined to the segment the grid covers). Every node must keep at least one
  admissible action (checked).
  With ``opponent_clamp_low``, an ``opponent_y'`` below the first node is the first node instead
  (for an opponent that only moves down and is harmless there).

With ``next_failure`` given, every interpolated next value is clipped to the exact failure
margin at the next state (``min(V_interp(z'), g(z'))``).

Separable backup
----------------
The ego's longitudinal choice ``a`` acts only on (speed, ego_x), ``w`` only on ego_y, the
opponent only on (belief, opponent_y). So, exactly::

    W_a      = interpolation of V at (v'(a), x'(a))                   one matrix product per a
    O_a      = min_j  W_a[belief_next[:, j], opponent_y + u_j dt]      belief rows, shifts
    Q_{a,w}  = O_a[ego_y + w dt]                                       a shift
    backup   = max_{a, w} Q_{a, w}

(the opponent answers the ego's action, as in max-min; the min over j commutes with the ego_y
shift because neither the admissible set nor the opponent's motion depends on ego_y). This costs
about ``|a| (matmul + |u| + |w|)`` passes over the grid instead of ``|a| |w| |u|``
interpolations; ``brute_force_backup`` computes the same max-min directly, node by node, with
``Grid.interpolate`` (the test reference).
"""

from __future__ import annotations

import enum
import hashlib
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from games.dynamics import PointMass3D

from .lattice import Grid, cell_weights

__all__ = [
    "AXES", "LineGame", "SolverSettings", "SolveStatus", "ConvergenceReport", "GridSolution",
    "solve", "OBJECTIVES",
]

AXES = ("belief", "opponent_y", "ego_y", "speed", "ego_x")
OBJECTIVES = ("reach-avoid", "avoid")


class SolveStatus(enum.Enum):
    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"


@dataclass(frozen=True, kw_only=True)
class SolverSettings:
    """Value-iteration settings.

    tolerance: stop when ``max |V_{k+1} - V_k| < tolerance`` (sup norm over the grid).
    max_iterations: iteration cap (status ``MAX_ITERATIONS`` when reached first).
    dtype: ``"float32"`` (default; the solve is memory-bandwidth bound) or ``"float64"``.
    checkpoint_every: save a resumable checkpoint every this many iterations (0: never).
    threads: threads of the backup's elementwise passes (0: one per CPU core); the values do
        not depend on it.
    """

    tolerance: float = 1e-4
    max_iterations: int = 400
    dtype: str = "float32"
    checkpoint_every: int = 0
    threads: int = 0

    def __post_init__(self):
        if not self.tolerance > 0:
            raise ValueError(f"tolerance: expected > 0, got {self.tolerance}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"max_iterations: expected >= 1, got {self.max_iterations}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype: expected 'float32' or 'float64', got {self.dtype!r}")
        if int(self.checkpoint_every) < 0:
            raise ValueError(f"checkpoint_every: expected >= 0, got {self.checkpoint_every}")
        if int(self.threads) < 0:
            raise ValueError(f"threads: expected >= 0 (0: one per core), got {self.threads}")

    @property
    def resolved_threads(self) -> int:
        return int(self.threads) if self.threads else max(1, os.cpu_count() or 1)

    def as_dict(self) -> dict:
        return {"tolerance": self.tolerance, "max_iterations": int(self.max_iterations),
                "dtype": self.dtype, "checkpoint_every": int(self.checkpoint_every),
                "threads": int(self.threads)}


@dataclass(frozen=True)
class ConvergenceReport:
    status: SolveStatus
    iterations: int
    residual: float
    residuals: tuple[float, ...]
    solve_time_s: float
    grid_points: int
    resumed_from: int = 0

    def as_dict(self) -> dict:
        return {"status": self.status.value, "iterations": self.iterations,
                "residual": self.residual, "solve_time_s": self.solve_time_s,
                "grid_points": self.grid_points, "resumed_from": self.resumed_from,
                "seconds_per_iteration": self.solve_time_s / max(1, self.iterations
                                                                  - self.resumed_from),
                "ns_per_point_per_iteration": 1e9 * self.solve_time_s
                / max(1, self.iterations - self.resumed_from) / max(1, self.grid_points)}


@dataclass(frozen=True)
class GridSolution:
    values: np.ndarray
    report: ConvergenceReport


def _lattice_steps(speeds: np.ndarray, dt: float, axis: np.ndarray, name: str) -> np.ndarray:
    """Whole-cell shifts ``speed * dt / spacing`` (ValueError if not whole)."""
    speeds = np.asarray(speeds, dtype=np.float64)
    if axis.size == 1:
        if np.any(speeds != 0.0):
            raise ValueError(f"{name}: expected only zero speeds on a one-node axis, got {speeds}")
        return np.zeros(speeds.size, dtype=np.int64)
    h = float(np.diff(axis)[0])
    if np.max(np.abs(np.diff(axis) - h)) > 1e-9 * h:
        raise ValueError(f"{name}: expected a uniform axis")
    steps = speeds * dt / h
    whole = np.round(steps)
    if np.max(np.abs(steps - whole)) > 1e-6:
        raise ValueError(f"{name}: expected speeds that move a whole number of cells per step "
                         f"(spacing {h}, dt {dt}), got {speeds.tolist()}")
    return whole.astype(np.int64)


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _thread_pool(n: int) -> ThreadPoolExecutor | None:
    """A shared pool of ``n`` threads (None for one: run inline)."""
    if n <= 1:
        return None
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="grid-backup")
    return _POOLS[n]


def _interpolate_plane(v_rows: np.ndarray, blocks, w_rows: np.ndarray) -> None:
    """``w_rows[:, v, :] = v_rows[:, lo:lo + width, :] @ block`` for every speed block."""
    nx = v_rows.shape[2]
    for v, (lo, width, block) in enumerate(blocks):
        np.matmul(v_rows[:, lo:lo + width, :].reshape(-1, width * nx), block,
                  out=w_rows[:, v, :])


def _min_shifted(ob: np.ndarray, row: np.ndarray, k: int, clamp_low: bool) -> None:
    """``ob[i] = min(ob[i], row[i + k])`` along the first axis where ``i + k`` is on it; with
    ``clamp_low``, rows with ``i + k < 0`` read ``row[0]`` (the opponent stays on the first
    node)."""
    ny = ob.shape[0]
    dst = slice(max(0, -k), ny - max(0, k))
    src = slice(max(0, k), ny - max(0, -k))
    np.minimum(ob[dst], row[src], out=ob[dst])
    if k < 0 and clamp_low:
        np.minimum(ob[:-k], row[0:1], out=ob[:-k])


def _run(pool: ThreadPoolExecutor | None, fn, parts):
    """``[fn(part) for part in parts]``, on the pool's threads when there is one."""
    if pool is None:
        return [fn(part) for part in parts]
    return list(pool.map(fn, parts))


@dataclass(frozen=True, kw_only=True)
class LineGame:
    """The discretised game; see the module docstring. Arrays on nodes use the grid's axis
    order ``AXES``; ``failure`` and ``target`` have shape ``grid.shape[1:]`` (no belief axis:
    margins depend on the physical state only). ``next_failure(opponent_y, ego_y, speed, ego_x)``
    (broadcasting arrays), if given, is the exact failure margin: every interpolated next value
    is clipped to it, ``min(V_interp(z'), g(z'))`` (valid since V <= g; interpolation
    overestimates a convex margin such as a distance, reference notes pitfall 2)."""

    grid: Grid
    dt: float
    accelerations: np.ndarray
    lateral_speeds: np.ndarray
    opponent_speeds: np.ndarray
    belief_next: np.ndarray
    opponent_allowed: np.ndarray
    failure: np.ndarray
    target: np.ndarray
    beyond_x_value: np.ndarray
    off_grid_y_value: tuple[float, float]
    speed_bounds: tuple[float, float]
    next_failure: Callable[..., np.ndarray] | None = None
    objective: str = "reach-avoid"
    opponent_clamp_low: bool = False
    _derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective: expected one of {OBJECTIVES}, got {self.objective!r}")
        if self.grid.names != AXES:
            raise ValueError(f"grid: expected axes {AXES}, got {self.grid.names}")
        shape = self.grid.shape
        ko = np.asarray(self.opponent_speeds).size
        for name, arr, want in (("belief_next", self.belief_next, (shape[0], ko)),
                                ("opponent_allowed", self.opponent_allowed, (shape[0], ko)),
                                ("failure", self.failure, shape[1:]),
                                ("target", self.target, shape[1:]),
                                ("beyond_x_value", self.beyond_x_value, shape[1:3])):
            if np.shape(arr) != want:
                raise ValueError(f"{name}: expected shape {want}, got {np.shape(arr)}")
        if not self.dt > 0:
            raise ValueError(f"dt: expected > 0, got {self.dt}")
        speed = self.grid.axis("speed")
        lo, hi = self.speed_bounds
        if abs(speed[0] - lo) > 1e-9 or abs(speed[-1] - hi) > 1e-9:
            raise ValueError(f"speed axis: expected to span the speed bounds {self.speed_bounds},"
                             f" got [{speed[0]}, {speed[-1]}]")
        d = self._derived
        d["k_opp"] = _lattice_steps(self.opponent_speeds, self.dt,
                                    self.grid.axis("opponent_y"), "opponent_speeds")
        d["k_lat"] = _lattice_steps(self.lateral_speeds, self.dt, self.grid.axis("ego_y"),
                                    "lateral_speeds")
        belief = self.grid.axis("belief")
        nxt = np.asarray(self.belief_next, dtype=np.float64)
        tol = 1e-9 * max(1.0, float(belief[-1] - belief[0]))
        if np.any(nxt < belief[0] - tol) or np.any(nxt > belief[-1] + tol):
            raise ValueError("belief_next: expected next beliefs inside the belief axis")
        i0, t, _ = cell_weights(belief, nxt)
        t = np.where(t < 1e-9, 0.0, t)
        snap = t > 1.0 - 1e-9  # exactly on the upper node: use it with weight 0 above
        i0 = np.where(snap, np.minimum(i0 + 1, belief.size - 1), i0)
        t = np.where(snap, 0.0, t)
        d["b_index"], d["b_frac"] = i0, t
        if not np.all(np.any(self.opponent_allowed, axis=1)):
            raise ValueError("opponent_allowed: expected at least one action at every belief")

    # --- the ego's longitudinal step on the (speed, ego_x) plane -----------------------------
    def ego_model(self) -> PointMass3D:
        return PointMass3D(dt=self.dt, speed_bounds=tuple(self.speed_bounds),
                           accel_bounds=(float(np.min(self.accelerations)),
                                         float(np.max(self.accelerations))),
                           lateral_speed_bounds=(float(np.min(self.lateral_speeds)),
                                                 float(np.max(self.lateral_speeds))))

    def longitudinal_next(self, a: float) -> tuple[np.ndarray, np.ndarray]:
        """``(v', x')`` of every (speed, ego_x) node under acceleration ``a``, ``(V, X)``."""
        v = self.grid.axis("speed")
        x = self.grid.axis("ego_x")
        vv, xx = np.meshgrid(v, x, indexing="ij")
        state = np.stack([xx, np.zeros_like(xx), vv], axis=-1)
        control = np.broadcast_to(np.array([a, 0.0]), state.shape[:-1] + (2,))
        nxt = self.ego_model().step_unchecked(state, control)
        return nxt[..., 2], nxt[..., 0]

    def interpolation_matrix(self, a: float) -> tuple[np.ndarray, np.ndarray]:
        """``(M, beyond)``: ``W_plane = V_plane @ M`` for next states inside, and the mask of
        plane nodes whose next state lies beyond the last ego_x node."""
        v_axis, x_axis = self.grid.axis("speed"), self.grid.axis("ego_x")
        nv, nx = v_axis.size, x_axis.size
        v_next, x_next = self.longitudinal_next(a)
        iv, tv, ok_v = cell_weights(v_axis, v_next)
        ix, tx, ok_x = cell_weights(x_axis, x_next)
        if not np.all(ok_v):
            raise ValueError("speed axis: a next speed left the axis")
        if np.any(x_next < x_axis[0] - 1e-9):
            raise ValueError("ego_x axis: a next position fell below the first node")
        beyond = ~ok_x
        m = np.zeros((nv * nx, nv * nx))
        dst = np.arange(nv * nx).reshape(nv, nx)
        for cv, wv in ((0, 1.0 - tv), (1, tv)):
            for cx, wx in ((0, 1.0 - tx), (1, tx)):
                jv = np.minimum(iv + cv, nv - 1)
                jx = np.minimum(ix + cx, nx - 1)
                w = np.where(beyond, 0.0, wv * wx)
                np.add.at(m, ((jv * nx + jx).ravel(), dst.ravel()), w.ravel())
        return m, beyond.ravel()

    # --- backups -------------------------------------------------------------------------------
    def next_failure_nodes(self, a: float) -> np.ndarray | None:
        """``g`` at the next (v', x') of every (opponent_y, ego_y, speed, ego_x) node under ``a``
        (lateral coordinates unshifted: the shifts come later in the backup), or None."""
        if self.next_failure is None:
            return None
        v_next, x_next = self.longitudinal_next(a)
        y_o, y_e = self.grid.axis("opponent_y"), self.grid.axis("ego_y")
        return np.asarray(self.next_failure(y_o[:, None, None, None], y_e[None, :, None, None],
                                            v_next[None, None], x_next[None, None]))

    def _prepare(self, dtype):
        """Per acceleration: the (speed, ego_x) interpolation as banded blocks, the plane
        columns beyond the last ego_x node, and the exact next failure margins (or None).

        The next speed depends on the speed alone, so the rows of the interpolation matrix M
        that feed the plane block of speed node v lie in two consecutive speed rows
        ``lo(v), lo(v) + 1``: ``W[:, v, :] = V[:, lo:lo + 2, :] @ M[lo, v]`` with a
        ``(2 nx, nx)`` block, about nv / 2 times fewer operations than the dense ``V @ M``."""
        key = ("prep", np.dtype(dtype).str)
        if key not in self._derived:
            nv, nx = self.grid.shape[3], self.grid.shape[4]
            prep = []
            for a in self.accelerations:
                m, beyond = self.interpolation_matrix(float(a))
                g_next = self.next_failure_nodes(float(a))
                blocks = []
                for v in range(nv):
                    cols = m[:, v * nx:(v + 1) * nx]
                    rows = np.flatnonzero(np.any(cols != 0.0, axis=1)) // nx
                    lo = 0 if nv < 2 else int(min(rows.min() if rows.size else 0, nv - 2))
                    width = min(2, nv)
                    if rows.size and rows.max() >= lo + width:
                        raise AssertionError("interpolation: expected next speeds within two "
                                             "consecutive speed nodes")
                    blocks.append((lo, width, np.ascontiguousarray(
                        cols[lo * nx:(lo + width) * nx], dtype=dtype)))
                prep.append((blocks, np.flatnonzero(beyond),
                             None if g_next is None else g_next.astype(dtype)))
            self._derived[key] = prep
        return self._derived[key]

    def separable_backup(self, values: np.ndarray, out: np.ndarray | None = None, *,
                         threads: int = 1) -> np.ndarray:
        """``max_{a,w} min_{u admissible} V(F(z, a, w, u))`` at every node (the separable form
        of the module docstring). ``values`` has ``grid.shape``. ``threads`` > 1 splits the
        belief rows of the elementwise passes over that many threads (numpy releases the GIL);
        the result does not depend on it (min and max are exact)."""
        shape = self.grid.shape
        nb, ny, npy, nv, nx = shape
        dtype = values.dtype
        plane = nv * nx
        prep = self._prepare(dtype)
        beyond_vals = np.asarray(self.beyond_x_value, dtype=dtype)
        k_opp, k_lat = self._derived["k_opp"], self._derived["k_lat"]
        b_index, b_frac = self._derived["b_index"], self._derived["b_frac"]
        allowed = np.asarray(self.opponent_allowed, dtype=bool)
        w_buf = np.empty(shape, dtype=dtype)
        o_buf = np.empty(shape, dtype=dtype)
        any_frac = bool(np.any(b_frac[allowed] > 0.0))
        wc_buf = np.empty(shape, dtype=dtype) if any_frac else w_buf
        out = np.empty(shape, dtype=dtype) if out is None else out
        low, high = (np.asarray(v, dtype=dtype) for v in self.off_grid_y_value)
        v_rows = values.reshape(-1, nv, nx)
        w_rows = w_buf.reshape(-1, nv, nx)
        rows_of = [list(part) for part in np.array_split(np.arange(nb), max(1, min(threads, nb)))
                   if part.size]
        pool = _thread_pool(len(rows_of))
        # the admissible (speed j, shift k) pairs of every belief row
        moves = [[(j, int(k)) for j, k in enumerate(k_opp) if abs(k) < ny and allowed[b, j]]
                 for b in range(nb)]

        def opponent_and_lateral(bs, g_next, first):
            """Belief rows ``bs``: the opponent's minimum, then the max over lateral shifts
            into ``out`` (``g_next`` clips the belief-interpolated rows)."""
            tmp = np.empty(shape[1:], dtype=dtype) if any_frac else None
            for b in bs:
                ob = o_buf[b]
                ob.fill(np.inf)
                for j, k in moves[b]:
                    i0, t = b_index[b, j], b_frac[b, j]
                    if t == 0.0:
                        row = (w_buf if g_next is None else wc_buf)[i0]
                    else:  # interpolate in belief first, then clip (as the 5-D reference)
                        np.multiply(w_buf[i0], dtype.type(1.0 - t), out=tmp)
                        tmp += dtype.type(t) * w_buf[i0 + 1]
                        if g_next is not None:
                            np.minimum(tmp, g_next, out=tmp)
                        row = tmp
                    _min_shifted(ob, row, k, self.opponent_clamp_low)
                if np.isinf(ob).any():
                    return False
                ob_out = out[b]
                for n_k, k in enumerate(k_lat):
                    dst = slice(max(0, -k), npy - max(0, k))
                    src = slice(max(0, k), npy - max(0, -k))
                    if first and n_k == 0:
                        ob_out.fill(-np.inf)
                    np.maximum(ob_out[:, dst], ob[:, src], out=ob_out[:, dst])
                    if k > 0:
                        np.maximum(ob_out[:, npy - k:], high, out=ob_out[:, npy - k:])
                    elif k < 0:
                        np.maximum(ob_out[:, :-k], low, out=ob_out[:, :-k])
            return True

        for n_a, (blocks, beyond_cols, g_next) in enumerate(prep):
            _interpolate_plane(v_rows, blocks, w_rows)
            if beyond_cols.size:
                flat = w_buf.reshape(nb, ny, npy, plane)
                flat[..., beyond_cols] = beyond_vals[None, :, :, None]
            if g_next is not None:  # clip at the exact next failure margin, every belief row
                # first (the opponent's rows are read across belief rows)
                _run(pool, lambda bs, g=g_next: [np.minimum(w_buf[b], g, out=wc_buf[b])
                                                 for b in bs], rows_of)
            ok = _run(pool, lambda bs, g=g_next, f=(n_a == 0): opponent_and_lateral(bs, g, f),
                      rows_of)
            if not all(ok):
                raise ValueError("opponent: expected an admissible action inside the grid at "
                                 "every node, found a node with none")
        return out

    def next_values(self, values: np.ndarray, a: float, w: float, j: int) -> np.ndarray:
        """Value of the next state of every node under ``(a, w, u_j)``, by the edge rules and
        ``Grid.interpolate`` on the full 5-D next state (NaN where u_j leaves the opponent_y
        axis or is not admissible)."""
        g = self.grid
        pts = g.points()
        b_next = np.asarray(self.belief_next, dtype=np.float64)[:, j]
        pts[..., 0] = b_next[:, None, None, None, None]
        pts[..., 1] += self.opponent_speeds[j] * self.dt
        if self.opponent_clamp_low:
            pts[..., 1] = np.maximum(pts[..., 1], g.axes[1][0])
        pts[..., 2] += w * self.dt
        ego = np.stack([pts[..., 4], pts[..., 2], pts[..., 3]], axis=-1)
        nxt = self.ego_model().step_unchecked(
            ego, np.broadcast_to(np.array([a, 0.0]), ego.shape[:-1] + (2,)))
        pts[..., 3], pts[..., 4] = nxt[..., 2], nxt[..., 0]

        def tol(axis):
            return 1e-9 * max(1.0, float(axis[-1] - axis[0]))

        out = g.interpolate(values, pts)
        y_axis, p_axis, x_axis = g.axes[1], g.axes[2], g.axes[4]
        beyond = pts[..., 4] > x_axis[-1] + tol(x_axis)
        lateral = Grid((y_axis, p_axis), ("opponent_y", "ego_y"))
        out = np.where(beyond, lateral.interpolate(self.beyond_x_value, pts[..., 1:3]), out)
        if self.next_failure is not None:
            out = np.minimum(out, self.next_failure(pts[..., 1], pts[..., 2], pts[..., 3],
                                                    pts[..., 4]))
        out = np.where(pts[..., 2] < p_axis[0] - tol(p_axis), self.off_grid_y_value[0], out)
        out = np.where(pts[..., 2] > p_axis[-1] + tol(p_axis), self.off_grid_y_value[1], out)
        off_y = (pts[..., 1] < y_axis[0] - tol(y_axis)) | (pts[..., 1] > y_axis[-1] + tol(y_axis))
        admissible = np.asarray(self.opponent_allowed, bool)[:, j][:, None, None, None, None]
        return np.where(off_y | ~admissible, np.nan, out)

    def brute_force_backup(self, values: np.ndarray) -> np.ndarray:
        """The same max-min as ``separable_backup`` from full 5-D next states (for tests)."""
        best = np.full(self.grid.shape, -np.inf)
        for a in self.accelerations:
            for w in self.lateral_speeds:
                worst = np.full(self.grid.shape, np.inf)
                for j in range(np.asarray(self.opponent_speeds).size):
                    q = self.next_values(values, float(a), float(w), j)
                    worst = np.where(np.isnan(q), worst, np.minimum(worst, q))
                best = np.maximum(best, worst)
        return best

    def signature(self) -> str:
        """A digest of everything the backup depends on (checkpoints are resumed only when it
        matches)."""
        h = hashlib.sha256(self.objective.encode())
        for arr in (*self.grid.axes, self.accelerations, self.lateral_speeds,
                    self.opponent_speeds, self.belief_next, self.opponent_allowed, self.failure,
                    self.target, self.beyond_x_value, np.array(self.off_grid_y_value),
                    np.array(self.speed_bounds), np.array([self.dt])):
            h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        for a in self.accelerations:
            g_next = self.next_failure_nodes(float(a))
            h.update(b"none" if g_next is None else np.ascontiguousarray(g_next).tobytes())
        return h.hexdigest()[:20]

    def initial_values(self, dtype) -> np.ndarray:
        """``min(g, l)`` (reach-avoid) or ``g`` (avoid) on every node."""
        v0 = self.failure if self.objective == "avoid" else np.minimum(self.failure, self.target)
        return np.array(np.broadcast_to(v0, self.grid.shape), dtype=dtype, order="C", copy=True)

    def apply_margins(self, backup: np.ndarray) -> np.ndarray:
        """``min(g, max(l, backup))`` (reach-avoid) or ``min(g, backup)`` (avoid), in place."""
        g = np.asarray(self.failure, dtype=backup.dtype)
        if self.objective != "avoid":
            np.maximum(backup, np.asarray(self.target, dtype=backup.dtype), out=backup)
        np.minimum(backup, g, out=backup)
        return backup


def solve(game: LineGame, settings: SolverSettings | None = None, *,
          on_iteration: Callable[[int, float], None] | None = None,
          checkpoint: str | Path | None = None, backup: str = "separable") -> GridSolution:
    """Value iteration to the fixed point (see the module docstring).

    ``on_iteration(k, residual)`` is called after every iteration (progress bars, logs).
    ``checkpoint``: a ``.npz`` path; with ``settings.checkpoint_every > 0`` the iterate is saved
    there periodically, and an existing checkpoint of the same game (``LineGame.signature``) is
    resumed from.
    ``backup``: ``"separable"`` (default) or ``"brute-force"`` (tests).
    """
    settings = SolverSettings() if settings is None else settings
    if backup not in ("separable", "brute-force"):
        raise ValueError(f"backup: expected 'separable' or 'brute-force', got {backup!r}")
    dtype = np.dtype(settings.dtype)
    values = game.initial_values(dtype)
    residuals: list[float] = []
    start_iteration = 0
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is not None and ckpt.exists():
        with np.load(ckpt) as data:
            if str(data["signature"]) == game.signature():
                values = data["values"].astype(dtype)
                residuals = [float(r) for r in data["residuals"]]
                start_iteration = int(data["iteration"])
    start = time.perf_counter()
    status = SolveStatus.MAX_ITERATIONS
    buffer = np.empty_like(values)
    iteration = start_iteration
    residual = math.inf if not residuals else residuals[-1]
    while iteration < settings.max_iterations:
        if backup == "separable":
            new = game.separable_backup(values, out=buffer, threads=settings.resolved_threads)
        else:
            new = game.brute_force_backup(values.astype(np.float64)).astype(dtype)
        game.apply_margins(new)
        residual = float(np.max(np.abs(new - values)))
        values, buffer = new, values
        iteration += 1
        residuals.append(residual)
        if on_iteration is not None:
            on_iteration(iteration, residual)
        if ckpt is not None and settings.checkpoint_every and \
                iteration % settings.checkpoint_every == 0:
            tmp = ckpt.with_suffix(".tmp.npz")
            np.savez(tmp, values=values, residuals=np.array(residuals), iteration=iteration,
                     signature=np.array(game.signature()))
            tmp.replace(ckpt)
        if residual < settings.tolerance:
            status = SolveStatus.CONVERGED
            break
    if residuals and residuals[-1] < settings.tolerance:
        status = SolveStatus.CONVERGED
    report = ConvergenceReport(status=status, iterations=iteration, residual=residual,
                               residuals=tuple(residuals),
                               solve_time_s=time.perf_counter() - start,
                               grid_points=game.grid.size, resumed_from=start_iteration)
    return GridSolution(values=values, report=report)

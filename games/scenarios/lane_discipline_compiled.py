"""``RouteCorridorSet.box`` compiled (numba): the lane-discipline steering interval row by row.

The numpy reference (``RouteCorridorSet.reference_box``) spends its time between small array
calls: 8-17 ms per call at batch 1 on one core. This kernel is the same computation written
for one row, in the same order and with the same expressions (route frame, slacks, the grid of
steerings, the bisections, the route with the largest slack, the midpoint when both edges
bind), so that it returns the same intervals; ``tests/test_lane_discipline.py`` compares the two
on random states with Hypothesis and on simulated episodes. The route geometry and every
constant that the reference derives from the set's parameters are computed once here by the
same numpy expressions (``CorridorProgram``), so only per-state arithmetic runs in the kernel.

No fast-math flags: reassociation or FMA contraction would move the slacks by rounding, and a
slack within rounding of 0 decides a bisection step. The remaining difference from the
reference is the libm behind numba's and numpy's ``sin`` / ``cos`` / ``atan2`` / ``tan``: where
they agree to the last bit (as on the machines measured, docs/intersection.md) the intervals are
identical; otherwise a slack within a few ulps of 0 could flip one comparison.

This module imports numba; ``games.scenarios.lane_discipline`` imports it on the first call of
``box`` (``import games`` and ``import shield`` stay free of numba). Like every numba kernel it
does not check shapes: ``RouteCorridorSet.box`` validates and flattens its input first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..jit import HAVE_NUMBA, njit

__all__ = ["CorridorProgram", "corridor_program", "steering_intervals", "HAVE_NUMBA"]

# columns of ``CorridorProgram.routes``
(_START0, _START1, _HEADING, _ENTRY, _RADIUS, _TURN_ABS, _ARC, _D00, _D01, _C0, _C1, _R0, _R1,
 _P20, _P21, _D20, _D21, _SIDE, _REF_ANGLE) = range(19)
_ROUTE_COLUMNS = 19
# entries of ``CorridorProgram.params``
(_HALF_WIDTH, _WHEELBASE, _DT, _A_LO, _A_HI, _SPEED_MAX, _LO_D, _HI_D) = range(8)


@dataclass(frozen=True)
class CorridorProgram:
    """A ``RouteCorridorSet`` as arrays. ``routes (R, 19)``: per route the columns above (start,
    heading, entry, radius, |turn|, arc length, entry direction d0, arc centre, ``p1 -
    centre``, exit point p2, exit direction d2, turn side, ``atan2`` of ``p1 - centre``);
    ``offsets (P,)`` the axis points, ``turns (P,)`` their velocity turn under the return
    manoeuvre, ``radii (R, P)`` their radius relative to each route; ``grid (G,)`` the coarse
    steerings; ``params (8,)``: half width, wheelbase, dt, acceleration box, speed max, steering
    range of the search; ``iterations`` bisections."""

    routes: np.ndarray
    offsets: np.ndarray
    turns: np.ndarray
    radii: np.ndarray
    grid: np.ndarray
    params: np.ndarray
    iterations: int


def corridor_program(corridor) -> CorridorProgram:
    """Encode ``corridor`` (a ``RouteCorridorSet``) with the reference's own numpy expressions."""
    rows = []
    for r in corridor.routes:
        d0, p1, centre, p2, d2, side = r._pieces()
        ref = p1 - centre
        rows.append([r.start[0], r.start[1], r.heading, r.entry, r.radius, abs(r.turn),
                     r.arc_length, d0[0], d0[1], centre[0], centre[1], ref[0], ref[1], p2[0],
                     p2[1], d2[0], d2[1], side, np.arctan2(ref[1], ref[0])])
    kappa0 = np.tan(corridor.return_steering) / corridor.wheelbase
    off = np.asarray(corridor.axis_offsets, float)
    turns = np.arctan2(off, 1.0 / kappa0)
    radii = np.stack([1.0 / (1.0 / np.hypot(1.0 / kappa0, off) - corridor._route_curvature(r))
                      for r in corridor.routes])
    lo_d = max(-corridor.return_steering, corridor.control_lower[1])
    hi_d = min(corridor.return_steering, corridor.control_upper[1])
    params = np.array([corridor.half_width, corridor.wheelbase, corridor.dt,
                       corridor.control_lower[0], corridor.control_upper[0],
                       corridor.speed_max, lo_d, hi_d], float)
    return CorridorProgram(
        routes=np.ascontiguousarray(np.array(rows, float).reshape(-1, _ROUTE_COLUMNS)),
        offsets=off, turns=np.ascontiguousarray(turns, float),
        radii=np.ascontiguousarray(radii, float),
        grid=np.linspace(lo_d, hi_d, corridor.grid), params=params,
        iterations=int(corridor.iterations))


def steering_intervals(program: CorridorProgram, pose: np.ndarray) -> np.ndarray:
    """``(N, 2)`` steering ``[lower, upper]`` for poses ``(N, 4)`` (x, y, v, psi), float64 and
    C-contiguous (``RouteCorridorSet.box`` prepares them)."""
    out = np.empty((pose.shape[0], 2))
    _intervals(program.routes, program.offsets, program.turns, program.radii, program.grid,
               program.params, program.iterations, pose, out)
    return out


@njit(cache=True, nogil=True)
def _wrap(x):
    """``np.mod(x, 2 pi) - pi``: Python's float ``%`` is numpy's floor-mod (fmod, then the
    divisor's sign)."""
    return x % (2 * np.pi) - np.pi


@njit(cache=True, nogil=True)
def _min(a, b):
    """``np.minimum``: NaN if either is."""
    if a != a or b != b:
        return np.nan
    return a if a <= b else b


@njit(cache=True, nogil=True)
def _point(rt, i, s):
    """``Route.point(s)`` of route ``i``: ``(x, y, heading)``."""
    entry, arc = rt[i, _ENTRY], rt[i, _ARC]
    m = min(s, entry)
    clipped = min(max(s - entry, 0.0), arc)
    phi = rt[i, _SIDE] * clipped / rt[i, _RADIUS]
    if s <= entry:
        x = rt[i, _START0] + m * rt[i, _D00]
        y = rt[i, _START1] + m * rt[i, _D01]
        h = rt[i, _HEADING]
    elif s <= entry + arc:
        c, sn = math.cos(phi), math.sin(phi)
        x = rt[i, _C0] + (c * rt[i, _R0] - sn * rt[i, _R1])
        y = rt[i, _C1] + (sn * rt[i, _R0] + c * rt[i, _R1])
        h = rt[i, _HEADING] + phi
    else:
        beyond = max(s - entry - arc, 0.0)
        x = rt[i, _P20] + beyond * rt[i, _D20]
        y = rt[i, _P21] + beyond * rt[i, _D21]
        h = rt[i, _HEADING] + phi
    return x, y, _wrap(h + np.pi)


@njit(cache=True, nogil=True)
def _project(rt, i, px, py):
    """``Route.project``: the arc length of route ``i``'s point nearest to ``(px, py)``."""
    entry, arc = rt[i, _ENTRY], rt[i, _ARC]
    s_entry = min((px - rt[i, _START0]) * rt[i, _D00] + (py - rt[i, _START1]) * rt[i, _D01],
                  entry)
    ang = math.atan2(py - rt[i, _C1], px - rt[i, _C0]) - rt[i, _REF_ANGLE]
    ang = rt[i, _SIDE] * _wrap(ang + np.pi)
    s_arc = entry + rt[i, _RADIUS] * min(max(ang, 0.0), rt[i, _TURN_ABS])
    s_exit = entry + arc + max((px - rt[i, _P20]) * rt[i, _D20]
                               + (py - rt[i, _P21]) * rt[i, _D21], 0.0)
    best, best_d = s_entry, np.inf
    for k in range(3):
        s = s_entry if k == 0 else (s_arc if k == 1 else s_exit)
        x, y, _ = _point(rt, i, s)
        dx, dy = x - px, y - py
        d = math.sqrt(dx * dx + dy * dy)
        if d < best_d:  # the first of equal distances, as np.argmin
            best, best_d = s, d
    return best


@njit(cache=True, nogil=True)
def _slacks(rt, i, offsets, turns, radii, half_width, px, py, h):
    """``RouteCorridorSet.slacks`` of route ``i`` at pose ``(px, py, h)``: ``(left, right)``."""
    c, sn = math.cos(h), math.sin(h)
    left, right, bad = np.inf, np.inf, False
    for k in range(offsets.shape[0]):
        qx, qy = px + offsets[k] * c, py + offsets[k] * sn
        s = _project(rt, i, qx, qy)
        rx, ry, hr = _point(rt, i, s)
        dx, dy = qx - rx, qy - ry
        e = -math.sin(hr) * dx + math.cos(hr) * dy
        psi = _wrap(h - hr + np.pi)
        if abs(psi) > np.pi / 2:
            bad = True
        lp, rp = max(psi - turns[k], 0.0), max(-psi - turns[k], 0.0)
        lk = half_width - (e + radii[i, k] * (1.0 - math.cos(lp)))
        rk = half_width - (-e + radii[i, k] * (1.0 - math.cos(rp)))
        left, right = _min(left, lk), _min(right, rk)
    if bad:
        return -np.inf, -np.inf
    return left, right


@njit(cache=True, nogil=True)
def _next_slacks(rt, i, offsets, turns, radii, prm, px, py, h, dists, delta):
    """``RouteCorridorSet._next_slacks``: the worst slacks after one step of ``delta`` over
    the distances ``dists (2,)``."""
    kappa = math.tan(delta) / prm[_WHEELBASE]
    c, sn = math.cos(h), math.sin(h)
    left, right = np.inf, np.inf
    for j in range(2):
        s = dists[j]
        x = kappa * s
        if abs(x) < 1e-9:
            fwd, lat = s, 0.5 * s * x
        else:
            fwd, lat = s * math.sin(x) / x, s * (1.0 - math.cos(x)) / x
        lj, rj = _slacks(rt, i, offsets, turns, radii, prm[_HALF_WIDTH],
                         px + fwd * c - lat * sn, py + fwd * sn + lat * c, h + x)
        left, right = _min(left, lj), _min(right, rj)
    return left, right


@njit(cache=True, nogil=True)
def _distance(v, a, dt, speed_max):
    """One entry of ``RouteCorridorSet._distances``."""
    if a < 0:
        t_hit = v / max(-a, 1e-12)
    elif a > 0:
        t_hit = (speed_max - v) / max(a, 1e-12)
    else:
        t_hit = np.inf
    t = min(max(t_hit, 0.0), dt)
    return v * t + 0.5 * a * t * t + (v + a * t) * (dt - t)


@njit(cache=True, nogil=True)
def _intervals(rt, offsets, turns, radii, grid, prm, iterations, pose, out):
    g = grid.shape[0]
    dists = np.empty(2)
    for n in range(pose.shape[0]):
        px, py, v, h = pose[n, 0], pose[n, 1], pose[n, 2], pose[n, 3]
        dists[0] = _distance(v, prm[_A_LO], prm[_DT], prm[_SPEED_MAX])
        dists[1] = _distance(v, prm[_A_HI], prm[_DT], prm[_SPEED_MAX])
        # the route with the largest slack now (the first of equal ones, as np.argmax)
        i, best = 0, -np.inf
        for r in range(rt.shape[0]):
            lft, rgt = _slacks(rt, r, offsets, turns, radii, prm[_HALF_WIDTH], px, py, h)
            s = _min(lft, rgt)
            if s != s:  # np.argmax returns the first NaN
                i = r
                break
            if r == 0 or s > best:
                i, best = r, s
        # coarse grid: hi below the first failing left slack, lo above the last failing right
        k_hi, k_lo = g, -1
        for j in range(g):
            lft, rgt = _next_slacks(rt, i, offsets, turns, radii, prm, px, py, h, dists,
                                    grid[j])
            if not lft >= 0 and k_hi == g:
                k_hi = j
            if not rgt >= 0:
                k_lo = j
        good_hi = grid[min(max(k_hi - 1, 0), g - 1)]
        good_lo = grid[min(max(k_lo + 1, 0), g - 1)]
        bad_hi = grid[min(max(k_hi, 0), g - 1)]
        bad_lo = grid[min(max(k_lo, 0), g - 1)]
        refine_hi = k_hi > 0 and k_hi < g
        refine_lo = k_lo >= 0 and k_lo < g - 1
        for _ in range(iterations):
            if refine_hi:
                mid = 0.5 * (good_hi + bad_hi)
                lft, _r = _next_slacks(rt, i, offsets, turns, radii, prm, px, py, h, dists,
                                       mid)
                if lft >= 0:
                    good_hi = mid
                else:
                    bad_hi = mid
            if refine_lo:
                mid = 0.5 * (good_lo + bad_lo)
                _l, rgt = _next_slacks(rt, i, offsets, turns, radii, prm, px, py, h, dists,
                                       mid)
                if rgt >= 0:
                    good_lo = mid
                else:
                    bad_lo = mid
        hi = prm[_HI_D] if k_hi == g else good_hi
        lo = prm[_LO_D] if k_lo == -1 else good_lo
        if lo > hi:  # both edges bind: the middle
            lo = hi = 0.5 * (lo + hi)
        out[n, 0], out[n, 1] = lo, hi

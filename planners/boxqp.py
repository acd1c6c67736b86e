"""The small box-constrained QP of box-DDP, solved exactly by enumerating active sets.

Problem (one stage of the iLQR backward pass, ``H (m, m)`` positive definite)::

    min_d  1/2 d' H d + g' d    s.t.  lower <= d <= upper

Each coordinate is free, at its lower bound or at its upper bound: 3^m candidate faces. On a
face the free coordinates solve ``H_ff d_f = -(g_f + H_fc d_c)``; a candidate is feasible when its
free coordinates lie inside their bounds. The optimum is the feasible candidate of least objective
(the minimiser over the box lies on some face and minimises the objective there; every other
feasible candidate is a feasible point, so it cannot be lower). The face's free set also gives
the feedback gain of box-DDP: ``K_f = -H_ff^{-1} B_f`` on the free rows, 0 on the clamped ones.
For the m = 2 of the crossing egos that is 9 faces.

Two implementations with the same contract: ``solve_numpy`` (plain numpy, the reference path of
the iLQR) and ``solve_symbolic`` (CasADi SX, compiled into the fast path).
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

__all__ = ["solve_numpy", "solve_symbolic", "faces"]

_FEAS_TOL = 1e-12
_BIG = 1e300


def faces(m: int) -> list[tuple[int, ...]]:
    """Every face: per coordinate 0 = free, 1 = at the lower bound, 2 = at the upper bound."""
    return list(itertools.product((0, 1, 2), repeat=m))


def solve_numpy(H, g, lower, upper, B=None):
    """``(d (m,), K (m, n) or None, free (m,) bool)`` for the problem of the module docstring."""
    H, g = np.asarray(H, float), np.asarray(g, float)
    m = g.shape[0]
    best, best_obj, best_face = None, np.inf, None
    for face in faces(m):
        d = np.where(np.array(face) == 1, lower, upper).astype(float)
        free = np.array(face) == 0
        if free.any():
            clamped = ~free
            rhs = -(g[free] + H[np.ix_(free, clamped)] @ d[clamped])
            d[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
            if np.any(d[free] < lower[free] - _FEAS_TOL) or np.any(d[free] > upper[free]
                                                                   + _FEAS_TOL):
                continue
        obj = 0.5 * d @ H @ d + g @ d
        if obj < best_obj:
            best, best_obj, best_face = d, obj, free
    K = None
    if B is not None:
        B = np.asarray(B, float)
        K = np.zeros((m, B.shape[1]))
        if best_face.any():
            K[best_face] = -np.linalg.solve(H[np.ix_(best_face, best_face)], B[best_face])
    return best, K, best_face


def _sub(M, rows, cols):
    return ca.vertcat(*[ca.horzcat(*[M[r, c] for c in cols]) for r in rows])


def solve_symbolic(H, g, lower, upper, B):
    """SX version: ``(d (m,1), K (m, n))`` with the same selection rule as ``solve_numpy``."""
    m, n = g.shape[0], B.shape[1]
    best_d = ca.SX.zeros(m, 1)
    best_k = ca.SX.zeros(m, n)
    best_obj = ca.SX(_BIG)
    for face in faces(m):
        free = [i for i in range(m) if face[i] == 0]
        clamped = [i for i in range(m) if face[i] != 0]
        d = [lower[i] if face[i] == 1 else upper[i] for i in range(m)]
        k_rows = [ca.SX.zeros(1, n) for _ in range(m)]
        feasible = ca.SX(1)
        if free:
            h_ff = _sub(H, free, free)
            rhs = -ca.vertcat(*[g[i] for i in free])
            if clamped:
                rhs = rhs - ca.mtimes(_sub(H, free, clamped), ca.vertcat(*[d[i] for i in clamped]))
            b_f = ca.vertcat(*[B[i, :] for i in free])
            inverse = ca.inv(h_ff)
            d_f = ca.mtimes(inverse, rhs)
            k_f = -ca.mtimes(inverse, b_f)
            for j, i in enumerate(free):
                d[i] = d_f[j]
                k_rows[i] = k_f[j, :]
                feasible = feasible * (d_f[j] >= lower[i] - _FEAS_TOL) * (d_f[j] <= upper[i]
                                                                          + _FEAS_TOL)
        d = ca.vertcat(*d)
        obj = 0.5 * ca.bilin(H, d, d) + ca.dot(g, d)
        better = feasible * (obj < best_obj)
        best_d = ca.if_else(better, d, best_d)
        best_k = ca.if_else(better, ca.vertcat(*k_rows), best_k)
        best_obj = ca.if_else(better, obj, best_obj)
    return best_d, best_k

"""The blend QP: the control closest to the nominal inside the box and the safety half-spaces.

    minimise    (u - u_nom)^T W (u - u_nom)        W = diag(weights) > 0
    subject to  lower <= u <= upper,   a_i^T u >= b_i  (i = 1..k)

``closed_form_blend`` solves the common case k = 1 exactly, batched: with ``u' = W^(1/2) u`` the
problem is a Euclidean projection onto box ∩ half-space. If the box projection of u_nom satisfies
the half-space it is the answer; otherwise the half-space is active at the optimum and the answer
is the projection onto the segment {a^T u = b} ∩ box (a 1-D clipped minimisation along the line);
an empty segment means infeasible. ``qpsolvers_blend`` solves any k through qpsolvers (OSQP by
default, backend selectable); it is the reference the closed form is tested against, and the path
for several half-spaces.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .tolerances import BOX_TOL, GEOMETRY_TOL

__all__ = ["QPStatus", "BlendResult", "closed_form_blend", "qpsolvers_blend", "PersistentOSQPBlend"]



class QPStatus(enum.IntEnum):
    SOLVED = 0
    INFEASIBLE = 1
    SOLVER_ERROR = 2


@dataclass(frozen=True)
class BlendResult:
    control: np.ndarray  # (N, m); rows with status != SOLVED hold NaN
    status: np.ndarray  # (N,) QPStatus values


def closed_form_blend(u_nom, lower, upper, a, b, weights=None) -> BlendResult:
    """Exact solution for a 2-D (or any-D) box and one half-space ``a^T u >= b``, batched.

    Shapes: ``u_nom, lower, upper, a (N, m)``, ``b (N,)``, ``weights (m,)`` or None (identity).
    For m > 2 the segment becomes a polytope and this path is not exact: it raises ValueError.
    """
    u_nom, lower, upper, a = (np.asarray(v, dtype=np.float64) for v in (u_nom, lower, upper, a))
    b = np.asarray(b, dtype=np.float64)
    m = u_nom.shape[-1]
    if m > 2:
        raise ValueError(f"closed_form_blend: expected at most 2 control dimensions, got {m}")
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (m,) or np.any(w <= 0):
        raise ValueError(f"weights: expected {m} positive numbers, got {w}")
    s = np.sqrt(w)
    # scaled coordinates: u' = s * u, so the objective is |u' - u_nom'|^2
    un, lo, hi = u_nom * s, lower * s, upper * s
    an = a / s
    p = np.clip(un, lo, hi)
    ok = np.einsum("...i,...i->...", an, p) >= b - GEOMETRY_TOL
    out = np.where(ok[..., None], p, np.nan)
    status = np.where(ok, QPStatus.SOLVED, QPStatus.INFEASIBLE).astype(np.int64)
    need = ~ok
    if np.any(need):
        seg, feasible = _project_on_segment(un[need], lo[need], hi[need], an[need], b[need])
        out[need] = np.where(feasible[:, None], seg, np.nan)
        status[need] = np.where(feasible, QPStatus.SOLVED, QPStatus.INFEASIBLE)
    return BlendResult(control=out / s, status=status)


def _project_on_segment(un, lo, hi, an, b):
    """Nearest point to ``un`` on {an^T u = b} ∩ [lo, hi] (m <= 2), batched."""
    norm2 = np.einsum("...i,...i->...", an, an)
    degenerate = norm2 <= GEOMETRY_TOL
    norm2 = np.where(degenerate, 1.0, norm2)
    # the foot of the perpendicular from un onto the line, and the line direction (m = 2)
    foot = un + ((b - np.einsum("...i,...i->...", an, un)) / norm2)[..., None] * an
    m = un.shape[-1]
    if m == 1:
        point = foot
        feasible = np.all((point >= lo - BOX_TOL) & (point <= hi + BOX_TOL), axis=-1)
        return np.clip(point, lo, hi), feasible & ~degenerate
    direction = np.stack([-an[..., 1], an[..., 0]], axis=-1)
    # parameter interval of foot + t * direction inside the box, per coordinate
    t_lo = np.full(un.shape[:-1], -np.inf)
    t_hi = np.full(un.shape[:-1], np.inf)
    for k in range(m):
        d = direction[..., k]
        moving = np.abs(d) > GEOMETRY_TOL
        safe_d = np.where(moving, d, 1.0)
        t1 = (lo[..., k] - foot[..., k]) / safe_d
        t2 = (hi[..., k] - foot[..., k]) / safe_d
        t_lo = np.where(moving, np.maximum(t_lo, np.minimum(t1, t2)), t_lo)
        t_hi = np.where(moving, np.minimum(t_hi, np.maximum(t1, t2)), t_hi)
        inside = ((foot[..., k] >= lo[..., k] - BOX_TOL)
                  & (foot[..., k] <= hi[..., k] + BOX_TOL))
        t_hi = np.where(~moving & ~inside, -np.inf, t_hi)
    feasible = (t_lo <= t_hi + GEOMETRY_TOL) & ~degenerate
    t = np.clip(0.0, t_lo, np.where(feasible, t_hi, t_lo))  # 0 is the unconstrained minimiser
    t = np.where(np.isfinite(t), t, 0.0)  # only on infeasible rows (no moving coordinate)
    point = foot + t[..., None] * direction
    return np.clip(point, lo, hi), feasible


def qpsolvers_blend(u_nom, lower, upper, a, b, weights=None, *, solver: str = "osqp",
                    **solver_options) -> BlendResult:
    """General blend through qpsolvers: ``a (N, k, m)``, ``b (N, k)``; one solve per row.

    The solver's own failure (``found`` False or an exception) is reported as SOLVER_ERROR or
    INFEASIBLE (when the solver says so), never passed through as a solution.
    """
    import warnings

    import qpsolvers
    from scipy import sparse

    u_nom, lower, upper = (np.asarray(v, dtype=np.float64) for v in (u_nom, lower, upper))
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim == 2:
        a, b = a[:, None, :], b[:, None]
    n, m = u_nom.shape
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
    P = sparse.csc_matrix(np.diag(2.0 * w))
    out = np.full((n, m), np.nan)
    status = np.full(n, int(QPStatus.SOLVER_ERROR), dtype=np.int64)
    options = ({"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": False, "verbose": False,
                "max_iter": 100000}
               if solver == "osqp" else {"verbose": False})
    options.update(solver_options)
    for i in range(n):
        G = sparse.csc_matrix(-a[i]) if solver == "osqp" else -a[i]
        problem = qpsolvers.Problem(P if solver == "osqp" else P.toarray(), -2.0 * w * u_nom[i],
                                    G=G, h=-b[i], lb=lower[i], ub=upper[i])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                solution = qpsolvers.solve_problem(problem, solver=solver, **options)
        except Exception:  # noqa: BLE001 - any solver exception is a SOLVER_ERROR status
            continue
        if solution.found and solution.x is not None and np.all(np.isfinite(solution.x)):
            out[i] = np.clip(solution.x, lower[i], upper[i])
            status[i] = int(QPStatus.SOLVED)
        elif _says_infeasible(solution):
            status[i] = int(QPStatus.INFEASIBLE)
    return BlendResult(control=out, status=status)


def _says_infeasible(solution) -> bool:
    extras = getattr(solution, "extras", {}) or {}
    info = extras.get("info")
    text = str(getattr(info, "status", "")).lower()
    return "infeasible" in text


class PersistentOSQPBlend:
    """The blend QP with one half-space through OSQP, set up once and updated per call.

    The sparsity pattern is fixed (P diagonal; A = [I; a^T] with a dense last row), so each call
    only updates q, the bounds and the values of the last row of A (``Ax``), then warm-starts.
    A solve whose status is not "solved" is reported, never used.
    """

    def __init__(self, control_dim: int, weights=None, *, eps: float = 1e-7):
        import osqp
        from scipy import sparse

        m = int(control_dim)
        self._m = m
        self._w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
        if self._w.shape != (m,) or np.any(self._w <= 0):
            raise ValueError(f"weights: expected {m} positive numbers, got {self._w}")
        P = sparse.diags(2.0 * self._w, format="csc")
        A = sparse.csc_matrix(np.vstack([np.eye(m), np.ones((1, m))]))
        self._solver = osqp.OSQP()
        self._solver.setup(P, np.zeros(m), A, np.full(m + 1, -1.0), np.full(m + 1, 1.0),
                           eps_abs=eps, eps_rel=eps, verbose=False, polishing=False,
                           max_iter=20000)
        # CSC stores column by column: for each column k, entries (k, k) then (m, k)
        self._row_positions = np.arange(1, 2 * m, 2)

    def solve(self, u_nom, lower, upper, a, b) -> BlendResult:
        u_nom, lower, upper, a = (np.atleast_2d(np.asarray(v, dtype=np.float64))
                                  for v in (u_nom, lower, upper, a))
        b = np.atleast_1d(np.asarray(b, dtype=np.float64))
        n, m = u_nom.shape
        out = np.full((n, m), np.nan)
        status = np.full(n, int(QPStatus.SOLVER_ERROR), dtype=np.int64)
        values = np.empty(2 * m)
        values[0::2] = 1.0
        for i in range(n):
            values[1::2] = a[i]
            self._solver.update(q=-2.0 * self._w * u_nom[i],
                                l=np.append(lower[i], b[i]), u=np.append(upper[i], np.inf),
                                Ax=values)
            res = self._solver.solve(raise_error=False)
            text = str(res.info.status).lower()
            if text == "solved" and np.all(np.isfinite(res.x)):
                out[i] = np.clip(res.x, lower[i], upper[i])
                status[i] = int(QPStatus.SOLVED)
            elif "infeasible" in text:
                status[i] = int(QPStatus.INFEASIBLE)
        return BlendResult(control=out, status=status)

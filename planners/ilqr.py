"""iLQR (box-DDP with an augmented Lagrangian) on the problem of ``planners.ocp``.

Same model, cost and constraints as the MPC (shapes as in ``planners.plan``). The inequality
rows ``c(x_k, p_k) >= 0`` of stages 1..N (state bounds and path constraints) enter the cost through
the augmented Lagrangian (Powell-Hestenes-Rockafellar form, multipliers lambda >= 0, penalty
rho)::

    phi(c, lambda) = ( max(0, lambda - rho c)^2 - lambda^2 ) / (2 rho)

and the controls stay in their box exactly (box-DDP, ``planners.boxqp``). One iteration:

1. linearise: A_k, B_k of the dynamics, gradients and Gauss-Newton Hessians of the augmented
   stage cost (the dynamics' second derivatives are left out, as in iLQR);
2. backward pass, from V = terminal cost::

       Q_x = L_x + A'V_x     Q_u = L_u + B'V_x
       Q_xx = L_xx + A'V_xx A   Q_uu = L_uu + B'V_xx B   Q_ux = L_ux + B'V_xx A
       k, K = box-QP of (Q_uu + mu I, Q_u) in [u_lo - u_k, u_hi - u_k], gains on the free rows
       V_x = Q_x + K'Q_uu k + K'Q_u + Q_ux'k,   V_xx = Q_xx + K'Q_uu K + K'Q_ux + Q_ux'K

   and the predicted change  dJ(alpha) = alpha dV1 + alpha^2 dV2  with dV1 = sum k'Q_u,
   dV2 = sum k'Q_uu k / 2;
3. forward pass for each line-search step alpha (largest first)::

       u_k = clip(U_k + alpha k_k + K_k (x_k - X_k), u_lo, u_hi),  x_{k+1} = f(x_k, u_k)

   accepted when the actual decrease is at least ``armijo`` times the predicted one.

Regularisation schedule (Tassa, Erez and Todorov 2012): mu grows by a factor that itself grows
while steps fail (non-positive-definite Q_uu + mu I, or no accepted step), and shrinks after
accepted steps (to 0 below ``regularization_min``). The inner loop converges when an accepted
step changes the augmented cost by less than ``tolerance * max(1, |J|)``, or when the predicted
decrease is below that (a stationary point). Then the multipliers are updated
(``lambda <- max(0, lambda - rho c)``) and rho multiplied by ``penalty_factor`` (up to
``penalty_max``) while the largest violation exceeds ``constraint_tolerance``.

Status: SOLVED when an inner loop converged with the violation within ``constraint_tolerance``;
INFEASIBLE when the violation is still above it after ``al_iterations`` outer rounds (rho has then
reached a large value: the constraints cannot be met from this state, at least locally);
MAX_ITERATIONS when the iteration budget ran out first; SOLVER_ERROR when mu exceeded
``regularization_max`` or a pass produced non-finite numbers. Failures fall back as in the MPC
(``planners.fallback``). Warm start: the previous controls and multipliers, shifted.

Back-ends (``ILQRConfig.backend``): ``"compiled"`` generates C for the two per-iteration
functions (linearisation + backward pass; forward pass + cost), compiles it once per machine
(``planners.codegen``) and falls back to ``"interpreted"`` (the same CasADi functions in CasADi's
virtual machine) without a C compiler; ``"numpy"`` is the plain reference path: per-stage CasADi
derivative functions and a numpy backward/forward pass (``boxqp.solve_numpy``), for tests.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, get_args

import casadi as ca
import numpy as np

from games.native import fallback_notice

from . import boxqp
from .codegen import compile_functions
from .fallback import check_state, check_warm_start, fallback_plan
from .fastcall import BufferedFunction
from .ocp import HorizonFunctions, OptimalControlProblem
from .plan import PlanResult, PlanSource, PlanStatus

__all__ = ["ILQRConfig", "ILQRPlanner", "ILQR_BACKENDS"]

Backend = Literal["compiled", "interpreted", "numpy"]
ILQR_BACKENDS = get_args(Backend)


@dataclass(frozen=True, kw_only=True)
class ILQRConfig:
    """Settings of ``ILQRPlanner`` (see the module docstring for the algorithm)."""

    horizon: int = 20
    """N, the number of steps planned"""
    max_iterations: int = 100
    """budget of backward passes per call, over all outer rounds"""
    tolerance: float = 1e-6
    """relative change of the augmented cost that ends an inner loop"""
    constraint_tolerance: float = 1e-3
    """largest constraint violation that counts as feasible"""
    line_search: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125, 0.0625)
    """step sizes tried, in order"""
    armijo: float = 0.1
    """accept a step when actual decrease >= armijo * predicted decrease"""
    regularization_init: float = 0.0
    """mu at the start of a call"""
    regularization_min: float = 1e-6
    regularization_max: float = 1e10
    regularization_factor: float = 2.0
    penalty_init: float = 100.0
    """rho at the start of a call"""
    penalty_factor: float = 10.0
    penalty_max: float = 1e7
    al_iterations: int = 6
    """outer (multiplier update) rounds per call"""
    backend: Backend = "compiled"
    """one of ``ILQR_BACKENDS``"""
    time_budget_s: float | None = None
    """wall-clock budget of one call, checked between iterations (None: none)"""

    def __post_init__(self):
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon!r}")
        for name in ("max_iterations", "al_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        for name in ("tolerance", "constraint_tolerance", "armijo", "regularization_min",
                     "regularization_max", "penalty_init", "penalty_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        if not self.regularization_init >= 0:
            raise ValueError(f"regularization_init: expected >= 0, got "
                             f"{self.regularization_init}")
        for name in ("regularization_factor", "penalty_factor"):
            if not getattr(self, name) > 1:
                raise ValueError(f"{name}: expected > 1, got {getattr(self, name)}")
        steps = tuple(self.line_search)
        if not steps or any(not 0 < a <= 1 for a in steps):
            raise ValueError(f"line_search: expected step sizes in (0, 1], got {steps}")
        if self.backend not in ILQR_BACKENDS:
            raise ValueError(f"backend: expected one of {ILQR_BACKENDS}, got {self.backend!r}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s: expected > 0 or None, got {self.time_budget_s}")


@dataclass(frozen=True)
class _Multipliers:
    """Augmented-Lagrangian multipliers ``(nc, N+1)`` of the plan (for warm starts)."""

    lam: np.ndarray


@dataclass(eq=False)
class _StageFunctions:
    """Per-stage SX functions: linearisation, backward step, forward step, costs, rows."""

    problem: OptimalControlProblem
    lin: ca.Function = field(init=False)
    lin_terminal: ca.Function = field(init=False)
    back: ca.Function = field(init=False)
    fwd: ca.Function = field(init=False)
    cost: ca.Function = field(init=False)
    cost_terminal: ca.Function = field(init=False)
    rows: ca.Function = field(init=False)

    def __post_init__(self):
        pb = self.problem
        n, m, npar, nc = pb.state_dim, pb.control_dim, pb.parameter_dim, pb.num_constraint_rows
        x, u, p = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("p", npar)
        lam, rho, r, w = ca.SX.sym("lam", nc), ca.SX.sym("rho"), ca.SX.sym("r", n), ca.SX.sym("w")
        c = pb.constraint_rows(x, p)
        shifted = lam - rho * c
        active = shifted > 0
        phi = ca.sumsqr(ca.fmax(0, shifted)) - ca.sumsqr(lam)
        phi = phi / (2 * rho) if nc else ca.SX(0)
        jc = ca.jacobian(c, x)
        grad_phi = -ca.mtimes(jc.T, ca.fmax(0, shifted)) if nc else ca.SX.zeros(n, 1)
        hess_phi = ca.mtimes([jc.T, ca.diag(rho * active), jc]) if nc else ca.SX.zeros(n, n)
        ell = pb.stage_cost(x, u, r)
        f = pb.dynamics(x, u)
        self.lin = ca.Function("ilqr_lin", [x, u, p, lam, rho, r, w], [
            ca.jacobian(f, x), ca.jacobian(f, u),
            ca.gradient(ell, x) + w * grad_phi, ca.gradient(ell, u),
            ca.hessian(ell, x)[0] + w * hess_phi, ca.hessian(ell, u)[0],
            ca.jacobian(ca.gradient(ell, u), x)])
        ell_n = pb.terminal_cost(x, r)
        self.lin_terminal = ca.Function("ilqr_lin_terminal", [x, p, lam, rho, r], [
            ca.gradient(ell_n, x) + grad_phi, ca.hessian(ell_n, x)[0] + hess_phi])
        self.cost = ca.Function("ilqr_cost", [x, u, p, lam, rho, r, w], [ell + w * phi, ell])
        self.cost_terminal = ca.Function("ilqr_cost_terminal", [x, p, lam, rho, r],
                                         [ell_n + phi, ell_n])
        self.rows = ca.Function("ilqr_rows", [x, p], [c])
        # backward step; the accumulator is [V_x; vec(V_xx)]
        acc = ca.SX.sym("acc", n + n * n)
        vx, vxx = acc[:n], ca.reshape(acc[n:], n, n)
        a, b = ca.SX.sym("A", n, n), ca.SX.sym("B", n, m)
        lx, lu = ca.SX.sym("lx", n), ca.SX.sym("lu", m)
        lxx, luu, lux = ca.SX.sym("lxx", n, n), ca.SX.sym("luu", m, m), ca.SX.sym("lux", m, n)
        mu = ca.SX.sym("mu")
        qx = lx + ca.mtimes(a.T, vx)
        qu = lu + ca.mtimes(b.T, vx)
        qxx = lxx + ca.mtimes([a.T, vxx, a])
        quu = luu + ca.mtimes([b.T, vxx, b])
        qux = lux + ca.mtimes([b.T, vxx, a])
        quu_reg = quu + mu * ca.SX.eye(m)
        ok = _positive_definite(quu_reg)
        d, gain = boxqp.solve_symbolic(quu_reg, qu, pb.control_lower - u, pb.control_upper - u,
                                       qux)
        vx_new = qx + ca.mtimes([gain.T, quu, d]) + ca.mtimes(gain.T, qu) + ca.mtimes(qux.T, d)
        vxx_new = qxx + ca.mtimes([gain.T, quu, gain]) + ca.mtimes(gain.T, qux) \
            + ca.mtimes(qux.T, gain)
        vxx_new = 0.5 * (vxx_new + vxx_new.T)
        dv = ca.vertcat(ca.dot(d, qu), 0.5 * ca.bilin(quu, d, d))
        self.back = ca.Function("ilqr_back", [acc, a, b, lx, lu, lxx, luu, lux, u, mu],
                                [ca.vertcat(vx_new, ca.vec(vxx_new)), gain, d, dv, ok])
        # forward step; the accumulator is the state
        xk, uk = ca.SX.sym("Xk", n), ca.SX.sym("Uk", m)
        kk, gk, alpha = ca.SX.sym("kk", m), ca.SX.sym("Kk", m, n), ca.SX.sym("alpha")
        u_new = ca.fmin(ca.fmax(uk + alpha * kk + ca.mtimes(gk, x - xk), pb.control_lower),
                        pb.control_upper)
        self.fwd = ca.Function("ilqr_fwd", [x, xk, uk, gk, kk, alpha],
                               [pb.dynamics(x, u_new), u_new])


def _positive_definite(matrix) -> ca.SX:
    """1 when the symmetric SX matrix is positive definite (Cholesky pivots > 0), else 0."""
    m = matrix.shape[0]
    low = [[ca.SX(0) for _ in range(m)] for _ in range(m)]
    ok = ca.SX(1)
    for j in range(m):
        pivot = matrix[j, j] - sum((low[j][k] ** 2 for k in range(j)), ca.SX(0))
        ok = ok * (pivot > 0)
        low[j][j] = ca.sqrt(ca.fmax(pivot, 1e-300))
        for i in range(j + 1, m):
            low[i][j] = (matrix[i, j] - sum((low[i][k] * low[j][k] for k in range(j)),
                                            ca.SX(0))) / low[j][j]
    return ok


class _CasadiBackend:
    """The two per-iteration functions over the horizon (maps and accumulating maps)."""

    def __init__(self, stages: _StageFunctions, horizon: int, compiled: bool):
        pb, big_n = stages.problem, horizon
        n, m, npar, nc = pb.state_dim, pb.control_dim, pb.parameter_dim, pb.num_constraint_rows
        big_x, big_u = ca.MX.sym("X", n, big_n + 1), ca.MX.sym("U", m, big_n)
        big_p, lam = ca.MX.sym("P", npar, big_n + 1), ca.MX.sym("Lam", nc, big_n + 1)
        rho, r, mu = ca.MX.sym("rho"), ca.MX.sym("r", n), ca.MX.sym("mu")
        weights = ca.DM([[0.0] + [1.0] * (big_n - 1)])
        head = (big_x[:, :big_n], big_u, big_p[:, :big_n], lam[:, :big_n])
        a, b, lx, lu, lxx, luu, lux = stages.lin.map(big_n)(*head, rho, r, weights)
        vx, vxx = stages.lin_terminal(big_x[:, big_n], big_p[:, big_n], lam[:, big_n], rho, r)

        def reverse(block, width):
            return ca.horzcat(*reversed(ca.horzsplit(block, width)))

        acc0 = ca.vertcat(vx, ca.vec(vxx))
        _, gains, steps, dv, ok = stages.back.mapaccum(big_n)(
            acc0, reverse(a, n), reverse(b, m), reverse(lx, 1), reverse(lu, 1),
            reverse(lxx, n), reverse(luu, m), reverse(lux, n), reverse(big_u, 1), mu)
        backward = ca.Function(
            "ilqr_backward", [big_x, big_u, big_p, lam, rho, r, mu],
            [ca.densify(v) for v in (reverse(gains, n), reverse(steps, 1), ca.sum2(dv),
                                     ca.mmin(ok))])
        x0, gain_in, step_in = ca.MX.sym("x0", n), ca.MX.sym("K", m, n * big_n), \
            ca.MX.sym("k", m, big_n)
        alpha = ca.MX.sym("alpha")
        xs, us = stages.fwd.mapaccum(big_n)(x0, big_x[:, :big_n], big_u, gain_in, step_in, alpha)
        new_x = ca.horzcat(x0, xs)
        aug, plain = stages.cost.map(big_n)(new_x[:, :big_n], us, big_p[:, :big_n],
                                            lam[:, :big_n], rho, r, weights)
        aug_n, plain_n = stages.cost_terminal(new_x[:, big_n], big_p[:, big_n], lam[:, big_n],
                                              rho, r)
        rows = stages.rows.map(big_n + 1)(new_x, big_p)
        forward = ca.Function(
            "ilqr_forward", [x0, big_x, big_u, gain_in, step_in, alpha, big_p, lam, rho, r],
            [ca.densify(v) for v in (new_x, us, ca.sum2(aug) + aug_n, ca.sum2(plain) + plain_n,
                                     rows)])
        self.compiled = False
        if compiled:
            built = compile_functions([backward, forward], f"ilqr_n{big_n}")
            if built is not None:
                backward, forward = built["ilqr_backward"], built["ilqr_forward"]
                self.compiled = True
            else:
                fallback_notice("planners.ILQRPlanner(backend='compiled')",
                                "the same CasADi functions interpreted: the same plans, several "
                                "times the time per iteration, docs/planners.md")
        self._backward, self._forward = BufferedFunction(backward), BufferedFunction(forward)
        self.horizon, self.n, self.m, self.nc = big_n, n, m, nc
        self._no_gains = np.zeros((big_n, n, m))
        self._no_steps = np.zeros((big_n, m))

    # arrays are time-major here; BufferedFunction's flat layout makes them the transposed
    # (column-major) CasADi inputs, and gains (N, m, n) go in as (N, n, m)
    def backward(self, X, U, P, lam, rho, r, mu):
        """``(K (N, m, n), k (N, m), (dV1, dV2), ok)``."""
        gains, steps, dv, ok = self._backward(X, U, P, lam, rho, r, mu)
        gains = gains.reshape(self.horizon, self.n, self.m).transpose(0, 2, 1)
        return (gains, steps.reshape(self.horizon, self.m), (float(dv[0]), float(dv[1])),
                bool(ok[0] > 0.5))

    def forward(self, x0, X, U, K, k, alpha, P, lam, rho, r):
        """``(X (N+1, n), U (N, m), augmented cost, tracking cost, rows (N+1, nc))``."""
        gains = self._no_gains if K is None else K.transpose(0, 2, 1)
        steps = self._no_steps if k is None else k
        new_x, us, aug, plain, rows = self._forward(x0, X, U, gains, steps, alpha, P, lam, rho,
                                                    r)
        return (new_x.reshape(self.horizon + 1, self.n), us.reshape(self.horizon, self.m),
                float(aug[0]), float(plain[0]), rows.reshape(self.horizon + 1, self.nc))


class _NumpyBackend:
    """Reference path: per-stage CasADi derivatives, numpy recursion and box QP."""

    def __init__(self, stages: _StageFunctions, horizon: int):
        self.stages, self.horizon = stages, horizon
        self.compiled = False
        pb = stages.problem
        self.lower, self.upper = pb.control_lower, pb.control_upper

    def backward(self, X, U, P, lam, rho, r, mu):
        st, big_n = self.stages, self.horizon
        m, n = U.shape[1], X.shape[1]
        vx, vxx = (np.asarray(v) for v in st.lin_terminal(X[big_n], P[big_n], lam[big_n], rho,
                                                           r))
        vx = vx.reshape(-1)
        gains, steps = np.zeros((big_n, m, n)), np.zeros((big_n, m))
        dv1 = dv2 = 0.0
        ok = True
        for k in range(big_n - 1, -1, -1):
            a, b, lx, lu, lxx, luu, lux = (np.asarray(v) for v in st.lin(
                X[k], U[k], P[k], lam[k], rho, r, 0.0 if k == 0 else 1.0))
            lx, lu = lx.reshape(-1), lu.reshape(-1)
            qx, qu = lx + a.T @ vx, lu + b.T @ vx
            qxx, quu, qux = lxx + a.T @ vxx @ a, luu + b.T @ vxx @ b, lux + b.T @ vxx @ a
            quu_reg = quu + mu * np.eye(m)
            if np.any(np.linalg.eigvalsh(quu_reg) <= 0):
                ok = False
                break
            d, gain, _ = boxqp.solve_numpy(quu_reg, qu, self.lower - U[k], self.upper - U[k],
                                           qux)
            gains[k], steps[k] = gain, d
            dv1 += d @ qu
            dv2 += 0.5 * d @ quu @ d
            vx = qx + gain.T @ quu @ d + gain.T @ qu + qux.T @ d
            vxx = qxx + gain.T @ quu @ gain + gain.T @ qux + qux.T @ gain
            vxx = 0.5 * (vxx + vxx.T)
        return gains, steps, (float(dv1), float(dv2)), ok

    def forward(self, x0, X, U, K, k, alpha, P, lam, rho, r):
        st, big_n = self.stages, self.horizon
        xs, us = [np.asarray(x0, float)], []
        aug = plain = 0.0
        for t in range(big_n):
            u = U[t].copy()
            if K is not None:
                u = u + alpha * k[t] + K[t] @ (xs[t] - X[t])
            u = np.clip(u, self.lower, self.upper)
            a_cost, p_cost = st.cost(xs[t], u, P[t], lam[t], rho, r, 0.0 if t == 0 else 1.0)
            aug, plain = aug + float(a_cost), plain + float(p_cost)
            us.append(u)
            xs.append(np.asarray(st.fwd(xs[t], X[t], u, np.zeros((u.size, xs[t].size)),
                                        np.zeros(u.size), 0.0)[0]).reshape(-1))
        a_cost, p_cost = st.cost_terminal(xs[big_n], P[big_n], lam[big_n], rho, r)
        rows = np.stack([np.asarray(st.rows(xs[t], P[t])).reshape(-1) for t in range(big_n + 1)])
        return (np.stack(xs), np.stack(us), aug + float(a_cost), plain + float(p_cost), rows)


class ILQRPlanner:
    """iLQR of an ``OptimalControlProblem``; ``plan`` has the contract of ``MPCPlanner.plan``.

    The returned plan carries the feedback gains ``K`` and feed-forward steps ``k`` of its last
    backward pass. ``ILQRPlanner.compiled`` tells whether the compiled back-end is in use.
    """

    def __init__(self, problem: OptimalControlProblem, config: ILQRConfig | None = None):
        if not isinstance(problem, OptimalControlProblem):
            raise TypeError(f"problem: expected an OptimalControlProblem, got "
                            f"{type(problem).__name__}")
        self.problem = problem
        self.config = ILQRConfig() if config is None else config
        if not isinstance(self.config, ILQRConfig):
            raise TypeError(f"config: expected an ILQRConfig, got {type(self.config).__name__}")
        self.horizon = self.config.horizon
        self.functions = HorizonFunctions(problem, self.horizon)
        stages = _StageFunctions(problem)
        if self.config.backend == "numpy":
            self.backend = _NumpyBackend(stages, self.horizon)
        else:
            self.backend = _CasadiBackend(stages, self.horizon,
                                          compiled=self.config.backend == "compiled")
        self.compiled = self.backend.compiled

    def plan(self, x0, *, parameters=None, reference=None,
             warm_start: PlanResult | None = None) -> PlanResult:
        """Solve from ``x0 (n,)`` with stage parameters ``P (N+1, p)``; see the module doc."""
        start = time.perf_counter()
        pb, cfg, big_n = self.problem, self.config, self.horizon
        x0 = check_state(x0, pb.state_dim)
        big_p = pb.parameters(parameters, big_n)
        ref = (pb.reference if reference is None
               else check_state(reference, pb.state_dim, "reference"))
        warm = check_warm_start(warm_start, big_n, pb)
        nc = pb.num_constraint_rows
        if warm is not None:
            U = np.vstack([warm.U[1:], warm.U[-1:]])
            lam = (_shift(warm.duals.lam, warm.shifts + 1)
                   if isinstance(warm.duals, _Multipliers) else np.zeros((big_n + 1, nc)))
        else:
            U = np.tile(np.clip(0.0, pb.control_lower, pb.control_upper), (big_n, 1))
            lam = np.zeros((big_n + 1, nc))
        try:
            return self._solve(x0, U, lam, big_p, ref, warm, start)
        except (RuntimeError, FloatingPointError, np.linalg.LinAlgError) as exc:
            return fallback_plan(self.functions, x0, big_p, ref, warm, PlanStatus.SOLVER_ERROR,
                                 0, start, f"iLQR raised: {exc}", cfg.constraint_tolerance)

    def _solve(self, x0, U, lam, big_p, ref, warm, start) -> PlanResult:
        cfg, be = self.config, self.backend
        it = _Iterate(x0=x0, P=big_p, r=ref, lam=lam, rho=cfg.penalty_init,
                      mu=cfg.regularization_init, start=start)
        it.set(be.forward(x0, np.zeros((self.horizon + 1, x0.size)), U, None, None, 0.0,
                          big_p, lam, it.rho, ref))
        status, message = None, ""
        for outer in range(cfg.al_iterations):
            converged, status, message = self._inner(it)
            if not converged:
                break
            violation = _violation(it.rows)
            if violation <= cfg.constraint_tolerance:
                status = PlanStatus.SOLVED
                break
            if outer + 1 == cfg.al_iterations:
                status, message = PlanStatus.INFEASIBLE, (
                    f"violation {violation:.3g} after {cfg.al_iterations} multiplier updates "
                    f"(penalty {it.rho:.3g})")
                break
            it.lam = np.maximum(0.0, it.lam - it.rho * it.rows)
            it.lam[0] = 0.0
            it.rho = min(it.rho * cfg.penalty_factor, cfg.penalty_max)
            it.set(be.forward(x0, it.X, it.U, None, None, 0.0, big_p, it.lam, it.rho, ref))
        violation = _violation(it.rows)
        if status is PlanStatus.SOLVED and cfg.time_budget_s is not None and \
                time.perf_counter() - start > cfg.time_budget_s:
            status, message = PlanStatus.TIME_BUDGET_EXCEEDED, "solved after the budget"
        if status is not PlanStatus.SOLVED:
            return fallback_plan(self.functions, x0, big_p, ref, warm, status, it.iterations,
                                 start, message, cfg.constraint_tolerance)
        # X is the model rollout of U (the forward pass) and ``plain`` its tracking cost
        return PlanResult(u0=it.U[0].copy(), U=it.U, X=it.X, status=status,
                          source=PlanSource.OPTIMIZER, cost=it.plain,
                          constraint_violation=violation, iterations=it.iterations,
                          solve_time_s=time.perf_counter() - start, K=it.gains, k=it.steps,
                          duals=_Multipliers(it.lam), message=message)

    def _inner(self, it: _Iterate) -> tuple[bool, PlanStatus | None, str]:
        """iLQR iterations at fixed multipliers: ``(converged, failure status, message)``."""
        cfg, be = self.config, self.backend
        while it.iterations < cfg.max_iterations:
            if cfg.time_budget_s is not None and time.perf_counter() - it.start > \
                    cfg.time_budget_s:
                return False, PlanStatus.TIME_BUDGET_EXCEEDED, "budget spent"
            it.iterations += 1
            gains, steps, (dv1, dv2), ok = be.backward(it.X, it.U, it.P, it.lam, it.rho, it.r,
                                                       it.mu)
            if ok and np.all(np.isfinite(gains)) and np.all(np.isfinite(steps)):
                it.gains, it.steps = gains, steps
                threshold = cfg.tolerance * max(1.0, abs(it.aug))
                if -(dv1 + dv2) < threshold:  # no decrease predicted: stationary
                    return True, None, ""
                for alpha in cfg.line_search:
                    trial = be.forward(it.x0, it.X, it.U, gains, steps, alpha, it.P, it.lam,
                                       it.rho, it.r)
                    predicted = -(alpha * dv1 + alpha * alpha * dv2)
                    if np.isfinite(trial[2]) and it.aug - trial[2] >= cfg.armijo * predicted:
                        change = it.aug - trial[2]
                        it.set(trial)
                        it.accepted(cfg)
                        if change < threshold:
                            return True, None, ""
                        break
                else:
                    if not it.rejected(cfg):
                        return False, PlanStatus.SOLVER_ERROR, "regularisation exceeded its limit"
                continue
            if not it.rejected(cfg):
                return False, PlanStatus.SOLVER_ERROR, "regularisation exceeded its limit"
        return False, PlanStatus.MAX_ITERATIONS, "iteration budget spent"


@dataclass
class _Iterate:
    """The current iterate of one call and its regularisation state."""

    x0: np.ndarray
    P: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    rho: float
    mu: float
    start: float
    factor: float = 1.0
    iterations: int = 0
    X: np.ndarray | None = None
    U: np.ndarray | None = None
    aug: float = np.inf
    plain: float = np.inf
    rows: np.ndarray | None = None
    gains: np.ndarray | None = None
    steps: np.ndarray | None = None

    def set(self, forward_result) -> None:
        self.X, self.U, self.aug, self.plain, self.rows = forward_result

    def accepted(self, cfg: ILQRConfig) -> None:
        self.factor = min(1.0 / cfg.regularization_factor, self.factor / cfg.regularization_factor)
        self.mu = self.mu * self.factor if self.mu * self.factor > cfg.regularization_min else 0.0

    def rejected(self, cfg: ILQRConfig) -> bool:
        """Raise mu; False when it passed its limit."""
        self.factor = max(cfg.regularization_factor, self.factor * cfg.regularization_factor)
        self.mu = max(cfg.regularization_min, self.mu * self.factor)
        return self.mu <= cfg.regularization_max


def _violation(rows: np.ndarray) -> float:
    return float(np.max(-rows[1:], initial=0.0)) if rows.size else 0.0


def _shift(values: np.ndarray, count: int) -> np.ndarray:
    out = values
    for _ in range(count):
        out = np.vstack([out[1:], out[-1:]])
    return out

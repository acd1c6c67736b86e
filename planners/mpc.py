"""CasADi MPC: multiple shooting over the problem of ``planners.ocp``, built once, warm-started.

Transcription (one SX graph, built in the constructor; every call only changes numbers)::

    w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]
    g = [x_1 - f(x_0, u_0),  x_2 - f(x_1, u_1), h(x_1, p_1),  ...,  h(x_N, p_N)]

with the current state imposed as equal bounds on ``x_0``, the control box and the state bounds as
simple bounds on w, and the stage-wise order (each stage's gap rows, then its path rows) that
fatrop's ``structure_detection='auto'`` needs. Parameters: the reference ``r`` and the stage
parameters ``P`` (the opponent prediction).

Solvers (``MPCConfig.solver``):

* ``"sqp"`` (default): CasADi ``sqpmethod`` with the ``qrqp`` active-set QP solver and a
  Gauss-Newton Hessian (the cost is quadratic, so the Hessian of the objective; the curvature of
  the dynamics and constraints is left out). Warm-started with the shifted primal and dual
  solution, it typically needs 1-2 SQP iterations per closed-loop step.
* ``"fatrop"``: the structure-exploiting interior-point solver shipped in the CasADi wheel.
* ``"ipopt"``: IPOPT with MUMPS, primal-dual warm start (``warm_start_init_point``).

The default was chosen by ``dgshield bench planners`` (see docs/planners.md for the numbers).

Every call returns a ``PlanResult``. The controls are always inside the box: a solver that
returns controls outside it by more than 1e-6 is a solver error, and smaller excursions (interior
point tolerances) are clipped to the box before the rollout. ``X`` is always the rollout of ``U``
through the model from the current state (not the solver's shooting nodes), and ``cost`` and
``constraint_violation`` are evaluated on that rollout. A 'success' whose rollout violates the
constraints by more than ``constraint_tolerance`` is reported as ``SOLVER_ERROR``. On any failure
the planner returns the previous plan (``warm_start``) shifted by one step when, re-rolled from the
current state, it still satisfies the current constraints and has been shifted fewer than N times;
otherwise the problem's stopping controls. The status always says what happened.

The wall-clock budget (``time_budget_s``) is passed to IPOPT as ``max_wall_time``; fatrop and
sqpmethod cannot be interrupted, so for them the budget is checked when the call returns. A call
over budget reports ``TIME_BUDGET_EXCEEDED`` and does not use its solution (a real-time loop would
not have it in time). With no budget (the default) closed-loop results do not depend on the speed of
the machine.

A first-step constraint (``planners.value_constraint``) adds a slack after ``u_0`` and its rows
after stage 0's gap rows. A ``LinearisedValueConstraint`` (a value evaluated outside the NLP)
makes one call a short trust-region SQP on its one row: several solves of the same compiled
NLP, each re-linearised at the last solution (``MPCPlanner._plan_linearised``); the plan's
``iterations`` add up the solves' iterations and its record lists their statuses.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Literal, get_args

import casadi as ca
import numpy as np

from games.native import fallback_notice

from .codegen import compile_nlp_dependencies
from .fallback import check_state, check_warm_start, fallback_plan
from .ocp import HorizonFunctions, OptimalControlProblem
from .plan import PlanResult, PlanSource, PlanStatus
from .value_constraint import (
    FirstStepConstraint,
    HorizonValueConstraint,
    LinearisedValueConstraint,
    ValueConstraintRecord,
)

__all__ = ["MPCConfig", "MPCPlanner", "MPC_SOLVERS"]

Solver = Literal["sqp", "fatrop", "ipopt"]
MPC_SOLVERS = get_args(Solver)
_BOX_TOL = 1e-6


@dataclass(frozen=True, kw_only=True)
class MPCConfig:
    """Settings of ``MPCPlanner``."""

    horizon: int = 20
    """N, the number of steps planned (the step is the problem's dt)."""
    solver: Solver = "fatrop"
    """one of ``MPC_SOLVERS``"""
    max_iterations: int = 50
    """iteration limit of the solver per call"""
    tolerance: float = 1e-6
    """the solver's convergence tolerance (primal feasibility and optimality)"""
    constraint_tolerance: float = 1e-4
    """largest constraint violation of a returned plan that still counts as feasible"""
    time_budget_s: float | None = None
    """wall-clock budget of one call (None: no budget)"""
    warm_start_duals: bool = True
    """also shift and pass the multipliers of the previous solution"""
    solver_options: dict | None = None
    """extra options of the inner solver (fatrop's or IPOPT's dict, sqpmethod's top level),
    applied over the defaults of both the cold and the warm solver"""
    warm_mu_init: float = 1e-3
    """fatrop: the barrier parameter a warm-started solve begins with (cold: 0.1); 1e-3
    measured best (docs/planners.md: 4 instead of 5 iterations at p50, same closed-loop cost)"""
    retry_cold: bool = False
    """a warm-started solve that stops at the iteration limit is solved once more from the same
    iterate without multipliers (the cold solver); both statuses go to the value-constraint
    record (the linearised constraint always retries, ``MPCPlanner._plan_linearised``)"""
    compiled: bool = False
    """compile the NLP functions to C (cached on disk, see ``planners.codegen``); about 15 s the
    first time on a machine, then a load; falls back to the interpreted functions without a C
    compiler (``MPCPlanner.compiled`` tells)"""

    def __post_init__(self):
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon!r}")
        if self.solver not in MPC_SOLVERS:
            raise ValueError(f"solver: expected one of {MPC_SOLVERS}, got {self.solver!r}")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ValueError(f"max_iterations: expected an integer >= 1, got "
                             f"{self.max_iterations!r}")
        for name in ("tolerance", "constraint_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        if self.solver_options is not None and not isinstance(self.solver_options, dict):
            raise ValueError(f"solver_options: expected a dict or None, got "
                             f"{type(self.solver_options).__name__}")
        if not self.warm_mu_init > 0:
            raise ValueError(f"warm_mu_init: expected > 0, got {self.warm_mu_init}")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s: expected > 0 or None, got {self.time_budget_s}")


class _Layout:
    """Index bookkeeping of w and g, and the maps that shift a solution by one stage.

    With a first-step constraint of ``first_rows`` rows, stage 0 also holds the slack ``s``
    (after ``u_0``) and the constraint's rows (after stage 0's gap rows): fatrop's stage
    structure (a stage's rows depend on its own state and controls only). A horizon constraint
    of ``horizon_rows`` rows per stage at ``horizon_stages`` (k in 1 .. N) puts stage k's slack
    after ``u_{k-1}`` (after the first-step slack in stage 0) and its rows after stage k-1's
    gap rows (and first-step rows): the rows read ``x_k = f(x_{k-1}, u_{k-1})``."""

    def __init__(self, n: int, m: int, nc: int, horizon: int, first_rows: int = 0,  # noqa: C901
                 horizon_stages: tuple = (), horizon_rows: int = 0):  # (index bookkeeping)
        big_n = horizon
        stages = tuple(horizon_stages) if horizon_rows else ()
        extra = [0] * big_n  # slack variables after u_j
        if first_rows:
            extra[0] += 1
        for k in stages:
            extra[k - 1] += 1
        starts, offset = [], 0
        for j in range(big_n + 1):
            starts.append(offset)
            offset += n + (m + extra[j] if j < big_n else 0)
        self.size_w = offset
        self.x_index = np.array([[starts[k] + i for i in range(n)] for k in range(big_n + 1)])
        self.u_index = np.array([[starts[k] + n + i for i in range(m)] for k in range(big_n)])
        self.slack_index = n + m if first_rows else None
        self.horizon_stages = stages
        self.horizon_slack_index = np.array(
            [starts[k - 1] + n + m + (1 if (first_rows and k == 1) else 0) for k in stages],
            dtype=np.int64)
        shift_w = np.empty(self.size_w, dtype=np.int64)
        for k in range(big_n + 1):
            shift_w[self.x_index[k]] = self.x_index[min(k + 1, big_n)]
        for k in range(big_n):
            shift_w[self.u_index[k]] = self.u_index[min(k + 1, big_n - 1)]
        if first_rows:
            shift_w[self.slack_index] = self.slack_index
        position = {k: i for i, k in enumerate(stages)}
        for i, k in enumerate(stages):  # stage k's slack takes stage k+1's when it has one
            shift_w[self.horizon_slack_index[i]] = self.horizon_slack_index[
                position.get(k + 1, i)]
        self.shift_w = shift_w
        gap, path, horizon_g, row = {}, {}, {}, 0
        self.first_rows = np.zeros(0, dtype=np.int64)
        for k in range(big_n):
            gap[k] = np.arange(row, row + n)
            row += n
            if k == 0 and first_rows:
                self.first_rows = np.arange(row, row + first_rows)
                row += first_rows
            if k + 1 in position:
                horizon_g[k + 1] = np.arange(row, row + horizon_rows)
                row += horizon_rows
            if k >= 1 and nc:
                path[k] = np.arange(row, row + nc)
                row += nc
        if nc:
            path[big_n] = np.arange(row, row + nc)
            row += nc
        self.horizon_rows = (np.concatenate([horizon_g[k] for k in stages]) if stages
                             else np.zeros(0, dtype=np.int64))
        self.size_g = row
        shift_g = np.empty(row, dtype=np.int64)
        for k, rows in gap.items():
            shift_g[rows] = gap[min(k + 1, big_n - 1)]
        for k, rows in path.items():
            shift_g[rows] = path[min(k + 1, big_n)]
        shift_g[self.first_rows] = self.first_rows
        for k, rows in horizon_g.items():
            shift_g[rows] = horizon_g.get(k + 1, rows)
        self.shift_g = shift_g
        self.equality = np.zeros(row, dtype=bool)
        for rows in gap.values():
            self.equality[rows] = True

    def shifts(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps of w and g that advance a solution by ``count`` stages."""
        shift_w, shift_g = self.shift_w, self.shift_g
        for _ in range(count - 1):
            shift_w, shift_g = shift_w[self.shift_w], shift_g[self.shift_g]
        return shift_w, shift_g


@dataclass(frozen=True)
class _Solve:
    """One NLP solve inside ``MPCPlanner.plan`` (U, X, cost, ... only when solved)."""

    status: PlanStatus
    message: str
    iterations: int
    U: np.ndarray | None = None
    X: np.ndarray | None = None
    cost: float = math.nan
    violation: float = math.nan
    duals: object = None
    slack: float | None = None
    horizon_slacks: np.ndarray | None = None


def _evaluate(fs: LinearisedValueConstraint, context, u0) -> tuple[float, np.ndarray, str]:
    """``(Q, dQ/du0, problem)``: ``problem`` is "" or why the value cannot be used."""
    try:
        value, gradient = fs.evaluate(context, u0)
    except Exception as exc:  # noqa: BLE001 - a failing value is a failed plan, reported
        return math.nan, np.full(fs.control_dim, math.nan), f"value_and_gradient raised: {exc}"
    if not (np.isfinite(value) and np.all(np.isfinite(gradient))):
        return value, gradient, f"value_and_gradient not finite at u0 = {u0}"
    return value, gradient, ""


def _checked_horizon(horizon_value, first_step, problem, horizon):
    """``horizon_value`` validated against the first-step constraint and the problem."""
    if horizon_value is None:
        return None
    if not isinstance(horizon_value, HorizonValueConstraint):
        raise TypeError(f"horizon_value: expected a HorizonValueConstraint or None, got "
                        f"{type(horizon_value).__name__}")
    if not isinstance(first_step, FirstStepConstraint):
        raise ValueError(f"horizon_value: expected a FirstStepConstraint as first_step with it "
                         f"(the horizon rows extend the first-step value condition of exact "
                         f"rows), got {type(first_step).__name__}")
    horizon_value.check_shapes(problem.state_dim, horizon)
    return horizon_value


@dataclass(frozen=True)
class _Duals:
    """The solver's last iterate and multipliers (for the next warm start)."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray


class MPCPlanner:
    """Multiple-shooting MPC of an ``OptimalControlProblem``; see the module docstring.

    ``plan(x0, parameters=P, warm_start=previous)`` solves from state ``x0 (n,)`` with stage
    parameters ``P (N+1, p)`` (default: the problem's default parameter at every stage) and the
    problem's reference unless ``reference (n,)`` is given.
    """

    def __init__(self, problem: OptimalControlProblem, config: MPCConfig | None = None, *,
                 first_step: FirstStepConstraint | None = None,
                 horizon_value: HorizonValueConstraint | None = None):
        if not isinstance(problem, OptimalControlProblem):
            raise TypeError(f"problem: expected an OptimalControlProblem, got "
                            f"{type(problem).__name__}")
        self.problem = problem
        self.config = MPCConfig() if config is None else config
        if not isinstance(self.config, MPCConfig):
            raise TypeError(f"config: expected an MPCConfig, got {type(self.config).__name__}")
        self.horizon = self.config.horizon
        if first_step is not None:
            if not isinstance(first_step, (FirstStepConstraint, LinearisedValueConstraint)):
                raise TypeError(f"first_step: expected a FirstStepConstraint, a "
                                f"LinearisedValueConstraint or None, got "
                                f"{type(first_step).__name__}")
            first_step.check_shapes(problem.state_dim, problem.control_dim)
        self.first_step = first_step
        self.horizon_value = _checked_horizon(horizon_value, first_step, problem, self.horizon)
        self.functions = HorizonFunctions(problem, self.horizon)
        self.compiled = self.config.compiled  # set to False if compilation was not possible
        self._build()

    # --- construction ---------------------------------------------------------------------
    def _build(self) -> None:
        pb, big_n, fs, hv = self.problem, self.horizon, self.first_step, self.horizon_value
        n, m, npar = pb.state_dim, pb.control_dim, pb.parameter_dim
        nc = pb.num_path_constraints
        self.layout = lay = _Layout(n, m, nc, big_n, fs.num_rows if fs is not None else 0,
                                    hv.stages if hv is not None else (),
                                    hv.num_rows if hv is not None else 0)
        horizon_theta = (ca.SX.sym("theta_h", hv.parameter_dim, len(hv.stages))
                         if hv is not None else None)
        horizon_slacks = {}
        rows = fs.rows_for(n) if fs is not None else None
        xs = [ca.SX.sym(f"x{k}", n) for k in range(big_n + 1)]
        us = [ca.SX.sym(f"u{k}", m) for k in range(big_n)]
        ref = ca.SX.sym("r", n)
        big_p = ca.SX.sym("P", npar, big_n + 1)
        w, g, cost = [], [], 0
        extra_params = []
        for k in range(big_n):
            w += [xs[k], us[k]]
            g.append(xs[k + 1] - pb.dynamics(xs[k], us[k]))
            if k == 0 and fs is not None:  # slack after u_0, the rows after stage 0's gaps
                slack = ca.SX.sym("s")
                theta = ca.SX.sym("theta", fs.parameter_dim)
                shared = ca.SX.sym("shared", fs.shared_dim)
                extra_params = [theta, shared]
                w.append(slack)
                g.append(rows(xs[0], us[0], theta, shared) - fs.margin + slack)
                cost += fs.penalty * slack
            if hv is not None and k + 1 in hv.stages:  # V at x_{k+1} = f(x_k, u_k), stage k
                i = hv.stages.index(k + 1)
                slack_h = ca.SX.sym(f"s_h{k + 1}")
                horizon_slacks[k + 1] = slack_h
                w.append(slack_h)
                g.append(hv.rows(pb.dynamics(xs[k], us[k]), horizon_theta[:, i]) - hv.margin
                         + slack_h)
                cost += hv.penalty * slack_h
            if k >= 1 and nc:
                g += pb.path_rows(xs[k], big_p[:, k])
            cost += pb.stage_cost(xs[k], us[k], ref)
        w.append(xs[big_n])
        if nc:
            g += pb.path_rows(xs[big_n], big_p[:, big_n])
        cost += pb.terminal_cost(xs[big_n], ref)
        w, g = ca.vertcat(*w), ca.vertcat(*g)
        if hv is not None:
            extra_params.append(ca.vec(horizon_theta))
        params = ca.vertcat(ref, ca.vec(big_p), *extra_params)
        nlp = {"x": w, "f": cost, "g": g, "p": params}
        # bounds that do not change between calls (x_0's entries are set per call)
        lbw, ubw = np.empty(lay.size_w), np.empty(lay.size_w)
        for k in range(big_n + 1):
            lbw[lay.x_index[k]], ubw[lay.x_index[k]] = pb.state_lower, pb.state_upper
        for k in range(big_n):
            lbw[lay.u_index[k]], ubw[lay.u_index[k]] = pb.control_lower, pb.control_upper
        if fs is not None:
            lbw[lay.slack_index], ubw[lay.slack_index] = 0.0, np.inf
            x0, u0 = ca.SX.sym("x0", n), ca.SX.sym("u0", m)
            self._first_rows = ca.Function("first_step_rows", [x0, u0, *extra_params[:2]],
                                           [rows(x0, u0, *extra_params[:2])])
        if hv is not None:
            lbw[lay.horizon_slack_index], ubw[lay.horizon_slack_index] = 0.0, np.inf
            big_x = ca.SX.sym("X", n, big_n + 1)
            theta_h = ca.SX.sym("theta_h", hv.parameter_dim, len(hv.stages))
            minima = [ca.mmin(hv.rows(big_x[:, k], theta_h[:, i]))
                      for i, k in enumerate(hv.stages)]
            self._horizon_minima = ca.Function("horizon_value_minima", [big_x, theta_h],
                                               [ca.vertcat(*minima)])
        self._lbw, self._ubw = lbw, ubw
        self._lbg = ca.DM(np.zeros(lay.size_g))
        self._ubg = ca.DM(np.where(lay.equality, 0.0, np.inf))
        self._solvers = self._make_solvers(nlp, cost, w, params)

    def _make_solvers(self, nlp, cost, w, params) -> dict[str, ca.Function]:
        """Solvers for a cold and a warm start (the same one where the options do not differ)."""
        cfg = self.config
        common = {"print_time": False, "error_on_fail": False}
        if cfg.solver == "sqp":
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", self.layout.size_g)
            hess = ca.Function("nlp_hess_l", [w, params, lam_f, lam_g],
                               [lam_f * ca.hessian(cost, w)[0]])
            opts = dict(common, qpsol="qrqp", hess_lag=hess, max_iter=cfg.max_iterations,
                        tol_pr=cfg.tolerance, tol_du=cfg.tolerance, print_header=False,
                        print_iteration=False, print_status=False,
                        qpsol_options={"print_iter": False, "print_header": False,
                                       "print_info": False, "error_on_fail": False},
                        **(cfg.solver_options or {}))
            solver = self._nlpsol("sqpmethod", nlp, opts)
            return {"cold": solver, "warm": solver}
        if cfg.solver == "fatrop":
            def fatrop(mu_init):
                inner = {"print_level": 0, "max_iter": cfg.max_iterations, "tol": cfg.tolerance,
                         "mu_init": mu_init, **(cfg.solver_options or {})}
                return self._nlpsol("fatrop", nlp, dict(
                    common, structure_detection="auto", equality=self.layout.equality.tolist(),
                    expand=True, fatrop=inner))
            # measured (docs/planners.md): a smaller barrier start helps warm starts; fatrop's
            # warm_start_init_point made one of 300 closed-loop solves fail, so it is off
            return {"cold": fatrop(1e-1), "warm": fatrop(cfg.warm_mu_init)}

        def ipopt(warm):
            inner = {"print_level": 0, "sb": "yes", "max_iter": cfg.max_iterations,
                     "tol": cfg.tolerance, **(cfg.solver_options or {})}
            if cfg.time_budget_s is not None:
                inner["max_wall_time"] = cfg.time_budget_s
            if warm:
                inner.update(warm_start_init_point="yes", mu_init=1e-4,
                             warm_start_bound_push=1e-6, warm_start_mult_bound_push=1e-6)
            return self._nlpsol("ipopt", nlp, dict(common, ipopt=inner))
        return {"cold": ipopt(False), "warm": ipopt(True)}

    def _nlpsol(self, plugin: str, nlp: dict, options: dict) -> ca.Function:
        solver = ca.nlpsol(f"mpc_{plugin}", plugin, nlp, options)
        if not self.config.compiled:
            return solver
        library = compile_nlp_dependencies(solver, nlp, f"mpc_{plugin}_n{self.horizon}")
        if library is None:
            self.compiled = False
            fallback_notice("planners.MPCPlanner(compiled=True)",
                            "CasADi's interpreted NLP functions: the same solutions, about 1.5x "
                            "the solve time, docs/planners.md")
            return solver
        options = {k: v for k, v in options.items() if k != "expand"}
        return ca.nlpsol(f"mpc_{plugin}", plugin, library, options)

    # --- one call -----------------------------------------------------------------------------
    def plan(self, x0, *, parameters=None, reference=None,
             warm_start: PlanResult | None = None, constraint_parameters=None,
             horizon_parameters=None) -> PlanResult:
        """Solve from ``x0``; see the class and module docstrings. ``constraint_parameters``:
        the first-step constraint's ``theta (p_row,)`` for this solve, or for a
        ``LinearisedValueConstraint`` its context ``(context_dim,)`` (required with a
        ``first_step`` constraint, refused without one). ``horizon_parameters``: the horizon
        constraint's context (required with a ``horizon_value`` constraint, refused without
        one); its stages' ``theta`` come from ``horizon_value.parameters(context, X, P)`` with
        ``X`` the rollout of the initial guess's controls from ``x0``."""
        start = time.perf_counter()
        pb, fs = self.problem, self.first_step
        x0 = check_state(x0, pb.state_dim)
        big_p = pb.parameters(parameters, self.horizon)
        ref = (pb.reference if reference is None
               else check_state(reference, pb.state_dim, "reference"))
        warm = check_warm_start(warm_start, self.horizon, pb)
        theta = self._check_theta(constraint_parameters)
        w0, lam = self._initial_guess(x0, warm)
        theta_h = self._horizon_theta(horizon_parameters, x0, w0, big_p)
        if isinstance(fs, LinearisedValueConstraint):
            return self._plan_linearised(x0, big_p, ref, warm, theta, w0, lam, start)
        solve = self._solve(x0, big_p, ref, theta, w0, lam, start, theta_h=theta_h)
        statuses = (solve.status.value,)
        if (solve.status is PlanStatus.MAX_ITERATIONS and lam is not None
                and self.config.retry_cold):  # once: the cold solver from the same iterate
            first = solve.iterations
            solve = self._solve(x0, big_p, ref, theta, w0, None, start, theta_h=theta_h)
            statuses += (solve.status.value,)
            solve = dataclasses.replace(solve, iterations=first + solve.iterations)
        if solve.status is not PlanStatus.SOLVED:
            result = self._fallback(x0, big_p, ref, warm, solve.status, solve.iterations, start,
                                    solve.message, theta, solve.slack, theta_h,
                                    solve.horizon_slacks)
            if fs is None:
                return result
            return dataclasses.replace(result, value_constraint=dataclasses.replace(
                result.value_constraint, statuses=statuses, linearisations=len(statuses)))
        record = (None if fs is None
                  else self._record(x0, solve.U[0], theta, solve.slack, solve.status,
                                    theta_h, solve.X, solve.horizon_slacks))
        if record is not None and len(statuses) > 1:
            record = dataclasses.replace(record, statuses=statuses,
                                         linearisations=len(statuses))
        return self._result(solve, start, record)

    def _horizon_theta(self, context, x0, w0, big_p) -> np.ndarray | None:
        """The horizon constraint's ``theta (stages, p_row)`` around the initial guess."""
        hv = self.horizon_value
        if hv is None:
            if context is not None:
                raise ValueError("horizon_parameters: expected None (this planner has no "
                                 "horizon_value constraint), got values")
            return None
        if context is None:
            raise ValueError("horizon_parameters: expected the horizon_value constraint's "
                             "context, got None")
        guess = self.functions.rollout_states(x0, w0[self.layout.u_index])
        theta_h = np.asarray(hv.parameters(np.asarray(context, dtype=np.float64), guess,
                                           big_p), dtype=np.float64)
        shape = (len(hv.stages), hv.parameter_dim)
        if theta_h.shape != shape or not np.all(np.isfinite(theta_h)):
            raise ValueError(f"horizon_value.parameters: expected {shape} finite values, got "
                             f"shape {theta_h.shape}")
        return theta_h

    def _horizon_values(self, X, theta_h) -> np.ndarray:
        """``(stages,)``: the minimum of the horizon rows at each horizon stage of ``X``."""
        X = np.asarray(X, dtype=np.float64).reshape(self.horizon + 1, -1)
        return np.asarray(self._horizon_minima(X.T, np.asarray(theta_h).T)).reshape(-1)

    def _initial_guess(self, x0, warm) -> tuple[np.ndarray, tuple | None]:
        """The initial iterate ``w0`` and the multipliers to start from (None: cold)."""
        pb, lay, big_n = self.problem, self.layout, self.horizon
        duals = warm.duals if warm is not None and isinstance(warm.duals, _Duals) else None
        if duals is not None and duals.w.size != lay.size_w:
            duals = None  # a plan of another planner (e.g. the plain MPC's): primal start only
        if duals is not None:  # the solver iterate behind the previous plan, shifted
            shift_w, shift_g = lay.shifts(warm.shifts + 1)
            w0 = duals.w[shift_w]
        else:
            U0 = (np.vstack([warm.U[1:], warm.U[-1:]]) if warm is not None
                  else np.tile(np.clip(0.0, pb.control_lower, pb.control_upper), (big_n, 1)))
            w0 = np.empty(lay.size_w)
            w0[lay.x_index] = self.functions.rollout_states(x0, U0)
            w0[lay.u_index] = U0
        w0[lay.x_index[0]] = x0
        lam = None
        if duals is not None and self.config.warm_start_duals:
            lam = (duals.lam_x[shift_w], duals.lam_g[shift_g])
        return w0, lam

    def _solve(self, x0, big_p, ref, theta, w0, lam, start, u0_bounds=None,
               theta_h=None) -> _Solve:
        """One NLP solve from ``w0`` (and multipliers ``lam``) with the constraint parameters
        ``theta`` (the NLP's), the horizon constraint's ``theta_h (stages, p_row)`` and, if
        given, ``u0_bounds = (lower, upper)`` on ``u_0`` instead of the control box; the status
        as described in the module docstring."""
        pb, lay, fs, hv = self.problem, self.layout, self.first_step, self.horizon_value
        extra = [] if fs is None else [theta, fs.shared]
        if hv is not None:
            # ca.vec of the (p_row, stages) symbol: stage by stage, i.e. theta_h's rows in order
            extra.append(np.asarray(theta_h, dtype=np.float64).reshape(-1))
        w0 = w0.copy()
        if fs is not None:  # the slack that makes the initial u_0 feasible
            w0[lay.slack_index] = max(0.0, fs.margin - self._model_value(
                x0, w0[lay.u_index[0]], theta))
        if hv is not None:  # and the horizon slacks that make the initial states feasible
            w0[lay.horizon_slack_index] = np.maximum(0.0, hv.margin - self._horizon_values(
                w0[lay.x_index], theta_h))
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[lay.x_index[0]] = x0
        ubw[lay.x_index[0]] = x0
        if u0_bounds is not None:
            lbw[lay.u_index[0]], ubw[lay.u_index[0]] = u0_bounds
        args = dict(p=np.concatenate([ref, big_p.reshape(-1), *extra]), lbg=self._lbg,
                    ubg=self._ubg, x0=w0, lbx=lbw, ubx=ubw)
        if lam is not None:
            args["lam_x0"], args["lam_g0"] = lam
        solver = self._solvers["cold" if lam is None else "warm"]
        try:
            out = solver(**args)
            stats = solver.stats()
        except RuntimeError as exc:  # an exception inside the solver
            return _Solve(PlanStatus.SOLVER_ERROR, f"solver raised: {exc}", 0)
        iterations = int(stats.get("iter_count", 0))
        w = np.asarray(out["x"]).reshape(-1)
        slack = float(w[lay.slack_index]) if fs is not None else None
        slacks_h = w[lay.horizon_slack_index].copy() if hv is not None else None
        if not np.all(np.isfinite(w)):
            return _Solve(PlanStatus.SOLVER_ERROR, "non-finite solution", iterations)
        U = w[lay.u_index]
        in_box = not (np.any(U < pb.control_lower - _BOX_TOL)
                      or np.any(U > pb.control_upper + _BOX_TOL))
        U = np.clip(U, pb.control_lower, pb.control_upper)
        X, cost, violation = self.functions.evaluate(x0, U, big_p, ref)
        status, message = self._status(stats, violation, iterations)
        if status is PlanStatus.SOLVED and not in_box:
            status, message = PlanStatus.SOLVER_ERROR, "solver returned controls outside the box"
        elapsed = time.perf_counter() - start
        budget = self.config.time_budget_s
        if budget is not None and elapsed > budget and status is not PlanStatus.INFEASIBLE:
            status, message = PlanStatus.TIME_BUDGET_EXCEEDED, f"{elapsed:.4g} s > {budget} s"
        if status is not PlanStatus.SOLVED:
            return _Solve(status, message, iterations, slack=slack, horizon_slacks=slacks_h)
        if fs is not None:
            cost += fs.penalty * slack
        if hv is not None:
            cost += hv.penalty * float(np.sum(slacks_h))
        duals = _Duals(w, np.asarray(out["lam_x"]).reshape(-1),
                       np.asarray(out["lam_g"]).reshape(-1))
        return _Solve(status, message, iterations, U, X, cost, violation, duals, slack,
                      slacks_h)

    def _result(self, solve: _Solve, start: float, record, iterations=None) -> PlanResult:
        U = solve.U
        return PlanResult(u0=U[0].copy(), U=U, X=solve.X, status=solve.status,
                          source=PlanSource.OPTIMIZER, cost=solve.cost,
                          constraint_violation=solve.violation,
                          iterations=solve.iterations if iterations is None else iterations,
                          solve_time_s=time.perf_counter() - start, duals=solve.duals,
                          message=solve.message, value_constraint=record)

    # --- sequential linearisation of a value outside the NLP -------------------------------------
    def _plan_linearised(self, x0, big_p, ref, warm, context, w0, lam, start) -> PlanResult:
        """``LinearisedValueConstraint``: a trust-region SQP on the one nonlinear row.

        Linearise the true Q at ``p``, the initial guess's ``u_0`` (the shifted previous plan's
        second control; cold: the box point nearest zero), and solve with ``u_0`` inside a
        trust region around ``p`` (none on the first solve); evaluate Q at the solution ``u``.
        The step is accepted when Q(u) meets the margin (``margin - constraint_tolerance``), or
        when neither Q(p) nor Q(u) does and Q(u) > Q(p); then ``p = u`` (and a trust region
        that bounded the step doubles). A rejected step halves the region to half the step,
        around the same ``p``. Stop when an accepted ``u`` meets the margin, was not bounded by
        the region, and the row was inactive or the linearisation exact at ``u`` (within
        ``constraint_tolerance``), after the second solve whose row needed slack (no control
        met the linearised margin: the shield will decide), or after ``max_linearisations``
        solves. Returns the last
        accepted solution that meets the margin (each one has no larger MPC cost than the one
        before: the previous point satisfied the solve's row), else the solved one of largest
        Q (the shield checks it like any nominal control), else the fallback plan with the
        status of the failed solve. Each solve starts from the last solution (iterate and
        multipliers); one that stops at the iteration limit is solved once more from the same
        iterate without multipliers (the cold solver: on crossing-18d this halved the failed
        calls). The record holds every solve's status (``linearisations`` counts the solves,
        the retry included)."""
        fs, lay, pb = self.first_step, self.layout, self.problem
        tol = self.config.constraint_tolerance
        lo, hi, width = pb.control_lower, pb.control_upper, pb.control_upper - pb.control_lower
        point = w0[lay.u_index[0]].copy()
        statuses, iterations, best, failed = [], 0, None, None
        radius = math.inf  # the trust region, as a share of the box's width per control
        unreachable = 0  # solves whose linearised row needed slack
        value, gradient, problem = _evaluate(fs, context, point)
        point_value = value
        for _ in range(fs.max_linearisations):
            if problem:  # no value at the point (a solved plan of unknown value is not returned)
                failed = _Solve(PlanStatus.SOLVER_ERROR, problem, 0)
                statuses.append(failed.status.value)
                break
            theta = fs.theta(value, gradient, point)
            bounds = None
            if np.isfinite(radius):
                bounds = (np.maximum(lo, point - radius * width),
                          np.minimum(hi, point + radius * width))
            solve = self._solve(x0, big_p, ref, theta, w0, lam, start, bounds)
            statuses.append(solve.status.value)
            iterations += solve.iterations
            if solve.status is PlanStatus.MAX_ITERATIONS and lam is not None:
                lam = None  # once: the cold solver (barrier from 0.1), the same primal start
                solve = self._solve(x0, big_p, ref, theta, w0, lam, start, bounds)
                statuses.append(solve.status.value)
                iterations += solve.iterations
            if solve.status is not PlanStatus.SOLVED:
                failed = solve
                break
            u = solve.U[0].copy()
            u_value, u_gradient, problem = _evaluate(fs, context, u)
            if problem:
                failed = _Solve(PlanStatus.SOLVER_ERROR, problem, 0)
                statuses.append(failed.status.value)
                break
            model = self._model_value(x0, u, theta)
            meets = u_value >= fs.margin - tol
            if meets or best is None or (not best[3] and u_value > best[1]):
                best = (solve, u_value, model, meets)
            step = np.max(np.abs(u - point) / width)
            bounded = bounds is not None and step >= radius - 1e-6
            accept = meets or (point_value < fs.margin - tol and u_value > point_value)
            w0, lam = solve.duals.w, (solve.duals.lam_x, solve.duals.lam_g)
            unreachable += bool(not meets and solve.slack > 1e-6)
            if unreachable >= 2:
                break  # twice no control met the linearised margin: the shield decides
            if accept:
                if meets and not bounded and (model > fs.margin + tol
                                              or abs(model - u_value) <= tol):
                    break  # a KKT point of the linearised problem where it is exact enough
                point, point_value, value, gradient = u, u_value, u_value, u_gradient
                if bounded:
                    radius *= 2.0
            else:
                radius = 0.5 * step
        if best is None:
            result = self._fallback(x0, big_p, ref, warm, failed.status, iterations, start,
                                    failed.message, context, failed.slack)
            return dataclasses.replace(result, value_constraint=dataclasses.replace(
                result.value_constraint, linearisations=len(statuses),
                statuses=tuple(statuses)))
        solve, value, model, meets = best
        record = ValueConstraintRecord(value=float(value), slack=solve.slack,
                                       margin=float(fs.margin), satisfied=bool(meets),
                                       linearisations=len(statuses), statuses=tuple(statuses),
                                       model_value=model)
        return self._result(solve, start, record, iterations)

    # --- the first-step constraint --------------------------------------------------------------
    def _check_theta(self, theta) -> np.ndarray | None:
        fs = self.first_step
        if fs is None:
            if theta is not None:
                raise ValueError("constraint_parameters: expected None (this planner has no "
                                 "first_step constraint), got values")
            return None
        size = (fs.context_dim if isinstance(fs, LinearisedValueConstraint)
                else fs.parameter_dim)
        if theta is None:
            raise ValueError(f"constraint_parameters: expected {size} values for the "
                             f"first_step constraint, got None")
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if theta.size != size or not np.all(np.isfinite(theta)):
            raise ValueError(f"constraint_parameters: expected {size} finite values, "
                             f"got {theta.size}")
        return theta

    def first_step_value(self, x0, u0, constraint_parameters) -> float:
        """The first-step constraint's true game value at ``u0``: ``min_i q_i(x0, u0; theta,
        shared)``, or a linearised constraint's ``value_and_gradient(context, u0)``."""
        if self.first_step is None:
            raise ValueError("first_step_value: this planner has no first_step constraint")
        return self._true_value(check_state(x0, self.problem.state_dim),
                                check_state(u0, self.problem.control_dim, "u0"),
                                self._check_theta(constraint_parameters))

    def _model_value(self, x0, u0, theta) -> float:
        """``min_i`` of the NLP's rows at ``u0`` (for a linearised constraint, the row)."""
        rows = self._first_rows(x0, u0, theta, self.first_step.shared)
        return float(np.min(np.asarray(rows)))

    def _true_value(self, x0, u0, theta) -> float:
        fs = self.first_step
        if isinstance(fs, LinearisedValueConstraint):
            try:
                return fs.evaluate(theta, u0)[0]
            except Exception:  # noqa: BLE001 - recorded as NaN (not evaluated)
                return math.nan
        return self._model_value(x0, u0, theta)

    def _record(self, x0, u0, theta, slack: float | None, status: PlanStatus, theta_h=None,
                X=None, slacks_h=None) -> ValueConstraintRecord:
        fs, hv = self.first_step, self.horizon_value
        value = self._true_value(x0, u0, theta)
        model = math.nan if isinstance(fs, LinearisedValueConstraint) else value
        horizon = {}
        if hv is not None:
            stages = len(hv.stages)
            values = (self._horizon_values(X, theta_h) if X is not None
                      else np.full(stages, math.nan))
            slacks = np.full(stages, math.nan) if slacks_h is None else slacks_h
            horizon = dict(horizon_stages=hv.stages,
                           horizon_values=tuple(float(v) for v in values),
                           horizon_slacks=tuple(float(v) for v in slacks))
        return ValueConstraintRecord(value=value, slack=math.nan if slack is None else slack,
                                     margin=float(fs.margin),
                                     satisfied=bool(value >= fs.margin
                                                    - self.config.constraint_tolerance),
                                     statuses=(status.value,), model_value=model, **horizon)

    def _status(self, stats: dict, violation: float, iterations: int) -> tuple[PlanStatus, str]:
        tol = self.config.constraint_tolerance
        raw = stats.get("return_status", "")
        text = str(raw)
        if stats.get("success", False):
            if violation > tol:
                return PlanStatus.SOLVER_ERROR, (f"solver reported success ({text}) but the "
                                                 f"rollout violates constraints by {violation:.3g}")
            return PlanStatus.SOLVED, text
        if text in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded"):
            return PlanStatus.TIME_BUDGET_EXCEEDED, text
        if text in ("Infeasible_Problem_Detected",):
            return PlanStatus.INFEASIBLE, text
        if text == "Maximum_Iterations_Exceeded" or iterations >= self.config.max_iterations:
            return PlanStatus.MAX_ITERATIONS, text
        if violation > tol:  # stalled at an infeasible point (e.g. an infeasible QP in the SQP)
            return PlanStatus.INFEASIBLE, f"{text}: stopped with violation {violation:.3g}"
        return PlanStatus.SOLVER_ERROR, text

    def _fallback(self, x0, big_p, ref, warm, status, iterations, start, message,
                  theta=None, slack=None, theta_h=None, slacks_h=None) -> PlanResult:
        result = fallback_plan(self.functions, x0, big_p, ref, warm, status, iterations, start,
                               message, self.config.constraint_tolerance)
        if self.first_step is None:
            return result
        record = self._record(x0, result.u0, theta, slack, status, theta_h,
                              result.X if theta_h is not None else None, None)
        return dataclasses.replace(result, value_constraint=record)

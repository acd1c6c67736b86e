"""What a planner returns when its optimiser fails, and the input checks shared by the planners.

``fallback_plan``: the previous plan advanced by one step (its last control repeated), re-rolled
from the current state, if it still satisfies the current constraints (within the planner's
``constraint_tolerance``) and has been shifted fewer than N times; otherwise the problem's
stopping controls (or its stopping law, rolled out), re-rolled. Either way the status of the
failed solve is kept and ``source`` says which plan was returned.
"""

from __future__ import annotations

import time

import numpy as np

from .ocp import HorizonFunctions, OptimalControlProblem
from .plan import PlanResult, PlanSource, PlanStatus

__all__ = ["fallback_plan", "check_state", "check_warm_start"]


def fallback_plan(functions: HorizonFunctions, x0, big_p, ref, warm: PlanResult | None,
                  status: PlanStatus, iterations: int, start: float, message: str,
                  tolerance: float) -> PlanResult:
    """The shifted previous plan if still valid, else the stopping controls (both re-rolled)."""
    big_n = functions.horizon
    if warm is not None and warm.shifts + 1 < big_n:
        U = np.vstack([warm.U[1:], warm.U[-1:]])
        X, cost, violation = functions.evaluate(x0, U, big_p, ref)
        if violation <= tolerance:
            return PlanResult(u0=U[0].copy(), U=U, X=X, status=status,
                              source=PlanSource.SHIFTED_PREVIOUS, cost=cost,
                              constraint_violation=violation, iterations=iterations,
                              solve_time_s=time.perf_counter() - start, shifts=warm.shifts + 1,
                              duals=warm.duals,
                              message=message + " (shifted previous plan)")
    U = _stopping_controls(functions, x0)
    X, cost, violation = functions.evaluate(x0, U, big_p, ref)
    return PlanResult(u0=U[0].copy(), U=U, X=X, status=status, source=PlanSource.STOPPING,
                      cost=cost, constraint_violation=violation, iterations=iterations,
                      solve_time_s=time.perf_counter() - start, shifts=0, duals=None,
                      message=message + " (stopping controls)")


def _stopping_controls(functions: HorizonFunctions, x0: np.ndarray) -> np.ndarray:
    pb, big_n = functions.problem, functions.horizon
    if pb.stopping_law is None:
        return np.tile(pb.stopping_control, (big_n, 1))
    U, x = np.empty((big_n, pb.control_dim)), x0
    for k in range(big_n):
        U[k] = np.clip(pb.stopping_law(x), pb.control_lower, pb.control_upper)
        x = np.asarray(functions.step(x, U[k])).reshape(-1)
    return U


def check_state(value, n: int, name: str = "x0") -> np.ndarray:
    try:
        x = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected an array of {n} numbers, got "
                        f"{type(value).__name__}") from exc
    if x.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: expected finite values, got {x.tolist()}")
    return x


def check_warm_start(warm: PlanResult | None, horizon: int, problem: OptimalControlProblem):
    if warm is None:
        return None
    if not isinstance(warm, PlanResult):
        raise TypeError(f"warm_start: expected a PlanResult or None, got {type(warm).__name__}")
    if warm.U.shape != (horizon, problem.control_dim):
        raise ValueError(f"warm_start: expected a plan of {horizon} controls of size "
                         f"{problem.control_dim}, got U of shape {warm.U.shape}")
    return warm

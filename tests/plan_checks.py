"""A check shared by the MPC and iLQR tests: a crossing-18d plan, judged by the scenario's own
margins and the numpy simulator (not by the planner's functions)."""

from __future__ import annotations

import numpy as np


def assert_feasible_crossing_plan(result, x0, scenario, positions, tol: float) -> None:
    """The controls lie in the box, the states are the simulator's rollout of them, and the
    footprint keeps ``collision_margin`` 0.5 m from the predicted opponent ``positions`` (T+1, 2)
    and ``road_margin`` 0.1 m from the road edges (the default problem's), within ``tol``."""
    ego = scenario.dynamics.ego
    assert np.all(result.U >= ego.control_lower) and np.all(result.U <= ego.control_upper)
    states = [x0]
    for u in result.U:
        states.append(ego.step(states[-1], u))
    np.testing.assert_allclose(result.X, np.array(states), atol=1e-9)
    terms = scenario.margins.failure_terms(np.concatenate([result.X[1:], positions[1:]], axis=1))
    assert terms["collision"].min() >= 0.5 - tol
    assert terms["road"].min() >= 0.1 - tol

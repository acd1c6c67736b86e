"""CasADi MPC: Riccati answers, honest statuses and fallbacks, constraint satisfaction, closed loop.

Independent references: python-control's ``dare``/``dlqr`` for the linear-quadratic problem, the
numpy simulator of ``games.dynamics`` for rollouts, the scenario's own margins for the road and
collision constraints, and hand-made infeasible problems.
"""

from __future__ import annotations

import pickle

import control
import numpy as np
import pytest
from lq_problems import A, B, Q, R, lq_problem
from plan_checks import assert_feasible_crossing_plan

import games
from games.simulate import Outcome, simulate
from planners import (
    LinearDynamics,
    MPCConfig,
    MPCPlanner,
    NoisilyRationalHuman,
    OptimalControlProblem,
    PlannerPolicy,
    PlanSource,
    PlanStatus,
    crossing_problem,
    opponent_parameters,
)
from planners.mpc import MPC_SOLVERS


def infeasible_problem():
    """Double integrator from rest with |u| <= 1 that must have position >= 10 at every k >= 1."""
    return OptimalControlProblem(
        state_dim=2, control_dim=1, dynamics=LinearDynamics(A, B[:, :1]), control_lower=[-1.0],
        control_upper=[1.0], state_weight=np.eye(2), control_weight=np.eye(1),
        terminal_weight=np.eye(2), reference=np.zeros(2), state_lower=[10.0, -np.inf])


def crossing_obstacle(horizon, start=(62.0, 8.0), velocity=(0.0, -1.0)):
    t = np.arange(horizon + 1)[:, None] * 0.1
    return opponent_parameters(np.asarray(start) + t * np.asarray(velocity))


@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_unconstrained_lq_matches_riccati(solver):
    # with the DARE solution as terminal weight the finite-horizon optimum is the LQR one:
    # cost x0' P x0 and first control -K x0, whatever the horizon
    P, _, _ = control.dare(A, B, Q, R)
    K, _, _ = control.dlqr(A, B, Q, R)
    x0 = np.array([1.0, -0.5])
    result = MPCPlanner(lq_problem(P), MPCConfig(horizon=8, solver=solver)).plan(x0)
    assert result.solved
    np.testing.assert_allclose(result.cost, x0 @ P @ x0, rtol=1e-7)
    np.testing.assert_allclose(result.u0, -K @ x0, atol=1e-6)


@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_infeasible_problem_reports_infeasible(solver):
    result = MPCPlanner(infeasible_problem(), MPCConfig(horizon=6, solver=solver)).plan(
        np.zeros(2))
    assert result.status is PlanStatus.INFEASIBLE
    assert not result.solved
    assert result.source is PlanSource.STOPPING  # no previous plan to fall back on
    assert np.all(np.abs(result.U) <= 1.0)
    assert result.constraint_violation > 1.0


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.array([0.0, np.inf])])
def test_non_finite_state_raises(bad):
    planner = MPCPlanner(lq_problem(np.eye(2)), MPCConfig(horizon=3))
    with pytest.raises(ValueError, match="x0: expected finite values"):
        planner.plan(bad)


def test_wrong_shapes_raise():
    planner = MPCPlanner(lq_problem(np.eye(2)), MPCConfig(horizon=3))
    with pytest.raises(ValueError, match=r"x0: expected shape \(2,\)"):
        planner.plan(np.zeros(3))
    with pytest.raises(ValueError, match="stage parameters: expected shape"):
        planner.plan(np.zeros(2), parameters=np.zeros((2, 1)))
    with pytest.raises(TypeError, match="warm_start: expected a PlanResult"):
        planner.plan(np.zeros(2), warm_start="previous")


@pytest.mark.parametrize("kwargs, match", [
    (dict(horizon=0), "horizon: expected an integer >= 1"),
    (dict(horizon=2.5), "horizon: expected an integer >= 1"),
    (dict(solver="acados"), "solver: expected one of"),
    (dict(max_iterations=0), "max_iterations: expected an integer >= 1"),
    (dict(tolerance=0.0), "tolerance: expected > 0"),
    (dict(constraint_tolerance=-1.0), "constraint_tolerance: expected > 0"),
    (dict(time_budget_s=0.0), "time_budget_s: expected > 0 or None"),
    (dict(warm_mu_init=0.0), "warm_mu_init: expected > 0"),
    (dict(solver_options=[("tol", 1e-3)]), "solver_options: expected a dict"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPCConfig(**kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(control_weight=np.zeros((2, 2))), "control_weight: expected a positive definite"),
    (dict(state_weight=-np.eye(2)), "state_weight: expected a positive semi-definite"),
    (dict(control_lower=[1.0, 1.0], control_upper=[0.0, 0.0]), "control box: expected finite"),
    (dict(state_lower=[1.0, 0.0], state_upper=[0.0, 0.0]), "state bounds: expected lower"),
    (dict(reference=np.zeros(3)), "reference: expected 2 values"),
])
def test_problem_validation(kwargs, match):
    base = dict(state_dim=2, control_dim=2, dynamics=LinearDynamics(A, B),
                control_lower=[-1.0, -1.0], control_upper=[1.0, 1.0], state_weight=Q,
                control_weight=R, terminal_weight=Q, reference=np.zeros(2))
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        OptimalControlProblem(**base)


@pytest.mark.parametrize("solver", ["fatrop", "sqp"])
def test_plan_satisfies_constraints_with_an_active_obstacle(crossing18d, solver):
    # a pedestrian ahead in the lane: the plan must brake or swerve; check it with the scenario's
    # own margins and the numpy simulator, not with the planner's own functions
    problem = crossing_problem(crossing18d)
    horizon = 20
    planner = MPCPlanner(problem, MPCConfig(horizon=horizon, solver=solver))
    x0 = np.array([40.0, 4.0, 14.0, 0.0, 0.0])
    obstacle = crossing_obstacle(horizon, start=(62.0, 6.0), velocity=(0.0, -0.5))
    result = planner.plan(x0, parameters=obstacle)
    assert result.solved
    assert_feasible_crossing_plan(result, x0, crossing18d, obstacle[:, :2], 1e-4)
    assert np.all(result.X[1:, 2] >= -1e-9) and np.all(np.abs(result.X[1:, 4]) <= 0.35 + 1e-9)
    # the obstacle is binding: the unconstrained plan would drive straight through it
    free = planner.plan(x0)
    assert free.cost < result.cost


def test_failed_solve_returns_shifted_previous_plan(crossing18d):
    problem = crossing_problem(crossing18d)
    horizon = 10
    good = MPCPlanner(problem, MPCConfig(horizon=horizon))
    starved = MPCPlanner(problem, MPCConfig(horizon=horizon, max_iterations=1))
    x0 = np.array([30.0, 3.0, 12.0, 0.05, 0.0])
    first = good.plan(x0)
    assert first.solved
    x1 = crossing18d.dynamics.ego.step(x0, first.u0)
    result = starved.plan(x1, warm_start=first)
    assert result.status is PlanStatus.MAX_ITERATIONS
    assert result.source is PlanSource.SHIFTED_PREVIOUS and result.shifts == 1
    np.testing.assert_allclose(result.U, np.vstack([first.U[1:], first.U[-1:]]))
    np.testing.assert_allclose(result.X[0], x1)
    assert not result.solved


def test_invalid_previous_plan_gives_stopping_controls(crossing18d):
    # the previous plan drives through an opponent that has appeared: it is not valid any more
    problem = crossing_problem(crossing18d)
    horizon = 10
    first = MPCPlanner(problem, MPCConfig(horizon=horizon)).plan(
        np.array([30.0, 4.0, 12.0, 0.0, 0.0]))
    x1 = crossing18d.dynamics.ego.step(np.array([30.0, 4.0, 12.0, 0.0, 0.0]), first.u0)
    blocking = opponent_parameters(np.tile([x1[0] + 8.0, 4.0], (horizon + 1, 1)))
    starved = MPCPlanner(problem, MPCConfig(horizon=horizon, max_iterations=1))
    result = starved.plan(x1, parameters=blocking, warm_start=first)
    assert result.status is not PlanStatus.SOLVED
    assert result.source is PlanSource.STOPPING
    # full braking, with the bicycle's stopping law on the steering
    ego = crossing18d.dynamics.ego
    np.testing.assert_allclose(result.U[:, 0], ego.accel_bounds[0])
    np.testing.assert_allclose(result.u0, np.clip(problem.stopping_law(x1), ego.control_lower,
                                                  ego.control_upper))


def test_stopping_law_straightens_a_swerving_car(crossing18d):
    problem = crossing_problem(crossing18d)
    x = np.array([60.0, 2.5, 14.0, -0.3, -0.2])  # heading right, wheel turned right
    u = problem.stopping_law(x)
    assert u[0] == crossing18d.dynamics.ego.accel_bounds[0]
    assert u[1] > 0  # steering back to the left
    ego = crossing18d.dynamics.ego
    for _ in range(30):
        x = ego.step(x, np.clip(problem.stopping_law(x), ego.control_lower, ego.control_upper))
    assert x[2] == 0.0 and abs(x[3]) < 0.3


def test_time_budget_is_reported(crossing18d):
    planner = MPCPlanner(crossing_problem(crossing18d), MPCConfig(horizon=10,
                                                                   time_budget_s=1e-9))
    result = planner.plan(np.array([30.0, 4.0, 12.0, 0.0, 0.0]))
    assert result.status is PlanStatus.TIME_BUDGET_EXCEEDED
    assert not result.solved


def test_warm_start_reduces_iterations(crossing18d):
    problem = crossing_problem(crossing18d)
    planner = MPCPlanner(problem, MPCConfig(horizon=20))
    x0 = np.array([30.0, 3.0, 12.0, 0.0, 0.0])
    cold = planner.plan(x0)
    x1 = crossing18d.dynamics.ego.step(x0, cold.u0)
    warm = planner.plan(x1, warm_start=cold)
    again_cold = planner.plan(x1)
    assert warm.solved and again_cold.solved
    assert warm.iterations <= again_cold.iterations
    np.testing.assert_allclose(warm.u0, again_cold.u0, atol=1e-4)


def test_solver_options_reach_the_solver(crossing18d):
    """An option passed through ``solver_options`` is really applied: an iteration limit of one
    makes fatrop stop early, which the plan reports (not as solved)."""
    problem = crossing_problem(crossing18d)
    x0 = np.array([30.0, 3.0, 12.0, 0.0, 0.0])
    full = MPCPlanner(problem, MPCConfig(horizon=10)).plan(x0)
    capped = MPCPlanner(problem, MPCConfig(horizon=10, solver_options={"max_iter": 1})).plan(x0)
    assert full.solved and full.iterations > 2
    assert capped.iterations < full.iterations and not capped.solved
    assert np.all(np.isfinite(capped.u0))


def test_point_mass_problem_respects_road_bounds(crossing5d):
    problem = crossing_problem(crossing5d)
    planner = MPCPlanner(problem, MPCConfig(horizon=15))
    # the lane reference is y = 3; ask for y = 0 (off the road): the plan must stop at the bound
    result = planner.plan(np.array([20.0, 2.0, 12.0]), reference=np.array([0.0, 0.0, 12.0]))
    assert result.solved
    assert result.X[1:, 1].min() >= crossing5d.margins.road_lower_y + 0.1 - 1e-6
    assert result.X[-1, 1] < 1.2  # it does go to the edge


def _closed_loop(scenario, policy, trials):
    return simulate(scenario, policy, NoisilyRationalHuman(), seed=3, trials=trials,
                    record=False)


def test_mpc_drives_crossing18d_to_completion(crossing18d):
    scenario = crossing18d.with_time_limit(8.0)
    policy = PlannerPolicy(planner="mpc")
    result = _closed_loop(scenario, policy, np.arange(3))
    assert np.all(result.outcome == Outcome.COMPLETED)
    stats = policy.statistics()
    assert stats["calls"] > 0


def test_policy_trials_are_independent_and_picklable(crossing18d):
    scenario = crossing18d.with_time_limit(1.5)
    policy = PlannerPolicy(planner="mpc", config=MPCConfig(horizon=10))
    clone = pickle.loads(pickle.dumps(policy))
    both = simulate(scenario, policy, NoisilyRationalHuman(), seed=5, trials=np.arange(3))
    # the unpickled copy built its own solver and sees only trial 2
    alone = simulate(scenario, clone, NoisilyRationalHuman(), seed=5, trials=np.array([2]))
    np.testing.assert_allclose(alone.ego_controls[0], both.ego_controls[2], atol=1e-12)
    pickle.dumps(policy)  # still picklable after reset (the solver is dropped)


def test_both_planners_satisfy_the_planner_protocol():
    from planners import ILQRPlanner, MPCPlanner, Planner, crossing_problem

    problem = crossing_problem(games.scenario("crossing-5d"))
    for planner in (MPCPlanner(problem), ILQRPlanner(problem)):
        assert isinstance(planner, Planner)
        assert planner.horizon == 20 and isinstance(planner.compiled, bool)

"""iLQR: Riccati answers, box QP against scipy, derivatives against finite differences, back-ends
against each other, constraints, statuses, closed loop; and the opponent prediction by hand."""

from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest
from lq_problems import A, B, Q, R, lq_problem
from plan_checks import assert_feasible_crossing_plan
from scipy.optimize import minimize

from games.joint import JointState
from games.simulate import Outcome, simulate
from planners import (
    ILQRConfig,
    ILQRPlanner,
    LinearDynamics,
    NoisilyRationalHuman,
    OptimalControlProblem,
    PlannerPolicy,
    PlanSource,
    PlanStatus,
    boxqp,
    crossing_problem,
    opponent_parameters,
    predict_opponent,
)
from planners.crossing import BicycleRK4
from planners.ilqr import ILQR_BACKENDS, _StageFunctions


@pytest.mark.parametrize("backend", ILQR_BACKENDS)
def test_unconstrained_lq_matches_riccati(backend):
    P, _, _ = control.dare(A, B, Q, R)
    K, _, _ = control.dlqr(A, B, Q, R)
    x0 = np.array([1.0, -0.5])
    planner = ILQRPlanner(lq_problem(P), ILQRConfig(horizon=8, backend=backend))
    result = planner.plan(x0)
    assert result.solved
    np.testing.assert_allclose(result.cost, x0 @ P @ x0, rtol=1e-8)
    np.testing.assert_allclose(result.u0, -K @ x0, atol=1e-8)
    # the feedback gain of the first stage is the LQR gain (u = U + K (x - X), K_ilqr = -K_lqr)
    np.testing.assert_allclose(result.K[0], -K, atol=1e-8)


def test_box_qp_matches_scipy(rng):
    for _ in range(100):
        m = int(rng.integers(1, 4))
        root = rng.normal(size=(m, m))
        H = root @ root.T + 0.1 * np.eye(m)
        g = rng.normal(size=m) * 3
        lower = -rng.uniform(0.0, 1.0, m)
        upper = rng.uniform(0.0, 1.0, m)
        d, _, _ = boxqp.solve_numpy(H, g, lower, upper)
        ref = minimize(lambda v, H=H, g=g: 0.5 * v @ H @ v + g @ v, np.zeros(m),
                       jac=lambda v, H=H, g=g: H @ v + g,
                       bounds=list(zip(lower, upper, strict=True)),
                       method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
        objective = 0.5 * d @ H @ d + g @ d
        assert objective <= ref.fun + 1e-9
        assert np.all(d >= lower - 1e-12) and np.all(d <= upper + 1e-12)


def test_box_qp_symbolic_equals_numpy(rng):
    m, n = 2, 3
    h, g = ca.SX.sym("H", m, m), ca.SX.sym("g", m)
    lo, hi, b = ca.SX.sym("lo", m), ca.SX.sym("hi", m), ca.SX.sym("B", m, n)
    d, k = boxqp.solve_symbolic(h, g, lo, hi, b)
    f = ca.Function("qp", [h, g, lo, hi, b], [d, k])
    for _ in range(100):
        root = rng.normal(size=(m, m))
        H = root @ root.T + 0.1 * np.eye(m)
        g_v, B_v = rng.normal(size=m) * 3, rng.normal(size=(m, n))
        lower, upper = -rng.uniform(0, 1, m), rng.uniform(0, 1, m)
        d_ref, k_ref, _ = boxqp.solve_numpy(H, g_v, lower, upper, B_v)
        d_sym, k_sym = f(H, g_v, lower, upper, B_v)
        np.testing.assert_allclose(np.asarray(d_sym).ravel(), d_ref, atol=1e-10)
        np.testing.assert_allclose(np.asarray(k_sym), k_ref, atol=1e-10)


def test_linearisation_matches_finite_differences(crossing18d, rng):
    problem = crossing_problem(crossing18d)
    stages = _StageFunctions(problem)
    step = ca.Function("f", *_sym_step(problem))
    cost = stages.cost
    eps = 1e-6
    for _ in range(5):
        x = np.array([rng.uniform(20, 80), rng.uniform(2, 6), rng.uniform(5, 15),
                      rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
        u = np.array([rng.uniform(-3, 3), rng.uniform(-1, 1)])
        p = np.array([x[0] + rng.uniform(2, 6), x[1] + rng.uniform(-2, 2), 1.0])
        lam = rng.uniform(0, 2, problem.num_constraint_rows)
        rho, r = 50.0, problem.reference
        a, b, lx, lu, *_ = (np.asarray(v) for v in stages.lin(x, u, p, lam, rho, r, 1.0))
        num_a = np.column_stack([(np.asarray(step(x + eps * e, u)) - np.asarray(
            step(x - eps * e, u))).ravel() / (2 * eps) for e in np.eye(5)])
        num_b = np.column_stack([(np.asarray(step(x, u + eps * e)) - np.asarray(
            step(x, u - eps * e))).ravel() / (2 * eps) for e in np.eye(2)])
        np.testing.assert_allclose(a, num_a, atol=1e-6)
        np.testing.assert_allclose(b, num_b, atol=1e-6)

        def aug(xx, uu, p=p, lam=lam, rho=rho, r=r):
            return float(cost(xx, uu, p, lam, rho, r, 1.0)[0])
        num_lx = [(aug(x + eps * e, u) - aug(x - eps * e, u)) / (2 * eps) for e in np.eye(5)]
        num_lu = [(aug(x, u + eps * e) - aug(x, u - eps * e)) / (2 * eps) for e in np.eye(2)]
        np.testing.assert_allclose(lx.ravel(), num_lx, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(lu.ravel(), num_lu, rtol=1e-5, atol=1e-5)


def _sym_step(problem):
    x, u = ca.SX.sym("x", problem.state_dim), ca.SX.sym("u", problem.control_dim)
    return [x, u], [problem.dynamics(x, u)]


def test_symbolic_bicycle_matches_the_simulator(crossing18d, rng):
    ego = crossing18d.dynamics.ego
    step = ca.Function("f", *_sym_step(crossing_problem(crossing18d)))
    for _ in range(50):  # states and controls that stay inside the v and delta bounds
        x = np.array([rng.uniform(0, 100), rng.uniform(0, 10), rng.uniform(2, 18),
                      rng.uniform(-1, 1), rng.uniform(-0.2, 0.2)])
        u = np.array([rng.uniform(-6, 4), rng.uniform(-1, 1)])
        np.testing.assert_allclose(np.asarray(step(x, u)).ravel(), ego.step(x, u), atol=1e-12)
    assert isinstance(crossing_problem(crossing18d).dynamics, BicycleRK4)


def test_backends_agree_with_active_constraints(crossing18d):
    problem = crossing_problem(crossing18d)
    x0 = np.array([40.0, 4.0, 14.0, 0.0, 0.0])
    t = np.arange(21)[:, None] * 0.1
    obstacle = opponent_parameters(np.array([62.0, 6.0]) + t * np.array([0.0, -0.5]))
    results = {b: ILQRPlanner(problem, ILQRConfig(horizon=20, backend=b)).plan(
        x0, parameters=obstacle) for b in ILQR_BACKENDS}
    ref = results["numpy"]
    assert ref.solved
    for name, res in results.items():
        assert res.status is ref.status and res.iterations == ref.iterations, name
        np.testing.assert_allclose(res.U, ref.U, atol=1e-7, err_msg=name)
        np.testing.assert_allclose(res.cost, ref.cost, rtol=1e-9, err_msg=name)


def test_plan_satisfies_constraints(crossing18d):
    problem = crossing_problem(crossing18d)
    planner = ILQRPlanner(problem, ILQRConfig(horizon=20))
    x0 = np.array([40.0, 4.0, 14.0, 0.0, 0.0])
    t = np.arange(21)[:, None] * 0.1
    positions = np.array([62.0, 6.0]) + t * np.array([0.0, -0.5])
    result = planner.plan(x0, parameters=opponent_parameters(positions))
    assert result.solved
    tol = ILQRConfig().constraint_tolerance
    assert_feasible_crossing_plan(result, x0, crossing18d, positions, tol)
    assert result.constraint_violation <= tol


def test_infeasible_problem_reports_infeasible():
    problem = OptimalControlProblem(
        state_dim=2, control_dim=1, dynamics=LinearDynamics(A, B[:, :1]), control_lower=[-1.0],
        control_upper=[1.0], state_weight=np.eye(2), control_weight=np.eye(1),
        terminal_weight=np.eye(2), reference=np.zeros(2), state_lower=[10.0, -np.inf])
    result = ILQRPlanner(problem, ILQRConfig(horizon=6, backend="interpreted")).plan(np.zeros(2))
    assert result.status is PlanStatus.INFEASIBLE
    assert result.source is PlanSource.STOPPING
    assert np.all(np.abs(result.U) <= 1.0)


def test_non_finite_state_raises(crossing18d):
    planner = ILQRPlanner(crossing_problem(crossing18d), ILQRConfig(horizon=5,
                                                                    backend="interpreted"))
    with pytest.raises(ValueError, match="x0: expected finite values"):
        planner.plan(np.array([0.0, 4.0, np.nan, 0.0, 0.0]))


@pytest.mark.parametrize("kwargs, match", [
    (dict(horizon=0), "horizon: expected an integer >= 1"),
    (dict(max_iterations=0), "max_iterations: expected an integer >= 1"),
    (dict(line_search=()), "line_search: expected step sizes"),
    (dict(line_search=(1.5,)), "line_search: expected step sizes"),
    (dict(backend="jax"), "backend: expected one of"),
    (dict(penalty_factor=1.0), "penalty_factor: expected > 1"),
    (dict(regularization_init=-1.0), "regularization_init: expected >= 0"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ILQRConfig(**kwargs)


def test_ilqr_drives_crossing18d_to_completion(crossing18d):
    scenario = crossing18d.with_time_limit(8.0)
    policy = PlannerPolicy(planner="ilqr")
    result = simulate(scenario, policy, NoisilyRationalHuman(), seed=3, trials=np.arange(3),
                      record=False)
    assert np.all(result.outcome == Outcome.COMPLETED)


def test_prediction_by_hand(crossing5d, crossing18d):
    # crossing-5d: MAP pedestrian -> vy = centre of [-2, 2] = 0; MAP segway -> centre of
    # [-8, 0] = -4 m/s, i.e. -0.4 m per step
    z = JointState(np.array([[50.0, 3.0, 12.0, 10.0], [50.0, 3.0, 12.0, 10.0]]),
                   np.array([[0.7, 0.3], [0.2, 0.8]]))
    pos = predict_opponent(crossing5d, z, 3)
    np.testing.assert_allclose(pos[0], [[90.0, 10.0]] * 4)
    np.testing.assert_allclose(pos[1, :, 1], [10.0, 9.6, 9.2, 8.8])
    # crossing-18d: human at (80, 10), MAP pedestrian and goal g1 = (65, 0): nominal
    # -0.4 (p - g) = (-6, -4) saturated to the full box -> (-0.75, -4); band +-(0.2, 3)
    # -> vx [-0.75, -0.55], vy [-7, -1]; with the pedestrian box vy [-2, 2]: vy [-2, -1]
    # centre (-0.65, -1.5)
    b = np.zeros(11)
    b[0], b[1] = 0.6, 0.4
    b[2:] = 0.05
    b[2] = 0.6
    x = np.array([[20.0, 4.0, 12.0, 0.0, 0.0, 80.0, 10.0]])
    pos = predict_opponent(crossing18d, JointState(x, b[None]), 2)
    np.testing.assert_allclose(pos[0, 1], [80.0 - 0.065, 10.0 - 0.15])
    np.testing.assert_allclose(pos[0, 2], [80.0 - 0.13, 10.0 - 0.30])

"""The value-constrained MPC (``mpc-vc``, docs/value_constraint.md): the first control's game
value condition, its plan record, warm start, the hand-off of failed solves to the shield, and
the registered ego. References: the shield's own value source (``GridValueSource.q_value``,
``GridValue.q_value``), not the constraint's rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

import games
from games.joint import JointState

pytest.importorskip("casadi")

from dgshield.plugins.value_constrained import ValueCondition  # noqa: E402
from dgshield.registry import make_ego, make_value_source  # noqa: E402
from planners import (  # noqa: E402
    MPCConfig,
    MPCPlanner,
    PlanStatus,
    crossing_problem,
    opponent_parameters,
    predict_opponent,
)
from shield.reasons import Reason  # noqa: E402

# a crossing-5d state (found by a search over seed-1 starts) where the plain MPC's first control
# has the Deception Game one-step value -0.26, below the shield's margin 0.2
STATE = np.array([75.0, 3.6744594965155875, 10.322044075085044, 5.421994919627499])
BELIEF = np.array([0.2191887999172562, 0.7808112000827439])


@pytest.fixture(scope="module")
def crossing5d():
    return games.scenario("crossing-5d")


@pytest.fixture(scope="module")
def source5d(crossing5d):
    return make_value_source("deception-game", crossing5d).value_function


def _planner_pair(scenario):
    """The plain MPC, the value-constrained one, and its first-step condition."""
    problem = crossing_problem(scenario)
    condition = ValueCondition()(scenario)
    return (MPCPlanner(problem, MPCConfig()), MPCPlanner(problem, MPCConfig(),
                                                         first_step=condition), condition)


@pytest.fixture(scope="module")
def planners5d(crossing5d):
    return _planner_pair(crossing5d)


def _solve_inputs(scenario, condition, z):
    P = opponent_parameters(predict_opponent(scenario, z, 20))[0]
    return P, condition.parameters(z)[0]


def test_grid_rows_equal_the_grid_one_step_value(crossing5d, source5d):
    from learned_values.grid.casadi_value import OneStepGridQ

    rng = np.random.default_rng(3)
    n = 200
    phys = np.stack([rng.uniform(60, 99, n), rng.uniform(1.2, 10.3, n), rng.uniform(1, 20, n),
                     rng.uniform(0, 12, n)], axis=1)
    b0 = rng.uniform(0.05, 0.95, n)
    z = JointState(phys, np.stack([b0, 1 - b0], axis=1))
    # controls whose successor speed stays inside [0, 20] (the MPC's state bound)
    a = rng.uniform(np.maximum(-6.0, -phys[:, 2] / 0.1), np.minimum(4.0, (20 - phys[:, 2]) / 0.1))
    u = np.stack([a, rng.uniform(-2, 2, n)], axis=1)
    for variant in ("deception-game", "deception-game-avoid"):
        value = source5d.values.values[variant]
        rows = OneStepGridQ(value)
        theta = rows.parameters(value, z, 0.0)
        mine = np.array([np.min(np.asarray(rows.rows(phys[i, :3], u[i], theta[i], np.zeros(0))))
                         for i in range(n)])
        reference = value.q_value(z, u)
        assert np.all(np.isfinite(reference))
        np.testing.assert_allclose(mine, reference, atol=1e-9)


def test_constraint_is_active_and_satisfied_where_the_plain_mpc_violates_it(
        crossing5d, source5d, planners5d):
    plain, constrained, condition = planners5d
    z = JointState(STATE[None], BELIEF[None])
    P, theta = _solve_inputs(crossing5d, condition, z)
    nominal = plain.plan(STATE[:3], parameters=P)
    assert nominal.solved
    assert source5d.q_value(z, nominal.u0[None])[0] < condition.margin - 0.1
    result = constrained.plan(STATE[:3], parameters=P, constraint_parameters=theta)
    assert result.solved
    q = source5d.q_value(z, result.u0[None])[0]  # the shield's own one-step value
    record = result.value_constraint
    assert q >= condition.margin - 1e-5
    assert record.satisfied and record.slack <= 1e-6
    assert record.value == pytest.approx(q, abs=1e-9)
    assert q <= condition.margin + 1e-3  # active: the solver did not leave the boundary
    assert result.cost > nominal.cost  # the constraint changed the optimum


def test_warm_start_across_steps(crossing5d, planners5d):
    _, constrained, condition = planners5d
    scenario = crossing5d
    z = JointState(STATE[None], BELIEF[None])
    P, theta = _solve_inputs(scenario, condition, z)
    previous = constrained.plan(STATE[:3], parameters=P, constraint_parameters=theta)
    assert previous.solved
    rng = np.random.default_rng(0)
    solved = 0
    for _ in range(3):  # the closed loop: step with the plan's control, a sampled opponent
        u_o = rng.uniform(-1, 1, (1, 1))
        z, _ = scenario.game.step(z, previous.u0[None], u_o)
        P, theta = _solve_inputs(scenario, condition, z)
        warm = constrained.plan(z.physical[0, :3], parameters=P, constraint_parameters=theta,
                                warm_start=previous)
        cold = constrained.plan(z.physical[0, :3], parameters=P, constraint_parameters=theta)
        assert warm.value_constraint is not None
        if warm.solved and cold.solved:  # the same local solution from the shifted start
            solved += 1
            np.testing.assert_allclose(warm.u0, cold.u0, atol=1e-3)
            assert warm.value_constraint.satisfied == cold.value_constraint.satisfied
        previous = warm
    # measured: 2 of the 3 warm solves converge (one stops at the iteration limit, where the
    # cold solve converges: the kinks of the piecewise-linear grid value; docs/value_constraint.md)
    assert solved >= 2


def test_constraint_parameters_are_required_and_checked(planners5d):
    plain, constrained, condition = planners5d
    with pytest.raises(ValueError, match="constraint_parameters: expected 240"):
        constrained.plan(STATE[:3])
    with pytest.raises(ValueError, match="constraint_parameters: expected None"):
        plain.plan(STATE[:3], constraint_parameters=np.zeros(condition.parameter_dim))


def test_a_failed_solve_hands_the_step_to_the_shield(crossing5d):
    ego = make_ego("mpc-vc", crossing5d, config=MPCConfig(max_iterations=1))
    trials = np.arange(4)
    initial = crossing5d.sample_initial(1, trials, None)
    ego.reset(crossing5d, initial, trials, 1)
    decision = ego.act(initial, 0)
    plans = ego.nominal.last_plans()
    assert all(p.status is PlanStatus.MAX_ITERATIONS for p in plans)
    assert np.all(ego.last_decision.reason == int(Reason.PLANNER_ERROR))
    assert np.all(decision.intervened)
    fallback = ego.shield.fallback.control(initial)  # the value source's optimal control
    np.testing.assert_allclose(decision.control, fallback)


@pytest.mark.parametrize("name", ["crossing-5d", pytest.param("crossing-18d",
                                                              marks=pytest.mark.slow)])
def test_mpc_vc_is_registered_and_its_rows_record_the_shield(name):
    from dgshield.evaluation import compare

    scenario = games.scenario(name)
    rows, _ = compare(scenario, ["mpc-vc"], ["belief-adversary"], trials=5, seed=1,
                      progress=False)
    row = rows[0]
    assert row.ego == "mpc-vc" and row.trials == 5
    assert row.shield_record is not None
    assert row.shield_record["value_source"].startswith(f"{name}/")


# --- the linearised value constraint (crossing-18d's learned critic) ------------------------------

def _quadratic_value(centre, scale):
    """``Q(u) = 1 - |(u - centre) / scale|^2`` and its gradient: concave, so each tangent lies
    above it and a linearised solve leaves the true value below the margin (re-linearisation
    must close the gap)."""
    centre, scale = np.asarray(centre, float), np.asarray(scale, float)

    def value_and_gradient(context, u):
        d = (np.asarray(u) - centre) / scale
        return 1.0 - float(d @ d), -2.0 * d / scale

    return value_and_gradient


def test_linearised_constraint_reaches_the_exact_rows_solution(crossing5d, planners5d):
    """Against an independent answer: the same concave value written as exact NLP rows
    (``FirstStepConstraint``) gives the solution the sequential linearisation must reach."""
    import casadi as ca

    from planners import FirstStepConstraint, LinearisedValueConstraint

    plain, _, condition = planners5d
    z = JointState(STATE[None], BELIEF[None])
    P, _ = _solve_inputs(crossing5d, condition, z)
    nominal = plain.plan(STATE[:3], parameters=P)
    centre, scale, margin = nominal.u0 - np.array([3.0, 0.0]), np.array([3.0, 1.0]), 0.5
    value = _quadratic_value(centre, scale)
    assert value(None, nominal.u0)[0] < margin - 0.4  # the plain control violates it
    x0, u0 = ca.SX.sym("x0", 3), ca.SX.sym("u0", 2)
    theta, shared = ca.SX.sym("theta", 0), ca.SX.sym("shared", 0)
    d = (u0 - centre) / scale
    exact = FirstStepConstraint(rows=ca.Function("q", [x0, u0, theta, shared],
                                                 [1 - ca.dot(d, d)]), margin=margin)
    linearised = LinearisedValueConstraint(value_and_gradient=value, control_dim=2,
                                           context_dim=1, margin=margin, max_linearisations=8)
    problem = crossing_problem(crossing5d)
    reference = MPCPlanner(problem, MPCConfig(), first_step=exact).plan(
        STATE[:3], parameters=P, constraint_parameters=np.zeros(0))
    result = MPCPlanner(problem, MPCConfig(), first_step=linearised).plan(
        STATE[:3], parameters=P, constraint_parameters=np.zeros(1))
    assert reference.solved and result.solved
    record = result.value_constraint
    assert record.satisfied and record.value >= margin - 1e-4
    assert record.value == pytest.approx(value(None, result.u0)[0], abs=1e-12)
    assert 2 <= record.linearisations <= 8  # the first tangent over-estimates the value
    assert record.statuses == ("solved",) * record.linearisations
    # the trust region stops at a point that meets the margin near the exact optimum
    # (measured: u0 within 0.03, cost 146.04 against 146.01, 8 solves)
    np.testing.assert_allclose(result.u0, reference.u0, atol=0.05)
    assert result.cost == pytest.approx(reference.cost, rel=1e-3)
    assert json.loads(json.dumps(record.as_dict()))["linearisations"] == record.linearisations


def test_a_linear_value_needs_one_linearisation(crossing5d, planners5d):
    """A linear value is its own linearisation: one solve, the model value equals the true one."""
    from planners import LinearisedValueConstraint

    plain, _, condition = planners5d
    z = JointState(STATE[None], BELIEF[None])
    P, _ = _solve_inputs(crossing5d, condition, z)
    nominal = plain.plan(STATE[:3], parameters=P)
    slope = np.array([0.3, -0.1])
    margin = 0.5 + float(slope @ nominal.u0) + 0.2  # the plain control misses it by 0.2

    def value(context, u):
        return 0.5 + float(slope @ u), slope

    constraint = LinearisedValueConstraint(value_and_gradient=value, control_dim=2,
                                           context_dim=1, margin=margin)
    result = MPCPlanner(crossing_problem(crossing5d), MPCConfig(), first_step=constraint).plan(
        STATE[:3], parameters=P, constraint_parameters=np.zeros(1))
    record = result.value_constraint
    assert result.solved and record.linearisations == 1 and record.satisfied
    assert record.model_value == pytest.approx(record.value, abs=1e-9)
    assert record.value == pytest.approx(margin, abs=1e-4)  # active


@pytest.mark.parametrize("failure", ["nan", "raise"])
def test_a_failing_value_is_a_solver_error_with_its_status(crossing5d, failure):
    from planners import LinearisedValueConstraint, PlanSource

    def value(context, u):
        if failure == "raise":
            raise RuntimeError("broken network")
        return float("nan"), np.zeros(2)

    constraint = LinearisedValueConstraint(value_and_gradient=value, control_dim=2,
                                           context_dim=1, margin=0.0)
    result = MPCPlanner(crossing_problem(crossing5d), MPCConfig(), first_step=constraint).plan(
        STATE[:3], constraint_parameters=np.zeros(1))
    assert result.status is PlanStatus.SOLVER_ERROR and not result.solved
    assert result.source is PlanSource.STOPPING
    assert result.value_constraint.statuses == ("solver_error",)
    assert not result.value_constraint.satisfied


@pytest.mark.parametrize(("field", "value", "match"), [
    ("control_dim", 0, "control_dim: expected an integer >= 1"),
    ("max_linearisations", 0, "max_linearisations: expected an integer >= 1"),
    ("margin", float("nan"), "margin: expected a finite number"),
    ("penalty", 0.0, "penalty: expected > 0"),
])
def test_linearised_constraint_validation(field, value, match):
    from planners import LinearisedValueConstraint

    args = dict(value_and_gradient=lambda c, u: (0.0, np.zeros(2)), control_dim=2,
                context_dim=1, margin=0.0)
    args[field] = value
    with pytest.raises(ValueError, match=match):
        LinearisedValueConstraint(**args)


# crossing-18d states (seed-1 starts driven by the plain MPC against a standing human; found for
# the bundled checkpoint of 2026-12-22, shield margin 1.001): at FEASIBLE the plain MPC's first
# control has the learned Q = 0.923 below the margin and a grid search over the control box finds
# Q up to 1.112; at INFEASIBLE the best Q over the box is 0.451 (a 61 x 61 grid search)
FEASIBLE = (np.array([81.84186464961725, 4.623747262308111, 14.978374052586409,
                      -0.04114251733641572, -0.06521704176485191, 80.97307021809068,
                      1.2217845544900596]),
            np.array([0.9697755198939944, 0.030224480106005685, 0.15527940663827866,
                      0.15527940663827866, 0.12233762868366796, 0.12233762868366796,
                      0.12233762868366796, 0.09017121213427372, 0.09017121213427372,
                      0.07104293820194564, 0.07104293820194564]))
INFEASIBLE = (np.array([78.99208023700635, 4.3439878431593995, 15.012043181153492,
                        0.14751073588681995, 0.05965436360416349, 87.55553356660948,
                        2.035939176102063]),
              np.array([0.9697755198939944, 0.030224480106005685, 0.14632811793239456,
                        0.14632811793239456, 0.14632811793239456, 0.11603069666754298,
                        0.11603069666754298, 0.0903473275992055, 0.0903473275992055,
                        0.07661782202805624, 0.07164177564126298]))


@pytest.fixture(scope="module")
def crossing18d():
    return games.scenario("crossing-18d")


@pytest.fixture(scope="module")
def learned18d(crossing18d):
    return make_value_source("deception-game", crossing18d).value_function


@pytest.fixture(scope="module")
def planners18d(crossing18d):
    return _planner_pair(crossing18d)


def _grid_best(learned, z, scenario, n=61):
    lo, hi = scenario.dynamics.ego.control_lower, scenario.dynamics.ego.control_upper
    a, w = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    grid = np.stack([a.ravel(), w.ravel()], axis=1)
    many = JointState(np.repeat(z.physical, len(grid), 0), np.repeat(z.belief, len(grid), 0))
    return float(np.max(learned.q_value(many, grid)))


def test_network_value_and_gradient_are_the_learned_q_and_its_tangent(crossing18d, learned18d,
                                                                       planners18d):
    """``Q`` equals ``LearnedGame.q_value`` (the shield's own critic) and ``dQ/du`` central
    differences of it; the NLP's row is ``c + g . (u - ubar)`` with those numbers."""
    _, constrained, condition = planners18d
    rng = np.random.default_rng(0)
    z = crossing18d.sample_initial(2, np.arange(30), None)
    z = JointState(np.vstack([z.physical, FEASIBLE[0], INFEASIBLE[0]]),
                   np.vstack([z.belief, FEASIBLE[1], INFEASIBLE[1]]))
    lo, hi = crossing18d.dynamics.ego.control_lower, crossing18d.dynamics.ego.control_upper
    u = rng.uniform(lo + 0.1, hi - 0.1, (len(z.physical), 2))
    contexts = condition.parameters(z)
    h, worst = 3e-3, 0.0  # small enough to stay off most ReLU kinks, large against float32
    rows = condition.rows_for(5)
    for i in range(len(u)):
        zi = z[i:i + 1]
        q, g = condition.evaluate(contexts[i], u[i])
        assert q == pytest.approx(learned18d.q_value(zi, u[i][None])[0], abs=1e-5)
        fd = np.array([(learned18d.q_value(zi, (u[i] + h * e)[None])[0]
                        - learned18d.q_value(zi, (u[i] - h * e)[None])[0]) / (2 * h)
                       for e in np.eye(2)])
        worst = max(worst, float(np.max(np.abs(fd - g)) / max(np.max(np.abs(g)), 1e-3)))
        step = np.array([0.3, -0.2])
        row = float(rows(np.zeros(5), u[i] + step, condition.theta(q, g, u[i]), np.zeros(0)))
        assert row == pytest.approx(q + g @ step, abs=1e-12)
        assert constrained.first_step_value(z.physical[i, :5], u[i], contexts[i]) == q
    # ReLU networks are piecewise linear: a central difference over a kink misses by a share
    assert worst < 0.05


def test_learned_constraint_is_met_where_the_plain_mpc_violates_it(crossing18d, learned18d,
                                                                   planners18d):
    plain, constrained, condition = planners18d
    z = JointState(FEASIBLE[0][None], FEASIBLE[1][None])
    P = opponent_parameters(predict_opponent(crossing18d, z, 20))[0]
    nominal = plain.plan(FEASIBLE[0][:5], parameters=P)
    assert nominal.solved
    assert learned18d.q_value(z, nominal.u0[None])[0] < condition.margin - 0.04
    result = constrained.plan(FEASIBLE[0][:5], parameters=P,
                              constraint_parameters=condition.parameters(z)[0])
    assert result.solved
    record = result.value_constraint
    q = learned18d.q_value(z, result.u0[None])[0]  # the shield's critic, not the linearisation
    assert q >= condition.margin - 1e-4 and record.satisfied
    assert record.value == pytest.approx(q, abs=1e-5)
    assert record.slack <= 1e-6 and record.linearisations >= 2
    assert record.statuses == ("solved",) * record.linearisations
    assert result.cost > nominal.cost


def test_learned_constraint_reports_slack_where_no_control_meets_it(crossing18d, learned18d,
                                                                    planners18d):
    _, constrained, condition = planners18d
    z = JointState(INFEASIBLE[0][None], INFEASIBLE[1][None])
    best = _grid_best(learned18d, z, crossing18d)
    assert best < condition.margin - 0.4
    P = opponent_parameters(predict_opponent(crossing18d, z, 20))[0]
    result = constrained.plan(INFEASIBLE[0][:5], parameters=P,
                              constraint_parameters=condition.parameters(z)[0])
    record = result.value_constraint
    assert result.solved and not record.satisfied and record.slack > 0.4
    q = learned18d.q_value(z, result.u0[None])[0]
    assert record.value == pytest.approx(q, abs=1e-5)
    assert q >= best - 0.02  # close to the best value any control in the box reaches


def test_a_failed_learned_solve_hands_the_step_to_the_shield(crossing18d):
    ego = make_ego("mpc-vc", crossing18d, config=MPCConfig(max_iterations=1))
    trials = np.arange(3)
    initial = crossing18d.sample_initial(1, trials, None)
    ego.reset(crossing18d, initial, trials, 1)
    decision = ego.act(initial, 0)
    for plan in ego.nominal.last_plans():
        assert plan.status is PlanStatus.MAX_ITERATIONS
        assert plan.value_constraint.statuses == ("max_iterations",)
        assert plan.value_constraint.linearisations == 1
    assert np.all(ego.last_decision.reason == int(Reason.PLANNER_ERROR))
    assert np.all(decision.intervened) and np.all(np.isfinite(decision.control))
    stats = ego.nominal.statistics()
    assert stats["value_constraint"]["linearisations"] == {"1": 3}


# --- the horizon value constraint (V >= margin along the horizon, belief frozen) ------------------

# a seed-1 Table 1 start (reach-avoid branch) where the plain mpc-vc plan's states have the
# frozen-belief value (opponent at the MAP prediction) 1.369 at least over stages 2..10
# (found by a search; docs/value_constraint.md)
HSTATE = np.array([51.48359109621298, 2.107235020648356, 12.916517567060026, 13.699061232385514])
HBELIEF = np.array([0.8838756150904105, 0.11612438490958954])
HSTAGES = tuple(range(2, 11))


def _frozen_values(value, X, P, belief):
    """``GridValue.value_of`` (the shield's grid reading) at the plan's states with the
    opponent at the prediction and the belief frozen: the independent reference."""
    physical = np.column_stack([X[:, 0], X[:, 1], X[:, 2], P[:, 1]])
    return value.value_of(physical, np.repeat(belief[None], len(X), 0))


@pytest.fixture(scope="module")
def horizon_case(crossing5d, source5d, planners5d):
    _, constrained, condition = planners5d
    z = JointState(HSTATE[None], HBELIEF[None])
    assert not source5d.values.outside("deception-game", z)[0]  # the reach-avoid branch
    P, theta = _solve_inputs(crossing5d, condition, z)
    plain = constrained.plan(HSTATE[:3], parameters=P, constraint_parameters=theta)
    assert plain.solved
    value = source5d.values.values["deception-game"]
    return z, P, theta, plain, value


def _horizon_planner(scenario, condition, margin, stages=HSTAGES, config=None):
    from dgshield.plugins.value_constrained import HorizonCondition

    horizon = HorizonCondition(stages=stages, margin=margin, margin_offset=0.0)(scenario)
    planner = MPCPlanner(crossing_problem(scenario), config or MPCConfig(),
                         first_step=condition, horizon_value=horizon)
    return planner, horizon


def test_horizon_rows_equal_the_grid_value(crossing5d, source5d):
    """Inside each stage's window the rows' minimum is ``GridValue.value_of`` (both the
    reach-avoid and the avoid-only variant)."""
    from learned_values.grid.casadi_value import HorizonGridValue

    rng = np.random.default_rng(4)
    n = 60
    guess = np.stack([rng.uniform(50, 99, n), rng.uniform(1.5, 10.0, n), rng.uniform(2, 18, n)],
                     axis=1)
    yh = rng.uniform(-2, 16, n)
    b0 = rng.uniform(0.05, 0.95)
    belief = np.array([b0, 1 - b0])
    for variant in ("deception-game", "deception-game-avoid"):
        value = source5d.values.values[variant]
        rows = HorizonGridValue(value)
        theta = rows.stage_parameters(value, belief, yh, np.ones(n), guess)
        ny, nv, nx = rows.window
        axes = (theta[:, ny + nv:ny + nv + nx], theta[:, :ny], theta[:, ny:ny + nv])
        for k, axis in enumerate(axes):  # the guess lies inside its window ...
            assert np.all((axis[:, 0] <= guess[:, k]) & (guess[:, k] <= axis[:, -1]))
        # ... and so do these states, drawn anywhere in each window
        x = np.stack([rng.uniform(a[:, 0], a[:, -1]) for a in axes], axis=1)
        mine = np.array([float(np.min(np.asarray(rows.rows(x[i], theta[i])))) for i in range(n)])
        physical = np.column_stack([x[:, 0], x[:, 1], x[:, 2], yh])
        reference = value.value_of(physical, np.repeat(belief[None], n, 0))
        assert np.all(np.isfinite(reference))
        np.testing.assert_allclose(mine, reference, atol=1e-9)


def test_horizon_constraint_binds_where_the_plan_would_violate_it(crossing5d, planners5d,
                                                                 horizon_case):
    _, _, condition = planners5d
    z, P, theta, plain, value = horizon_case
    before = _frozen_values(value, plain.X, P, HBELIEF)[list(HSTAGES)]
    margin = float(before.min()) + 0.15  # the plain plan misses it by 0.15
    planner, horizon = _horizon_planner(crossing5d, condition, margin)
    result = planner.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                          horizon_parameters=horizon.context(z)[0])
    assert result.solved
    record = result.value_constraint
    after = _frozen_values(value, result.X, P, HBELIEF)[list(HSTAGES)]
    assert np.all(after >= margin - 1e-4)  # by the grid's own reading, not the rows
    assert after.min() <= margin + 1e-3  # active
    assert record.horizon_stages == HSTAGES
    np.testing.assert_allclose(record.horizon_values, after, atol=1e-6)
    assert max(record.horizon_slacks) <= 1e-6
    assert record.statuses == ("solved",) and record.satisfied
    assert result.cost > plain.cost


def test_horizon_penalty_is_zero_where_the_rows_hold(crossing5d, planners5d, horizon_case):
    """With a margin the plain plan already meets, the horizon rows change nothing: the same
    plan, every slack zero, the cost without penalty."""
    _, _, condition = planners5d
    z, P, theta, plain, value = horizon_case
    before = _frozen_values(value, plain.X, P, HBELIEF)[list(HSTAGES)]
    planner, horizon = _horizon_planner(crossing5d, condition, float(before.min()) - 0.3)
    result = planner.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                          horizon_parameters=horizon.context(z)[0])
    assert result.solved
    assert max(result.value_constraint.horizon_slacks) <= 1e-7
    np.testing.assert_allclose(result.U, plain.U, atol=1e-4)
    assert result.cost == pytest.approx(plain.cost, rel=1e-4)  # both to the solver tolerance


def test_horizon_slack_is_the_shortfall_where_the_margin_cannot_be_met(crossing5d, planners5d,
                                                                      horizon_case):
    """A margin above what any plan reaches at stage 2 (the value rises at most so fast):
    the solve succeeds with slack = margin - value at the binding stage (exact L1)."""
    _, _, condition = planners5d
    z, P, theta, plain, value = horizon_case
    planner, horizon = _horizon_planner(crossing5d, condition, 5.0, stages=(2,))
    result = planner.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                          horizon_parameters=horizon.context(z)[0])
    assert result.solved
    record = result.value_constraint
    reached = _frozen_values(value, result.X, P, HBELIEF)[2]
    assert reached < 5.0 - 1.0
    assert record.horizon_slacks[0] == pytest.approx(5.0 - reached, abs=1e-5)


def test_a_failed_horizon_solve_records_its_statuses(crossing5d, planners5d, horizon_case):
    """``max_iterations=1`` with a warm start and ``retry_cold``: both solves' statuses in the
    record, the fallback plan's horizon values, no slacks."""
    _, _, condition = planners5d
    z, P, theta, plain, value = horizon_case
    good, horizon = _horizon_planner(crossing5d, condition, 0.3)
    ctx = horizon.context(z)[0]
    warm = good.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                     horizon_parameters=ctx)
    assert warm.solved
    failing, _ = _horizon_planner(crossing5d, condition, 0.3,
                                  config=MPCConfig(max_iterations=1, retry_cold=True))
    result = failing.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                          horizon_parameters=ctx, warm_start=warm)
    assert not result.solved
    record = result.value_constraint
    assert record.statuses == ("max_iterations", "max_iterations")
    assert np.all(np.isnan(record.horizon_slacks))
    np.testing.assert_allclose(record.horizon_values,
                               _frozen_values(value, result.X, P, HBELIEF)[list(HSTAGES)],
                               atol=1e-6)  # the fallback plan's states (inside the windows)


def test_horizon_warm_start_agrees_with_cold(crossing5d, planners5d, horizon_case):
    """The shifted layout (horizon slacks and rows) gives the cold solve's plan."""
    _, _, condition = planners5d
    z, P, theta, plain, value = horizon_case
    planner, horizon = _horizon_planner(crossing5d, condition, 1.0)
    previous = planner.plan(HSTATE[:3], parameters=P, constraint_parameters=theta,
                            horizon_parameters=horizon.context(z)[0])
    assert previous.solved
    z1, _ = crossing5d.game.step(z, previous.u0[None], np.zeros((1, 1)))
    P1, theta1 = _solve_inputs(crossing5d, condition, z1)
    ctx = horizon.context(z1)[0]
    warm = planner.plan(z1.physical[0, :3], parameters=P1, constraint_parameters=theta1,
                        horizon_parameters=ctx, warm_start=previous)
    cold = planner.plan(z1.physical[0, :3], parameters=P1, constraint_parameters=theta1,
                        horizon_parameters=ctx)
    assert warm.solved and cold.solved
    np.testing.assert_allclose(warm.u0, cold.u0, atol=1e-3)


def test_horizon_layout_indices_partition_the_variables():
    from planners.mpc import _Layout

    n, m, nc, big_n, stages = 3, 2, 1, 6, (1, 2, 4, 6)
    lay = _Layout(n, m, nc, big_n, first_rows=5, horizon_stages=stages, horizon_rows=4)
    used = np.concatenate([lay.x_index.ravel(), lay.u_index.ravel(), [lay.slack_index],
                           lay.horizon_slack_index])
    assert sorted(used.tolist()) == list(range(lay.size_w))
    # stage k's slack sits in stage k-1 (after u_{k-1}, before x_k)
    for i, k in enumerate(stages):
        assert lay.u_index[k - 1][-1] < lay.horizon_slack_index[i] < lay.x_index[k][0]
    assert lay.horizon_rows.size == 4 * len(stages)
    assert lay.size_g == big_n * n + 5 + 4 * len(stages) + big_n * nc
    # shifting: stage 1's slack takes stage 2's, stage 2's (no stage 3) keeps its own
    assert lay.shift_w[lay.horizon_slack_index[0]] == lay.horizon_slack_index[1]
    assert lay.shift_w[lay.horizon_slack_index[1]] == lay.horizon_slack_index[1]


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    (dict(stages=()), ValueError, "stages: expected increasing integers >= 1"),
    (dict(stages=(3, 2)), ValueError, "stages: expected increasing integers >= 1"),
    (dict(stages=(0, 1)), ValueError, "stages: expected increasing integers >= 1"),
    (dict(margin=float("nan")), ValueError, "margin: expected a finite number"),
    (dict(penalty=-1.0), ValueError, "penalty: expected > 0"),
    (dict(parameters=None), TypeError, "parameters: expected a callable"),
])
def test_horizon_constraint_validation(kwargs, error, match):
    import casadi as ca

    from planners import HorizonValueConstraint

    x, theta = ca.SX.sym("x", 3), ca.SX.sym("theta", 1)
    args = dict(rows=ca.Function("v", [x, theta], [x[0] + theta]), margin=0.0, stages=(1, 2),
                parameters=lambda c, X, P: np.zeros((2, 1)))
    args.update(kwargs)
    with pytest.raises(error, match=match):
        HorizonValueConstraint(**args)


def test_horizon_constraint_refusals(crossing5d, planners5d):
    from dgshield.plugins.value_constrained import HorizonCondition

    _, _, condition = planners5d
    horizon = HorizonCondition(stages=(2, 25))(crossing5d)
    with pytest.raises(ValueError, match=r"stages: expected stages in 1 \.\. 20"):
        MPCPlanner(crossing_problem(crossing5d), MPCConfig(), first_step=condition,
                   horizon_value=horizon)
    horizon = HorizonCondition(stages=(2,))(crossing5d)
    with pytest.raises(ValueError, match="horizon_value: expected a FirstStepConstraint"):
        MPCPlanner(crossing_problem(crossing5d), MPCConfig(), horizon_value=horizon)
    planner = MPCPlanner(crossing_problem(crossing5d), MPCConfig(), first_step=condition,
                         horizon_value=horizon)
    z = JointState(HSTATE[None], HBELIEF[None])
    with pytest.raises(ValueError, match="horizon_parameters: expected the horizon_value"):
        planner.plan(HSTATE[:3], constraint_parameters=condition.parameters(z)[0])
    with pytest.raises(ValueError, match="horizon_stages: expected scenario crossing-5d"):
        HorizonCondition()(games.scenario("crossing-18d"))

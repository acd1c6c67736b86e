"""The value-constrained MPC (``mpc-vc``, docs/value_constraint.md): the first control's game
value condition, its plan record, warm start, the hand-off of failed solves to the shield, and
the registered ego. References: the shield's own value source (``GridValueSource.q_value``,
``GridValue.q_value``), not the constraint's rows."""

from __future__ import annotations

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


@pytest.fixture(scope="module")
def planners5d(crossing5d):
    problem = crossing_problem(crossing5d)
    condition = ValueCondition()(crossing5d)
    return (MPCPlanner(problem, MPCConfig()), MPCPlanner(problem, MPCConfig(),
                                                         first_step=condition), condition)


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

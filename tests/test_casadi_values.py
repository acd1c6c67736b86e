"""Value sources as CasADi expressions: the crossing-5d grid value through casadi.interpolant
(against Grid.interpolate and GridValue.value) and the learned crossing-18d networks as CasADi
MLPs with parametric weights (against LearnedGame's numpy networks), with exact gradients
checked against central finite differences."""

from __future__ import annotations

import dataclasses
import math
import types

import casadi as ca
import numpy as np
import pytest

import games
from games import JointState
from learned_values.grid.casadi_value import grid_interpolant, grid_value_function, window_of
from learned_values.grid.crossing import CrossingGridConfig, build_game
from learned_values.grid.game import SolverSettings, solve
from learned_values.grid.lattice import Grid
from learned_values.grid.value import GridValue

SIGMA = math.sqrt(8.0 / math.log(4.0))
CONFIG = CrossingGridConfig(opponent_y=(1.6, 4.4), ego_y=(0.9, 5.1), speed_nodes=3,
                            ego_x_nodes=(84.0, 88.0, 90.0, 92.0, 96.0, 102.0))


@pytest.fixture(scope="module")
def tiny():
    """The small crossing-5d of tests/test_grid_value.py (five belief nodes, narrow road)."""
    sc = games.scenario("crossing-5d", sigma=SIGMA, belief_floor=1.0 / 17.0)
    return dataclasses.replace(sc, margins=dataclasses.replace(sc.margins, road_upper_y=5.0))


def solved(tiny, variant):
    game, info = build_game(tiny, variant, CONFIG)
    sol = solve(game, SolverSettings(tolerance=1e-4, max_iterations=600, dtype="float64"))
    return GridValue(scenario=tiny, variant=variant, grid=game.grid, values=sol.values,
                     config=CONFIG, info=info, report=sol.report.as_dict())


@pytest.fixture(scope="module")
def deception(tiny):
    return solved(tiny, "deception-game")


@pytest.fixture(scope="module")
def robust(tiny):
    return solved(tiny, "robust")


def inside_states(rng, n, value):
    """Joint states whose coordinates lie inside the lattice, p_x before its last node."""
    axes = dict(zip(value.grid.names, value.grid.axes, strict=True))
    px = rng.uniform(axes["ego_x"][0], axes["ego_x"][-2], n)
    py = rng.uniform(axes["ego_y"][0], axes["ego_y"][-1], n)
    v = rng.uniform(axes["speed"][0], axes["speed"][-1], n)
    yh = rng.uniform(axes["opponent_y"][0], axes["opponent_y"][-1], n)
    s = rng.uniform(axes["belief"][0], axes["belief"][-1], n)
    b = 1.0 / (1.0 + np.exp(-s))
    return np.column_stack([px, py, v, yh]), np.column_stack([b, 1.0 - b])


def call_map(f, n, *args):
    """``f`` on n columns; a 1-D argument (the parameter vector) is broadcast to every call."""
    return np.array(f.map(n)(*[np.asarray(a).T if np.ndim(a) == 2 else np.asarray(a)
                               for a in args]))


# --- the grid value --------------------------------------------------------------------------

def test_interpolant_equals_the_grid_interpolation_off_grid(deception, rng):
    grid = deception.grid
    lo = np.array([a[0] for a in grid.axes])
    hi = np.array([a[-1] for a in grid.axes])
    points = rng.uniform(lo, hi, (2000, grid.ndim))
    f = grid_interpolant(grid, deception.values)
    got = call_map(f, 2000, points).ravel()
    np.testing.assert_allclose(got, grid.interpolate(deception.values, points), rtol=0,
                               atol=1e-12)


def test_value_function_equals_the_grid_value(deception, robust, rng):
    for value in (deception, robust):  # robust: a one-node belief axis, dropped
        x, b = inside_states(rng, 500, value)
        got = call_map(grid_value_function(value), 500, x, b).ravel()
        want = value.value(JointState(x, b))
        assert np.all(np.isfinite(want))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_value_gradient_matches_central_differences(deception, rng):
    f = grid_value_function(deception)
    grad = ca.Function("grad", [f.mx_in(0), f.mx_in(1)],
                       [ca.jacobian(f(f.mx_in(0), f.mx_in(1)), f.mx_in(0))])
    x, b = inside_states(rng, 40, deception)
    h = 1e-6
    checked = 0
    for xi, bi in zip(x, b, strict=True):
        fd = np.zeros(4)
        for k in range(4):
            e = np.zeros(4)
            e[k] = h
            up = deception.value_of(xi + e, bi)
            down = deception.value_of(xi - e, bi)
            fd[k] = (up - down) / (2 * h)
        exact = np.array(grad(xi, bi)).ravel()
        np.testing.assert_allclose(exact, fd, rtol=1e-6, atol=1e-6)
        checked += np.any(exact != 0)
    assert checked > 10  # not a flat region: the gradients compared are mostly nonzero


def test_window_equals_the_whole_lattice_inside_it(deception, rng):
    grid = deception.grid
    lo = np.array([a[0] for a in grid.axes])
    hi = np.array([a[-1] for a in grid.axes])
    a = lo + 0.3 * (hi - lo)
    c = lo + 0.6 * (hi - lo)
    sub, sub_values = window_of(grid, deception.values, a, c)
    assert all(s <= n for s, n in zip(sub.shape, grid.shape, strict=True))
    assert sub.size < grid.size
    points = rng.uniform(a, c, (300, grid.ndim))
    got = call_map(grid_interpolant(sub, sub_values), 300, points).ravel()
    np.testing.assert_allclose(got, grid.interpolate(deception.values, points), atol=1e-12)


@pytest.mark.parametrize("call, match", [
    (lambda g, v: grid_interpolant(g, v, "cubic"), "method: expected one of"),
    (lambda g, v: grid_interpolant(g, v[:1]), "values: expected shape"),
    (lambda g, v: grid_interpolant(g, np.full(g.shape, np.nan)), "expected finite values"),
    (lambda g, v: grid_interpolant(Grid((np.array([1.0]),), ("a",)), np.zeros(1)),
     "expected an axis of two or more nodes"),
    (lambda g, v: window_of(g, v, np.ones(5), np.zeros(5)), "lower <= upper"),
])
def test_grid_validation(deception, call, match):
    with pytest.raises(ValueError, match=match):
        call(deception.grid, deception.values)


def test_value_function_refuses_other_scenarios(crossing18d):
    other = types.SimpleNamespace(scenario=crossing18d)  # a value of another scenario's margins
    with pytest.raises(ValueError, match="expected a crossing-5d value"):
        grid_value_function(other)


# --- the learned networks --------------------------------------------------------------------

@pytest.fixture(scope="module")
def learned():
    from learned_values.isaacs.policies import load

    return load("crossing-18d/deception-game")


@pytest.fixture(scope="module")
def networks(learned, crossing18d):
    from learned_values.isaacs.casadi_networks import CasadiNetworkGame

    return CasadiNetworkGame(learned.network_description(), crossing18d.hypotheses.belief_dim)


def random_18d(rng, scenario, n):
    z = scenario.sample_initial(7, np.arange(n))
    physical = z.physical + rng.normal(0.0, [3.0, 0.5, 1.0, 0.05, 0.05, 0.5, 1.0],
                                       z.physical.shape)
    physical[:, 2] = np.clip(physical[:, 2], 0.0, 20.0)
    physical[:, 4] = np.clip(physical[:, 4], -0.35, 0.35)
    belief = rng.dirichlet(np.ones(z.belief.shape[1]), n)
    lo, hi = scenario.dynamics.ego.control_lower, scenario.dynamics.ego.control_upper
    return JointState(physical, belief), rng.uniform(lo, hi, (n, lo.size))


def test_networks_equal_the_numpy_networks(learned, networks, crossing18d, rng):
    z, u = random_18d(rng, crossing18d, 64)
    p = networks.parameters
    q = call_map(networks.q, 64, z.physical, z.belief, u, p).ravel()
    np.testing.assert_allclose(q, learned.q_value(z, u), rtol=1e-5, atol=1e-5)
    v = call_map(networks.value, 64, z.physical, z.belief, p).ravel()
    np.testing.assert_allclose(v, learned.value(z), rtol=1e-5, atol=1e-5)
    ue = call_map(networks.ego_action, 64, z.physical, z.belief, p).T
    np.testing.assert_allclose(ue, learned.control(z), rtol=1e-5, atol=1e-5)
    uo = call_map(networks.opponent_action, 64, z.physical, z.belief, p).T
    np.testing.assert_allclose(uo, learned.action(z), rtol=1e-5, atol=1e-5)
    assert np.std(q) > 1e-2  # the states are not all alike


def test_network_gradient_is_exact(learned, networks, crossing18d, rng):
    q = networks.q
    x, b, u, p = (q.mx_in(k) for k in range(4))
    grad = ca.Function("dq", [x, b, u, p], [ca.jacobian(q(x, b, u, p), u),
                                            ca.jacobian(q(x, b, u, p), x)])
    z, controls = random_18d(rng, crossing18d, 20)
    h = 1e-6
    _, numpy_grad = learned.q_value_and_gradient(z, controls)
    for i in range(20):
        xi, bi, ui = z.physical[i], z.belief[i], controls[i]
        du, dx = (np.array(g).ravel() for g in grad(xi, bi, ui, networks.parameters))

        def f(xx, uu, bi=bi):
            return float(q(xx, bi, uu, networks.parameters))

        fd_u = [(f(xi, ui + h * e) - f(xi, ui - h * e)) / (2 * h) for e in np.eye(2)]
        fd_x = [(f(xi + h * e, ui) - f(xi - h * e, ui)) / (2 * h) for e in np.eye(7)]
        np.testing.assert_allclose(du, fd_u, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(dx, fd_x, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(du, numpy_grad[i], rtol=1e-3, atol=1e-4)  # float32 backprop


def test_a_checkpoint_swap_needs_no_rebuild(learned, networks, crossing18d, rng):
    """Both twins' output layers doubled: Q doubles, through the same function."""
    desc = learned.network_description()
    doubled = tuple([*twin[:-1], (2 * twin[-1][0], 2 * twin[-1][1])]
                    for twin in desc.critic_layers)
    other = dataclasses.replace(desc, critic_layers=doubled)
    p2 = networks.parameters_for(other)
    z, u = random_18d(rng, crossing18d, 16)
    q1 = call_map(networks.q, 16, z.physical, z.belief, u, networks.parameters)
    q2 = call_map(networks.q, 16, z.physical, z.belief, u, p2)
    np.testing.assert_allclose(q2, 2 * q1, rtol=1e-12, atol=1e-12)


def test_a_checkpoint_of_another_layout_is_refused(networks):
    from learned_values.isaacs.policies import load

    robust = load("crossing-18d/robust")  # observes the physical state only: 7 inputs
    with pytest.raises(ValueError, match="expected the layout"):
        networks.parameters_for(robust.network_description())

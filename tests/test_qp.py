"""The blend QP: the closed form against qpsolvers/OSQP and against brute force."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.qp import PersistentOSQPBlend, QPStatus, closed_form_blend, qpsolvers_blend

LO, HI = np.array([-6.0, -2.5]), np.array([4.0, 2.5])


def _brute_force(u_nom, a, b, w, n=401):
    g0, g1 = np.meshgrid(np.linspace(LO[0], HI[0], n), np.linspace(LO[1], HI[1], n))
    pts = np.stack([g0.ravel(), g1.ravel()], axis=1)
    feasible = pts @ a >= b
    if not feasible.any():
        return None
    cost = np.sum(w * (pts[feasible] - u_nom) ** 2, axis=1)
    return pts[feasible][np.argmin(cost)]


def test_closed_form_matches_osqp_on_random_instances():
    rng = np.random.default_rng(1)
    n = 200
    u_nom = rng.uniform(-8, 6, (n, 2))
    a = rng.normal(size=(n, 2))
    b = rng.normal(size=n) * 3
    w = np.array([1.0, 4.0])
    lo, hi = np.tile(LO, (n, 1)), np.tile(HI, (n, 1))
    fast = closed_form_blend(u_nom, lo, hi, a, b, w)
    ref = qpsolvers_blend(u_nom, lo, hi, a, b, w)
    assert np.array_equal(fast.status, ref.status)
    ok = fast.status == QPStatus.SOLVED
    assert ok.sum() > 100 and (~ok).sum() > 0  # both cases are exercised
    assert np.max(np.abs(fast.control[ok] - ref.control[ok])) < 1e-6


@settings(max_examples=40, deadline=None)
@given(st.floats(-8, 6), st.floats(-4, 4), st.floats(-1, 1), st.floats(-1, 1), st.floats(-3, 3),
       st.floats(0.2, 5))
def test_closed_form_is_the_brute_force_optimum(u0, u1, a0, a1, b, w1):
    a = np.array([a0, a1])
    if np.linalg.norm(a) < 1e-3:
        return
    w = np.array([1.0, w1])
    u_nom = np.array([u0, u1])
    res = closed_form_blend(u_nom[None], LO[None], HI[None], a[None], np.array([b]), w)
    best = _brute_force(u_nom, a, b, w)
    if best is None:  # the grid may miss a thin feasible sliver, so only check solved answers
        return
    assert res.status[0] == QPStatus.SOLVED
    u = res.control[0]
    assert np.all(u >= LO - 1e-9) and np.all(u <= HI + 1e-9) and u @ a >= b - 1e-9
    # no grid point that is feasible does better (up to the grid's resolution)
    assert np.sum(w * (u - u_nom) ** 2) <= np.sum(w * (best - u_nom) ** 2) + 1e-9


def test_infeasible_and_inactive_cases():
    lo, hi = LO[None], HI[None]
    # inactive: the box projection already satisfies the half-space
    res = closed_form_blend(np.array([[10.0, 0.0]]), lo, hi, np.array([[1.0, 0.0]]),
                            np.array([0.0]))
    assert res.status[0] == QPStatus.SOLVED and np.allclose(res.control[0], [4.0, 0.0])
    # infeasible: u_0 >= 5 cannot hold inside the box
    res = closed_form_blend(np.array([[0.0, 0.0]]), lo, hi, np.array([[1.0, 0.0]]),
                            np.array([5.0]))
    assert res.status[0] == QPStatus.INFEASIBLE and np.all(np.isnan(res.control[0]))
    # a one-dimensional control works as well
    res = closed_form_blend(np.array([[0.0]]), np.array([[-2.0]]), np.array([[2.0]]),
                            np.array([[1.0]]), np.array([1.5]))
    assert res.status[0] == QPStatus.SOLVED and np.allclose(res.control[0], [1.5])


def test_bad_weights_are_rejected():
    with pytest.raises(ValueError, match="weights: expected 2 positive"):
        closed_form_blend(np.zeros((1, 2)), LO[None], HI[None], np.ones((1, 2)), np.zeros(1),
                          np.array([1.0, -1.0]))


def test_persistent_osqp_matches_the_closed_form():
    rng = np.random.default_rng(2)
    n = 100
    u_nom, a = rng.uniform(-8, 6, (n, 2)), rng.normal(size=(n, 2))
    b, w = rng.normal(size=n) * 3, np.array([2.0, 0.5])
    lo, hi = np.tile(LO, (n, 1)), np.tile(HI, (n, 1))
    fast = closed_form_blend(u_nom, lo, hi, a, b, w)
    persistent = PersistentOSQPBlend(2, w).solve(u_nom, lo, hi, a, b)
    assert np.array_equal(fast.status, persistent.status)
    ok = fast.status == QPStatus.SOLVED
    assert np.max(np.abs(fast.control[ok] - persistent.control[ok])) < 1e-4

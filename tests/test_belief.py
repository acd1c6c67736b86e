"""Bayesian learning dynamics against posteriors computed by hand.

crossing-5d: one family (pedestrian, segway) with Gaussian likelihoods N(vy; 0, 10^2) and
N(vy; -4, 10^2). crossing-18d: the authors' likelihoods (facts 1.9), rebuilt here from
``scipy.stats.gennorm`` (alpha = 16, beta = 2): pedestrian 0.5 GN(vy; -1) + 0.5 GN(vy; +1),
segway GN(vy; -5), goal g: GN(vx - v_nom_x(g); 0) GN(vy - v_nom_y(g); 0).
In both, b' = floor + (1 - K floor) * (Bayes posterior), floor = 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.stats import gennorm

from games import BayesianUpdater, BeliefUpdater
from games.scenarios.crossing18d import GOALS

FLOOR = 1e-6


@pytest.fixture(scope="module")
def crossing5d():
    """The provisional crossing-5d these checks were written for (sigma 10, mixing floor 1e-6);
    the default crossing-5d now uses a clamped log-odds update (see its module docstring)."""
    import games

    return games.scenario("crossing-5d", sigma=10.0, belief_model="floored", belief_floor=1e-6)


def floored(post, k):
    return FLOOR + (1 - k * FLOOR) * np.asarray(post)


def gauss(u, mu, sigma):
    return math.exp(-((u - mu) ** 2) / (2 * sigma**2)) / (sigma * math.sqrt(2 * math.pi))


# --- crossing-5d ------------------------------------------------------------------------------

@pytest.mark.parametrize("b_ped, vy", [(0.5, -8.0), (0.5, 2.0), (0.3, -2.0), (0.9, -5.5),
                                       (0.2, 0.7)])
def test_two_hypothesis_posterior_by_hand(crossing5d, b_ped, vy):
    p_ped, p_seg = gauss(vy, 0.0, 10.0), gauss(vy, -4.0, 10.0)
    post = b_ped * p_ped / (b_ped * p_ped + (1 - b_ped) * p_seg)
    out = crossing5d.updater.update(np.array([b_ped, 1 - b_ped]), np.zeros(4), np.array([vy]))
    np.testing.assert_allclose(out, floored([post, 1 - post], 2), rtol=1e-12, atol=0)


def test_worked_number_and_documented_speed(crossing5d):
    """b = 0.5, vy = -8: ratio N(-8; 0) / N(-8; -4) = exp(-(64 - 16) / 200) = exp(-0.24), so
    b' = 1 / (1 + exp(0.24)) = 0.440286... The scenario documents that a full-speed segway moves
    b_pedestrian from 0.5 to 0.2 in about 6 steps: after n steps b = 1 / (1 + exp(0.24 n)), which
    crosses 0.2 between n = 5 (0.2315) and n = 6 (0.1915)."""
    up = crossing5d.updater
    b = np.array([0.5, 0.5])
    b = up.update(b, np.zeros(4), np.array([-8.0]))
    assert abs(b[0] - 0.4402857) < 1e-6
    for _ in range(4):
        b = up.update(b, np.zeros(4), np.array([-8.0]))
    assert b[0] > 0.2
    b = up.update(b, np.zeros(4), np.array([-8.0]))
    assert b[0] < 0.2


def test_vy_minus_two_is_ambiguous(crossing5d):
    """vy = -2 is equidistant from the means 0 and -4: the belief does not move."""
    b = np.array([0.37, 0.63])
    out = crossing5d.updater.update(b, np.zeros(4), np.array([-2.0]))
    np.testing.assert_allclose(out, floored(b, 2), rtol=1e-12)


# --- crossing-18d: the authors' mixture likelihood ---------------------------------------------

def authors_type_likelihood(vy):
    gn = gennorm(beta=2, scale=16)
    return (0.5 * gn.pdf(vy + 1) + 0.5 * gn.pdf(vy - 1), gn.pdf(vy + 5))


def v_nominal(human, goal):
    return np.clip(-0.4 * (np.asarray(human) - np.asarray(goal)), [-0.75, -8.0], [0.75, 2.0])


@pytest.mark.parametrize("u, human", [((0.0, -5.0), (80.0, 15.0)), ((0.5, 1.5), (85.0, 3.0)),
                                      ((-0.7, -8.0), (92.0, 21.0)), ((0.1, 0.0), (75.0, 10.0))])
def test_crossing18d_posterior_with_authors_likelihoods(crossing18d, u, human):
    rng = np.random.default_rng(7)
    b_type = np.array([0.35, 0.65])
    b_goal = rng.dirichlet(np.ones(9))
    x = np.array([30.0, 4.0, 12.0, 0.0, 0.0, *human])
    out = crossing18d.updater.update(np.concatenate([b_type, b_goal]), x, np.array(u))

    p_ped, p_seg = authors_type_likelihood(u[1])
    post_type = b_type * [p_ped, p_seg] / (b_type @ [p_ped, p_seg])
    gn = gennorm(beta=2, scale=16)
    lik_goal = np.array([np.prod(gn.pdf(np.asarray(u) - v_nominal(human, g))) for g in GOALS])
    post_goal = b_goal * lik_goal / (b_goal @ lik_goal)
    np.testing.assert_allclose(out[:2], floored(post_type, 2), rtol=1e-10)
    np.testing.assert_allclose(out[2:], floored(post_goal, 9), rtol=1e-10)


def test_authors_documented_type_speed(crossing18d):
    """Facts 1.9: with vy = -5 the pedestrian/segway likelihood ratio is 0.904 per step, so b_P
    goes from 0.5 to 0.2 in about 14 steps (ratio^13 > 0.25 > ratio^14)."""
    p_ped, p_seg = authors_type_likelihood(-5.0)
    assert abs(p_ped / p_seg - 0.904) < 5e-4
    up = crossing18d.updater
    b = crossing18d.hypotheses.uniform_belief()
    x = np.array([30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 15.0])
    history = []
    for _ in range(14):
        b = up.update(b, x, np.array([0.0, -5.0]))
        history.append(b[0])
    assert history[12] > 0.2 > history[13]


# --- floor, simplex, extremes -------------------------------------------------------------------

def test_floor_holds_and_mass_can_return(crossing5d):
    up = crossing5d.updater
    b = np.array([0.5, 0.5])
    for _ in range(500):
        b = up.update(b, np.zeros(4), np.array([-8.0]))
        assert b[0] >= FLOOR and b[1] >= FLOOR
    # fixed point of b = floor + (1 - 2 floor) r b / (r b + 1 - b), r = exp(-0.24): for small b,
    # b = floor / (1 - r)
    assert b[0] == pytest.approx(FLOOR / (1 - math.exp(-0.24)), rel=1e-4)
    # at vy = 2 the likelihood ratio is r = exp((36 - 4) / 200) = exp(0.16): the hand recurrence
    # b <- floor + (1 - 2 floor) r b / (r b + 1 - b) gives the number of steps back to 0.5
    hand, expected = b[0], 0
    while hand < 0.5:
        hand = FLOOR + (1 - 2 * FLOOR) * math.exp(0.16) * hand / (math.exp(0.16) * hand + 1 - hand)
        expected += 1
    steps = 0
    while b[0] < 0.5:
        b = up.update(b, np.zeros(4), np.array([2.0]))
        steps += 1
        assert steps < 200
    assert steps == expected and 60 < steps < 100


def test_without_floor_a_zero_stays_zero(crossing5d):
    up = BayesianUpdater(crossing5d.hypotheses, floor=0.0)
    b = up.update(np.array([0.0, 1.0]), np.zeros(4), np.array([2.0]))
    assert b.tolist() == [0.0, 1.0]


@given(b_type=st.floats(0.0, 1.0), goals=hnp.arrays(np.float64, 9, elements=st.floats(0.0, 1.0)),
       human=st.tuples(st.floats(60, 110), st.floats(-5, 30)),
       u=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)))
def test_belief_stays_on_the_simplex_above_the_floor(crossing18d, b_type, goals, human, u):
    goals = goals + 1e-3
    belief = np.concatenate([[b_type, 1 - b_type], goals / goals.sum()])
    x = np.array([30.0, 4.0, 12.0, 0.0, 0.0, *human])
    out = crossing18d.updater.update(belief, x, np.array(u))
    assert np.all(np.isfinite(out))
    assert np.all(out >= FLOOR * (1 - 1e-9))
    assert abs(out[:2].sum() - 1) < 1e-12 and abs(out[2:].sum() - 1) < 1e-12
    crossing18d.hypotheses.validate_belief(out, tol=1e-12)


@pytest.mark.parametrize("vy", [1e6, 1e100, 1e200, -1e200, 1e300])
def test_no_nan_on_huge_actions_5d(crossing5d, vy):
    out = crossing5d.updater.update(np.array([0.5, 0.5]), np.zeros(4), np.array([vy]))
    assert np.all(np.isfinite(out))
    # the hypothesis whose mean lies further in the action's direction wins
    # (pedestrian mean 0 > segway mean -4)
    winner = 0 if vy > 0 else 1
    assert out[winner] == pytest.approx(1 - FLOOR)


@pytest.mark.parametrize("u", [(1e200, -1e200), (-1e200, 1e200), (1e8, 1e8), (0.0, -1e250)])
def test_no_nan_on_huge_actions_18d(crossing18d, u):
    x = np.array([30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 10.0])
    out = crossing18d.updater.update(crossing18d.hypotheses.uniform_belief(), x, np.array(u))
    assert np.all(np.isfinite(out))
    crossing18d.hypotheses.validate_belief(out, tol=1e-12)


def test_no_nan_at_the_floor(crossing18d):
    b = np.concatenate([[FLOOR, 1 - FLOOR], [1 - 8 * FLOOR], np.full(8, FLOOR)])
    x = np.array([30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 10.0])
    for u in ([0.0, 2.0], [0.75, -8.0], [-0.75, 2.0]):
        out = crossing18d.updater.update(b, x, np.array(u))
        assert np.all(np.isfinite(out)) and np.all(out >= FLOOR * (1 - 1e-9))
        crossing18d.hypotheses.validate_belief(out, tol=1e-12)


def test_update_is_batched_over_leading_axes(crossing18d, rng):
    b = np.concatenate([rng.dirichlet([1, 1], (3, 4)), rng.dirichlet(np.ones(9), (3, 4))], -1)
    x = np.broadcast_to([30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 10.0], (3, 4, 7)).copy()
    x[..., 5:] += rng.uniform(-5, 5, (3, 4, 2))
    u = rng.uniform([-0.75, -8], [0.75, 2], (3, 4, 2))
    out = crossing18d.updater.update(b, x, u)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(out[i, j], crossing18d.updater.update(b[i, j], x[i, j],
                                                                             u[i, j]), rtol=1e-14)


def test_updater_satisfies_protocol_and_validates_floor(crossing18d):
    assert isinstance(crossing18d.updater, BeliefUpdater)
    with pytest.raises(ValueError, match=r"floor: expected 0 <= floor < 1/9"):
        BayesianUpdater(crossing18d.hypotheses, floor=0.2)

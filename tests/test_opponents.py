"""Opponent models: type boxes, the LQR gain against the Riccati equation, seeding, behaviour."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.linalg import solve_discrete_are

from games import JointState
from planners import NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman
from planners.opponents import type_boxes

# the documented type boxes of crossing-18d, written out here
TYPE_LO = {"pedestrian": (-0.75, -2.0), "segway": (-0.75, -8.0)}
TYPE_HI = {"pedestrian": (0.75, 2.0), "segway": (0.75, 0.0)}


def random_states18(rng, n):
    x = np.stack([rng.uniform(0, 100, n), rng.uniform(1, 8, n), rng.uniform(5, 15, n),
                  np.zeros(n), np.zeros(n), rng.uniform(60, 110, n), rng.uniform(-5, 30, n)], -1)
    b = np.concatenate([rng.dirichlet([1, 1], n), rng.dirichlet(np.ones(9), n)], -1)
    return JointState(x, b)


def reset(opponent, scenario, trials, seed):
    trials = np.asarray(trials)
    initial = scenario.sample_initial(seed, trials[:1])
    opponent.reset(scenario, initial, trials, seed)
    return opponent


# --- noisily rational human ------------------------------------------------------------------

def scalar_dlqr_gain(dt, q, r):
    """x' = x + dt u, cost q x^2 + r u^2: the DARE p = q + p - p^2 dt^2 / (r + dt^2 p) reduces to
    dt^2 p^2 - q dt^2 p - q r = 0; k = dt p / (r + dt^2 p)."""
    p = (q * dt**2 + math.sqrt(q**2 * dt**4 + 4 * dt**2 * q * r)) / (2 * dt**2)
    return dt * p / (r + dt**2 * p)


def test_lqr_gain_matches_riccati_by_hand_and_python_control(crossing18d):
    human = reset(NoisilyRationalHuman(), crossing18d, range(4), 0)
    k_hand = scalar_dlqr_gain(0.1, 1.0, 6.0)
    np.testing.assert_allclose(human.gain, k_hand * np.eye(2), rtol=1e-9, atol=1e-12)
    k_ctrl, _, _ = control.dlqr(np.eye(2), 0.1 * np.eye(2), np.eye(2), 6.0 * np.eye(2))
    np.testing.assert_allclose(human.gain, k_ctrl, rtol=1e-12)
    p = solve_discrete_are(np.eye(1), 0.1 * np.eye(1), np.eye(1), 6.0 * np.eye(1))
    assert k_hand == pytest.approx(float(0.1 * p[0, 0] / (6.0 + 0.01 * p[0, 0])), rel=1e-9)
    assert abs(k_hand - 0.4) < 0.01  # the authors' gain of about 0.4 1/s


def test_noise_free_human_walks_to_its_goal_with_the_lqr_gain(crossing18d, rng):
    human = reset(NoisilyRationalHuman(noise_half_width=(0.0, 0.0)), crossing18d, range(50), 3)
    z = random_states18(rng, 50)
    u = human.act(z, np.zeros((50, 2)), 0)
    k = scalar_dlqr_gain(0.1, 1.0, 6.0)
    names = ("pedestrian", "segway")
    goals = np.asarray(crossing18d.opponent_goals)[human.hidden_goal]
    for i in range(50):
        t = names[human.hidden_type[i]]
        expected = np.clip(-k * (z.physical[i, 5:] - goals[i]), TYPE_LO[t], TYPE_HI[t])
        np.testing.assert_allclose(u[i], expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("step", [0, 1, 17])
def test_human_actions_stay_in_the_hidden_types_box(crossing18d, rng, step):
    human = reset(NoisilyRationalHuman(), crossing18d, range(400), 9)
    z = random_states18(rng, 400)
    u = human.act(z, np.zeros((400, 2)), step)
    names = ("pedestrian", "segway")
    lo = np.array([TYPE_LO[names[t]] for t in human.hidden_type])
    hi = np.array([TYPE_HI[names[t]] for t in human.hidden_type])
    assert np.all(u >= lo) and np.all(u <= hi)
    assert np.all(np.isfinite(u))
    # noise is bounded by the authors' half-widths (0.1, 0.5) around the noise-free action
    calm = reset(NoisilyRationalHuman(noise_half_width=(0.0, 0.0)), crossing18d, range(400), 9)
    assert np.all(np.abs(u - calm.act(z, np.zeros((400, 2)), step)) <= [0.1 + 1e-12, 0.5 + 1e-12])


def test_crossing5d_human_stays_in_its_types_interval(crossing5d, rng):
    human = reset(NoisilyRationalHuman(), crossing5d, range(300), 2)
    x = np.stack([np.full(300, 50.0), np.full(300, 3.0), np.full(300, 12.0),
                  rng.uniform(-5, 20, 300)], -1)
    u = human.act(JointState(x, np.full((300, 2), 0.5)), np.zeros((300, 2)), 4)[:, 0]
    seg = human.hidden_type == 1
    assert np.all(u[seg] >= -8) and np.all(u[seg] <= 0)
    assert np.all(u[~seg] >= -2) and np.all(u[~seg] <= 2)


def test_hidden_type_and_goal_depend_only_on_seed_and_trial(crossing18d):
    many = reset(NoisilyRationalHuman(), crossing18d, np.arange(20), 4)
    alone = reset(NoisilyRationalHuman(), crossing18d, np.array([7]), 4)
    assert alone.hidden_type[0] == many.hidden_type[7]
    assert alone.hidden_goal[0] == many.hidden_goal[7]
    subset = np.array([19, 3, 7, 11, 0, 16, 5, 12, 8, 2, 14, 9])
    shuffled = reset(NoisilyRationalHuman(), crossing18d, subset, 4)
    np.testing.assert_array_equal(shuffled.hidden_type, many.hidden_type[subset])
    np.testing.assert_array_equal(shuffled.hidden_goal, many.hidden_goal[subset])
    other = reset(NoisilyRationalHuman(), crossing18d, np.arange(20), 5)
    assert (other.hidden_goal != many.hidden_goal).any()


def test_hidden_types_and_goals_are_roughly_uniform(crossing18d):
    human = reset(NoisilyRationalHuman(), crossing18d, np.arange(3000), 0)
    # binomial counts: 5 standard deviations
    assert abs(np.sum(human.hidden_type == 0) - 1500) < 5 * math.sqrt(3000 * 0.25)
    counts = np.bincount(human.hidden_goal, minlength=9)
    assert np.all(np.abs(counts - 3000 / 9) < 5 * math.sqrt(3000 * (1 / 9) * (8 / 9)))


def test_human_noise_depends_only_on_seed_trial_and_step(crossing18d, rng):
    z = random_states18(rng, 10)
    many = reset(NoisilyRationalHuman(), crossing18d, np.arange(10), 1)
    alone = reset(NoisilyRationalHuman(), crossing18d, np.array([6]), 1)
    np.testing.assert_allclose(alone.act(z[6:7], None, 3)[0], many.act(z, None, 3)[6], rtol=1e-12)
    assert not np.allclose(many.act(z, None, 3), many.act(z, None, 4))


def test_human_bad_configuration_raises(crossing18d):
    with pytest.raises(ValueError, match="expected positive LQR weights"):
        NoisilyRationalHuman(control_cost=0.0)
    with pytest.raises(ValueError, match=r"noise_half_width: expected 2 values"):
        reset(NoisilyRationalHuman(noise_half_width=(0.1,)), crossing18d, range(2), 0)
    with pytest.raises(RuntimeError, match="called before reset"):
        NoisilyRationalHuman().act(random_states18(np.random.default_rng(0), 1), None, 0)


def test_type_boxes_reads_the_scenario(crossing18d):
    names, lo, hi = type_boxes(crossing18d)
    assert names == ("pedestrian", "segway")
    np.testing.assert_array_equal(lo, [TYPE_LO["pedestrian"], TYPE_LO["segway"]])
    np.testing.assert_array_equal(hi, [TYPE_HI["pedestrian"], TYPE_HI["segway"]])


# --- random within the inferred bound ---------------------------------------------------------

@given(seed=st.integers(0, 2**31 - 1), step=st.integers(0, 1000),
       bp=hnp.arrays(np.float64, 8, elements=st.floats(0, 1)),
       yh=hnp.arrays(np.float64, 8, elements=st.floats(-5, 30)))
def test_random_in_bound_actions_are_in_the_inferred_bound(crossing18d, seed, step, bp, yh):
    rng = np.random.default_rng(seed)
    z = random_states18(rng, 8)
    z.physical[:, 6] = yh
    z.belief[:, 0], z.belief[:, 1] = bp, 1 - bp
    opp = reset(RandomInBound(), crossing18d, np.arange(8), seed)
    u = opp.act(z, np.zeros((8, 2)), step)
    bound = crossing18d.hypotheses.inferred_bound(z.physical, z.belief)
    assert bound.contains(u).all()
    assert opp.projected


def test_random_in_bound_in_closed_loop(crossing5d):
    """Wrap the opponent and check its every action in a simulation against the live bound."""
    from games.simulate import simulate
    from planners import LaneKeeper

    class Checked(RandomInBound):
        def act(self, z, ego_control, step):
            u = super().act(z, ego_control, step)
            assert crossing5d.hypotheses.inferred_bound(z.physical, z.belief).contains(u).all()
            self.steps = getattr(self, "steps", 0) + 1
            return u

    opp = Checked()
    res = simulate(crossing5d, LaneKeeper(), opp, seed=0, trials=range(20))
    assert opp.steps == res.physical.shape[1] - 1 > 0


# --- scripted deceptive human ----------------------------------------------------------------

class SegwayTypical:
    """The segway-typical human: always vy = -5, projected like the deceptive one."""

    projected = True

    def reset(self, scenario, initial, trials, seed):
        pass

    def act(self, z, ego_control, step):
        u = np.zeros(z.physical.shape[:-1] + (2,))
        u[..., 1] = -5.0
        return u


def steps_both_types_plausible(scenario, opponent, steps=40):
    z = scenario.sample_initial(0, [0], "notebook")  # ego (24, 4), human (82.5, 19)
    opponent.reset(scenario, z, np.array([0]), 0)
    count = 0
    for t in range(steps):
        u_e = np.zeros((1, 2))
        z, _ = scenario.game.step(z, u_e, opponent.act(z, u_e, t), project=True)
        count += int(min(z.belief[0, 0], z.belief[0, 1]) >= 0.2)
    assert scenario.margins.failure(z.physical)[0] >= 0  # no collision in the window
    return count


def test_deceptive_human_keeps_both_types_plausible_longer(crossing18d):
    deceptive = steps_both_types_plausible(crossing18d, ScriptedDeceptiveHuman())
    typical = steps_both_types_plausible(crossing18d, SegwayTypical())
    assert typical <= 15  # facts 1.9: b_P from 0.5 to 0.2 in about 14 steps at vy = -5
    assert deceptive == 40
    assert deceptive > typical


def test_deceptive_human_alternates_type_typical_actions(crossing18d):
    opp = ScriptedDeceptiveHuman()
    x = np.array([[30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 15.0]] * 2 +
                 [[30.0, 20.0, 12.0, 0.0, 0.0, 85.0, 15.0]] * 2)
    b = np.array([[0.7, 0.3] + [1 / 9] * 9, [0.3, 0.7] + [1 / 9] * 9] * 2)
    z = JointState(x, b)
    opp.reset(crossing18d, z, np.arange(4), 0)
    u = opp.act(z, np.zeros((4, 2)), 0)
    # leaning pedestrian -> the segway-typical -5 (always downward); leaning segway -> the
    # pedestrian-typical 1 m/s toward the ego's lateral position (down when the ego is below)
    np.testing.assert_array_equal(u[:, 1], [-5.0, -1.0, -5.0, 1.0])
    np.testing.assert_array_equal(u[:, 0], 0.0)
    assert opp.projected


def test_deceptive_human_needs_pedestrian_and_segway(crossing5d):
    opp = ScriptedDeceptiveHuman()
    opp.reset(crossing5d, crossing5d.sample_initial(0, [0]), np.array([0]), 0)  # 5d works
    from games import scenario

    sc = scenario("crossing-5d")
    fam = sc.hypotheses.families[0]
    renamed = type(fam)("type", tuple(type(h)(f"x{i}", h.control_set)
                                      for i, h in enumerate(fam.hypotheses)),
                        fam.threshold, fam.sigma, fam.observed_axes)
    from dataclasses import replace

    space = replace(sc.hypotheses, families=(renamed,))
    bad = replace(sc, game=replace(sc.game, space=space))
    with pytest.raises(ValueError, match="expected types pedestrian and segway"):
        opp.reset(bad, crossing5d.sample_initial(0, [0]), np.array([0]), 0)

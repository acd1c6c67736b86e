"""The joint dynamics F(z, u_e, u_o) of paper eq. (4): projection, physical step, one update."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from games import BayesianUpdater, JointDynamics, JointState


@dataclass
class SpyUpdater:
    """A belief updater that records every call and delegates to the Bayesian updater."""

    inner: BayesianUpdater
    calls: list = field(default_factory=list)

    @property
    def space(self):
        return self.inner.space

    def update(self, belief, state, opponent_action):
        self.calls.append((belief.copy(), state.copy(), opponent_action.copy()))
        return self.inner.update(belief, state, opponent_action)


def spy_game(scenario):
    spy = SpyUpdater(scenario.updater)
    return JointDynamics(scenario.dynamics, scenario.hypotheses, spy), spy


def segway_one_goal_state():
    """Only segway and goal g8 plausible, human at (85, 5): bound [0.55, 0.75] x [-1, 0]
    (worked out in test_hypotheses)."""
    goals = np.full(9, 0.01)
    goals[7] = 1 - 0.08
    x = np.array([30.0, 4.0, 12.0, 0.05, 0.02, 85.0, 5.0])
    return JointState(x, np.concatenate([[0.1, 0.9], goals]))


def test_projected_step_is_projection_then_physics_then_one_update(crossing18d):
    game, spy = spy_game(crossing18d)
    z = segway_one_goal_state()
    u_e, u_o = np.array([1.0, -0.5]), np.array([0.0, -8.0])
    z_next, applied = game.step(z, u_e, u_o, project=True)
    np.testing.assert_allclose(applied, [0.55, -1.0], atol=1e-12)
    assert len(spy.calls) == 1
    b_seen, x_seen, u_seen = spy.calls[0]
    np.testing.assert_array_equal(b_seen, z.belief)
    np.testing.assert_array_equal(x_seen, z.physical)  # the pre-step state
    np.testing.assert_array_equal(u_seen, applied)      # the projected action
    np.testing.assert_array_equal(z_next.physical,
                                  crossing18d.dynamics.step(z.physical, u_e, applied))
    np.testing.assert_array_equal(z_next.belief,
                                  crossing18d.updater.update(z.belief, z.physical, applied))
    np.testing.assert_allclose(z_next.physical[5:], [85.055, 4.9], atol=1e-12)


def test_projection_can_map_outside_the_physical_box_into_the_bound(crossing18d):
    game, spy = spy_game(crossing18d)
    _, applied = game.step(segway_one_goal_state(), [0.0, 0.0], [5.0, 5.0], project=True)
    np.testing.assert_allclose(applied, [0.75, 0.0], atol=1e-12)
    assert len(spy.calls) == 1


def test_unprojected_step_leaves_an_in_box_action_unchanged(crossing18d):
    game, spy = spy_game(crossing18d)
    z = segway_one_goal_state()
    u_o = np.array([-0.3, 1.7])  # inside the physical box, outside the inferred bound
    assert not crossing18d.hypotheses.inferred_bound(z.physical, z.belief).contains(u_o)
    z_next, applied = game.step(z, [0.0, 0.0], u_o, project=False)
    np.testing.assert_array_equal(applied, u_o)
    np.testing.assert_array_equal(spy.calls[0][2], u_o)
    assert len(spy.calls) == 1
    np.testing.assert_allclose(z_next.physical[5:], [84.97, 5.17], atol=1e-12)


def test_unprojected_action_outside_the_physical_box_raises(crossing18d):
    game, spy = spy_game(crossing18d)
    with pytest.raises(ValueError, match="opponent_control: expected values inside"):
        game.step(segway_one_goal_state(), [0.0, 0.0], [0.0, 2.5], project=False)
    assert spy.calls == []


def test_one_update_per_step_also_when_bounds_split_the_step(crossing18d):
    """The authors' code updated the belief once per RK4 sub-step (2-3 times when v or delta hit a
    bound). Here a step that hits both bounds still calls the updater once."""
    game, spy = spy_game(crossing18d)
    z = JointState(np.array([30.0, 4.0, 19.95, 0.0, 0.34, 85.0, 5.0]),
                   crossing18d.hypotheses.uniform_belief())
    game.step(z, [4.0, 2.5], [0.0, -1.0])
    assert len(spy.calls) == 1


def test_batched_step_equals_loop(crossing5d, rng):
    game = crossing5d.game
    x = np.stack([rng.uniform(40, 55, 6), rng.uniform(1, 5, 6), rng.uniform(5, 15, 6),
                  rng.uniform(2, 16, 6)], -1)
    p = rng.uniform(0, 1, 6)
    z = JointState(x, np.stack([p, 1 - p], -1))
    u_e = rng.uniform([-6, -2], [4, 2], (6, 2))
    u_o = rng.uniform(-8, 2, (6, 1))
    z_next, applied = game.step(z, u_e, u_o)
    for k in range(6):
        zk, ak = game.step(z[k], u_e[k], u_o[k])
        np.testing.assert_array_equal(zk.physical, z_next.physical[k])
        np.testing.assert_array_equal(zk.belief, z_next.belief[k])
        np.testing.assert_array_equal(ak, applied[k])


def test_joint_state_indexing_and_copy():
    z = JointState(np.arange(14.0).reshape(2, 7), np.ones((2, 11)) / 2)
    assert z.batch_shape == (2,)
    np.testing.assert_array_equal(z[1].physical, np.arange(7.0, 14.0))
    c = z.copy()
    c.physical[0, 0] = 99.0
    assert z.physical[0, 0] == 0.0


GOOD_X = [30.0, 4.0, 12.0, 0.0, 0.0, 85.0, 5.0]
GOOD_B = [0.5, 0.5] + [1 / 9] * 9


@pytest.mark.parametrize("physical, belief, u_e, u_o, match", [
    ([30.0, 4.0, np.nan, 0, 0, 85, 5], GOOD_B, [0, 0], [0, 0], "state.physical: expected finite"),
    (GOOD_X[:6], GOOD_B, [0, 0], [0, 0], r"state.physical: expected shape \(\.\.\., 7\)"),
    (GOOD_X, GOOD_B[:10], [0, 0], [0, 0], r"state.belief: expected shape \(\.\.\., 11\)"),
    (GOOD_X, [0.5, np.nan] + [1 / 9] * 9, [0, 0], [0, 0], "state.belief: expected finite"),
    (GOOD_X, [0.7, 0.5] + [1 / 9] * 9, [0, 0], [0, 0], "'type' marginal to sum to 1"),
    (GOOD_X, [0.5, 0.5] + [0.2] * 9, [0, 0], [0, 0], "'goal' marginal to sum to 1"),
    (GOOD_X, [1.2, -0.2] + [1 / 9] * 9, [0, 0], [0, 0], "non-negative probabilities"),
    ([GOOD_X] * 3, [GOOD_B] * 2, [0, 0], [0, 0], "expected equal batch shapes"),
    (GOOD_X, GOOD_B, [np.nan, 0], [0, 0], "ego_control: expected finite"),
    (GOOD_X, GOOD_B, [0, 0, 0], [0, 0], r"ego_control: expected shape \(\.\.\., 2\)"),
    (GOOD_X, GOOD_B, [9.0, 0], [0, 0], "ego_control: expected values inside"),
    (GOOD_X, GOOD_B, [0, 0], [np.inf, 0], "opponent_control: expected finite"),
    (GOOD_X, GOOD_B, [0, 0], [0], r"opponent_control: expected shape \(\.\.\., 2\)"),
])
def test_bad_input_raises_a_clear_error(crossing18d, physical, belief, u_e, u_o, match):
    game, spy = spy_game(crossing18d)
    z = JointState(np.asarray(physical, float), np.asarray(belief, float))
    with pytest.raises(ValueError, match=match):
        game.step(z, u_e, u_o)
    assert spy.calls == []


def test_control_batch_that_does_not_broadcast_raises(crossing18d):
    z = JointState(np.tile(GOOD_X, (3, 1)), np.tile(GOOD_B, (3, 1)))
    with pytest.raises(ValueError, match=r"ego_control: expected a batch shape that broadcasts "
                                         r"to the state's \(3,\), got \(2,\)"):
        crossing18d.game.step(z, np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"opponent_control: expected a batch shape"):
        crossing18d.game.step(z, np.zeros(2), np.zeros((4, 2)))

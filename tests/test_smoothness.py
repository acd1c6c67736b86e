"""Smoothness metrics (games.smoothness): hand-computed jerk and sign changes of scripted egos,
online (simulator, no recording) == offline (recorded controls), and the evaluation row."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from games import JointState
from games.simulate import Outcome, concatenate_results, simulate
from games.smoothness import SIGN_TOLERANCE, channels_of, smoothness_of


@dataclass
class ScriptedEgo:
    """Applies ``script[t]`` at step t to every trial."""

    script: list

    def reset(self, scenario, initial, trials, seed):
        self.n = len(trials)

    def act(self, z, step):
        return np.tile(np.asarray(self.script[step], float), (self.n, 1))


@dataclass
class StillOpponent:
    dim: int
    projected: bool = False

    def reset(self, scenario, initial, trials, seed):
        self.n = len(trials)

    def act(self, z, ego_control, step):
        return np.zeros((self.n, self.dim))


# (a, w) per step: jerks (1-0)/0.1 = 10, 0, -20, 30 -> MSJ (100 + 0 + 400 + 900) / 4 = 350;
# lateral rates (w_k - w_{k-1}) / 0.1 = 5, 0, -10, 5 -> signs +, 0, -, + -> 2 changes
SCRIPT_5D = [(0.0, 0.0), (1.0, 0.5), (1.0, 0.5), (-1.0, -0.5), (2.0, 0.0)]


def run_5d(crossing5d, record):
    """A: 5 steps (time-out). B: x 98.5 at 10 m/s reaches x >= 100 at step 2 (99.5, then
    99.5 + 1.0 + 0.5 * 1 * 0.01), so its controls are (0, 0), (1, 0.5): MSJ 10^2 = 100, one
    lateral rate (5), no change. C: x 99.5 ends after one step: MSJ NaN, no change."""
    sc = crossing5d.with_time_limit(0.5)
    assert sc.dt == pytest.approx(0.1)
    x = np.array([[50.0, 3.0, 0.0, 15.0], [98.5, 3.0, 10.0, 15.0], [99.5, 3.0, 10.0, 15.0]])
    z0 = JointState(x, np.tile([0.5, 0.5], (3, 1)))
    return simulate(sc, ScriptedEgo(SCRIPT_5D), StillOpponent(1), seed=0, initial=z0,
                    record=record)


def test_hand_computed_point_mass(crossing5d):
    res = run_5d(crossing5d, record=False)
    assert res.outcome.tolist() == [Outcome.TIMEOUT, Outcome.COMPLETED, Outcome.COMPLETED]
    assert res.active_steps.tolist() == [5, 2, 1]
    assert res.physical is None  # nothing recorded, the metrics are kept anyway
    np.testing.assert_allclose(res.mean_squared_jerk[:2], [350.0, 100.0], rtol=1e-12)
    assert math.isnan(res.mean_squared_jerk[2])
    assert res.steering_sign_changes.tolist() == [2, 0, 0]


def test_hand_computed_bicycle(crossing18d):
    """omega is the steering rate itself: +0.1, -0.1, (|5e-4| <= tolerance: zero), -0.2, +0.3
    -> changes at steps 1 and 4 = 2; accelerations 0, 2, 2, 0, -1 -> jerks 20, 0, -20, -10 ->
    MSJ (400 + 0 + 400 + 100) / 4 = 225."""
    assert 5e-4 <= SIGN_TOLERANCE
    sc = crossing18d.with_time_limit(0.5)
    script = [(0.0, 0.1), (2.0, -0.1), (2.0, 5e-4), (0.0, -0.2), (-1.0, 0.3)]
    x = np.array([[60.0, 3.0, 5.0, 0.0, 0.0, 90.0, 20.0]])
    z0 = JointState(x, crossing18d.hypotheses.uniform_belief()[None])
    res = simulate(sc, ScriptedEgo(script), StillOpponent(2), seed=0, initial=z0, record=False)
    assert res.active_steps.tolist() == [5]
    np.testing.assert_allclose(res.mean_squared_jerk, [225.0], rtol=1e-12)
    assert res.steering_sign_changes.tolist() == [2]


def test_offline_equals_online_and_concatenation(crossing5d):
    online = run_5d(crossing5d, record=True)
    offline = smoothness_of(online.ego_controls, online.active_steps, ("a", "w"), online.dt)
    np.testing.assert_array_equal(offline[0], online.mean_squared_jerk)
    np.testing.assert_array_equal(offline[1], online.steering_sign_changes)
    joined = concatenate_results([online, online])
    assert joined.steering_sign_changes.tolist() == [2, 0, 0, 2, 0, 0]
    np.testing.assert_array_equal(joined.mean_squared_jerk[3:], online.mean_squared_jerk)


def test_row_averages_over_trials(crossing5d):
    from dgshield.evaluation import summarize

    res = run_5d(crossing5d, record=False)
    row = summarize(res, scenario="crossing-5d", ego="scripted", opponent="still", seed=0,
                    distribution="demo")
    assert row.mean_squared_jerk == pytest.approx((350.0 + 100.0) / 2)  # C (NaN) left out
    assert row.steering_sign_changes == pytest.approx(2 / 3)
    assert row.as_dict()["mean_squared_jerk"] == pytest.approx(225.0)


@pytest.mark.parametrize("names, expected", [
    (("a", "omega"), (0, 1, True)), (("a", "w"), (0, 1, False)), (("w", "a"), (1, 0, False)),
    (("a", "delta"), (0, 1, False)), (("vx", "vy"), None), (("a",), None)])
def test_channels(names, expected):
    assert channels_of(names) == expected


def test_bad_input():
    with pytest.raises(ValueError, match="expected controls"):
        smoothness_of(np.zeros((2, 3)), np.zeros(2), ("a", "w"), 0.1)
    with pytest.raises(ValueError, match="dt: expected > 0"):
        smoothness_of(np.zeros((1, 2, 2)), np.ones(1), ("a", "w"), 0.0)

"""The batched simulator: batch == loop, determinism, outcomes on hand-made runs, checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from games import JointState
from games.simulate import (
    ControlDecision,
    EgoPolicy,
    Opponent,
    Outcome,
    concatenate_results,
    simulate,
)
from planners import LaneKeeper, NoisilyRationalHuman, RandomInBound


@dataclass
class ConstantEgo:
    control: tuple
    intervene: bool | None = None

    def reset(self, scenario, initial, trials, seed):
        self.n = len(trials)

    def act(self, z, step):
        u = np.tile(np.asarray(self.control, float), (self.n, 1))
        if self.intervene is None:
            return u
        return ControlDecision(u, np.full(self.n, self.intervene))


@dataclass
class ConstantOpponent:
    control: tuple
    projected: bool = False

    def reset(self, scenario, initial, trials, seed):
        self.n = len(trials)

    def act(self, z, ego_control, step):
        return np.tile(np.asarray(self.control, float), (self.n, 1))


def five_d_starts(rows, b_ped=0.5):
    x = np.array(rows, float)
    return JointState(x, np.tile([b_ped, 1 - b_ped], (len(rows), 1)))


# --- hand-made outcomes -------------------------------------------------------------------------

def test_collision_completion_and_timeout_on_crossing5d(crossing5d):
    """Constant speed 10 m/s (1 m per step), human standing at (90, y_h):
    A from x = 80.5 on the human's line: distance 9.5 - k < 3 first at k = 7 -> FAILED at 7;
    B from x = 96.5: x >= 100 first at k = 4 -> COMPLETED, time 0.4 s;
    C standing still: TIMEOUT after the 2 s limit (20 steps)."""
    sc = crossing5d.with_time_limit(2.0)
    z0 = five_d_starts([[80.5, 5.0, 10.0, 5.0], [96.5, 3.0, 10.0, 15.0], [50.0, 3.0, 0.0, 8.0]])
    res = simulate(sc, ConstantEgo((0.0, 0.0)), ConstantOpponent((0.0,)), seed=0, initial=z0)
    assert res.outcome.tolist() == [Outcome.FAILED, Outcome.COMPLETED, Outcome.TIMEOUT]
    assert res.end_step.tolist() == [7, 4, 20]
    assert res.active_steps.tolist() == [7, 4, 20]
    np.testing.assert_allclose(res.completion_time_s[1], 4 * sc.dt, rtol=0, atol=1e-12)
    assert np.isnan(res.completion_time_s[[0, 2]]).all()
    assert res.failed.tolist() == [True, False, False]
    assert res.completed.tolist() == [False, True, False]
    assert res.timed_out.tolist() == [False, False, True]
    np.testing.assert_allclose(res.min_failure_margin[0], 2.5 - 3.0, atol=1e-12)
    # trajectories: the ended trials are frozen from their end step on
    assert res.physical.shape == (3, 21, 4) and res.ego_controls.shape == (3, 20, 2)
    np.testing.assert_allclose(res.physical[0, 7, 0], 87.5, atol=1e-12)
    assert np.all(res.physical[0, 7:] == res.physical[0, 7])
    assert np.all(res.belief[0, 7:] == res.belief[0, 7])
    assert np.all(res.physical[1, 4:] == res.physical[1, 4])
    np.testing.assert_allclose(res.physical[2, :, 0], 50.0)


def test_forced_collision_and_completion_on_crossing18d(crossing18d):
    x = np.array([[80.5, 5.0, 10.0, 0.0, 0.0, 90.0, 5.0],
                  [116.5, 4.0, 10.0, 0.0, 0.0, 90.0, 20.0]])
    z0 = JointState(x, np.tile(crossing18d.hypotheses.uniform_belief(), (2, 1)))
    res = simulate(crossing18d, ConstantEgo((0.0, 0.0)), ConstantOpponent((0.0, 0.0)), seed=0,
                   initial=z0)
    assert res.outcome.tolist() == [Outcome.FAILED, Outcome.COMPLETED]
    assert res.end_step.tolist() == [7, 4]
    np.testing.assert_allclose(res.completion_time_s[1], 0.4, atol=1e-12)
    # all trials ended at step 7: the loop stops there
    assert res.physical.shape[1] == 8


def test_interventions_are_counted_while_active(crossing5d):
    sc = crossing5d.with_time_limit(1.0)
    z0 = five_d_starts([[96.5, 3.0, 10.0, 15.0], [50.0, 3.0, 0.0, 8.0]])
    res = simulate(sc, ConstantEgo((0.0, 0.0), intervene=True), ConstantOpponent((0.0,)),
                   seed=0, initial=z0)
    assert res.intervention_steps.tolist() == [4, 10]
    assert res.intervened[0].tolist() == [True] * 4 + [False] * 6


@dataclass
class CodedEgo:
    """Stands still; from step ``first`` on its decisions carry the code ``10 + step``."""

    first: int = 0

    def reset(self, scenario, initial, trials, seed):
        self.n = len(trials)

    def act(self, z, step):
        u = np.zeros((self.n, 2))
        code = None if step < self.first else np.full(self.n, 10 + step)
        return ControlDecision(u, np.full(self.n, step % 2 == 1), None, code)


def test_decision_codes_are_recorded_per_step_with_minus_one_outside(crossing5d):
    """Trial A completes at step 4 (from x = 96.5 at 10 m/s), B runs the 1 s (10 steps)."""
    sc = crossing5d.with_time_limit(1.0)
    z0 = five_d_starts([[96.5, 3.0, 10.0, 15.0], [50.0, 3.0, 0.0, 8.0]])
    res = simulate(sc, CodedEgo(first=2), ConstantOpponent((0.0,)), seed=0, initial=z0)
    assert res.intervention_code.dtype == np.int16
    assert res.intervention_code.shape == res.intervened.shape == (2, 10)
    assert res.intervention_code[0].tolist() == [-1, -1, 12, 13] + [-1] * 6
    assert res.intervention_code[1].tolist() == [-1, -1] + [10 + t for t in range(2, 10)]
    quiet = simulate(sc, CodedEgo(first=99), ConstantOpponent((0.0,)), seed=0, initial=z0)
    assert quiet.intervention_code is None
    off = simulate(sc, CodedEgo(), ConstantOpponent((0.0,)), seed=0, initial=z0, record=False)
    assert off.intervention_code is None
    joined = concatenate_results([res, quiet])
    assert joined.intervention_code.shape == (4, 10)
    assert np.all(joined.intervention_code[2:] == -1)
    np.testing.assert_array_equal(joined.intervention_code[:2], res.intervention_code)


def test_projected_opponent_actions_are_recorded_after_projection(crossing5d):
    z0 = five_d_starts([[50.0, 3.0, 10.0, 15.0]], b_ped=0.1)  # only the segway is plausible
    sc = crossing5d.with_time_limit(0.3)
    res = simulate(sc, ConstantEgo((0.0, 0.0)), ConstantOpponent((2.0,), projected=True), seed=0,
                   initial=z0)
    assert res.opponent_controls[0, 0, 0] == 0.0  # vy = 2 projected onto the segway's [-8, 0]
    res = simulate(sc, ConstantEgo((0.0, 0.0)), ConstantOpponent((2.0,), projected=False), seed=0,
                   initial=z0)
    assert res.opponent_controls[0, 0, 0] == 2.0
    np.testing.assert_allclose(res.physical[0, 1, 3], 15.2, atol=1e-12)


# --- batch == loop, determinism --------------------------------------------------------------

def _run(scenario, opponent, trials, seed=0):
    return simulate(scenario, LaneKeeper(), opponent, seed=seed, trials=trials)


def _assert_same_trials(big, small, idx):
    np.testing.assert_array_equal(big.outcome[idx], small.outcome)
    np.testing.assert_array_equal(big.end_step[idx], small.end_step)
    np.testing.assert_array_equal(big.trials[idx], small.trials)
    np.testing.assert_allclose(big.completion_time_s[idx], small.completion_time_s)
    t = min(big.physical.shape[1], small.physical.shape[1])
    np.testing.assert_allclose(big.physical[idx, :t], small.physical[:, :t], rtol=0, atol=1e-12)
    np.testing.assert_allclose(big.belief[idx, :t], small.belief[:, :t], rtol=0, atol=1e-12)


@pytest.mark.parametrize("opponent", [NoisilyRationalHuman, RandomInBound],
                         ids=["noisily-rational", "random"])
@pytest.mark.parametrize("name", ["crossing-18d", "crossing-5d"])
def test_trials_alone_equal_trials_in_a_larger_batch(name, opponent, crossing18d, crossing5d):
    sc = crossing18d if name == "crossing-18d" else crossing5d
    sc = sc.with_time_limit(4.0)
    big = _run(sc, opponent(), range(10))
    pair = _run(sc, opponent(), [3, 5])
    _assert_same_trials(big, pair, [3, 5])
    for k in (3, 5):
        _assert_same_trials(big, _run(sc, opponent(), [k]), [k])


def test_same_seed_same_result_different_seed_differs(crossing18d):
    sc = crossing18d.with_time_limit(3.0)
    a = _run(sc, NoisilyRationalHuman(), range(6), seed=11)
    b = _run(sc, NoisilyRationalHuman(), range(6), seed=11)
    np.testing.assert_array_equal(a.physical, b.physical)
    np.testing.assert_array_equal(a.belief, b.belief)
    np.testing.assert_array_equal(a.outcome, b.outcome)
    c = _run(sc, NoisilyRationalHuman(), range(6), seed=12)
    assert not np.allclose(a.physical[:, 0], c.physical[:, 0])  # different starts
    t = min(a.physical.shape[1], c.physical.shape[1])
    assert not np.allclose(a.physical[:, :t], c.physical[:, :t])


def test_on_step_and_record_false(crossing5d):
    sc = crossing5d.with_time_limit(0.5)
    seen = []
    res = simulate(sc, LaneKeeper(), RandomInBound(), seed=0, trials=range(3), record=False,
                   on_step=seen.append)
    assert seen == [0, 1, 2, 3, 4]
    assert res.physical is None and res.num_trials == 3


def test_policies_satisfy_protocols():
    assert isinstance(LaneKeeper(), EgoPolicy)
    assert isinstance(NoisilyRationalHuman(), Opponent)
    assert isinstance(RandomInBound(), Opponent)


# --- checks ------------------------------------------------------------------------------------

@pytest.mark.parametrize("ego, opponent, match", [
    (ConstantEgo((np.nan, 0.0)), ConstantOpponent((0.0,)), "ego policy: returned a non-finite"),
    (ConstantEgo((5.0, 0.0)), ConstantOpponent((0.0,)), "ego policy: returned an action outside"),
    (ConstantEgo((0.0,)), ConstantOpponent((0.0,)), r"ego policy: expected an action of shape"),
    (ConstantEgo((0.0, 0.0)), ConstantOpponent((np.inf,)), "opponent: returned a non-finite"),
    (ConstantEgo((0.0, 0.0)), ConstantOpponent((2.5,)), "opponent: returned an action outside"),
    (ConstantEgo((0.0, 0.0)), ConstantOpponent((2.5,), projected=True),
     "opponent: returned an action outside"),
])
def test_bad_policy_output_raises_runtime_error(crossing5d, ego, opponent, match):
    z0 = five_d_starts([[50.0, 3.0, 10.0, 8.0], [45.0, 3.0, 10.0, 8.0]])
    with pytest.raises(RuntimeError, match=match):
        simulate(crossing5d, ego, opponent, seed=0, initial=z0)


def test_unsafe_initial_state_raises(crossing5d):
    z0 = five_d_starts([[50.0, 3.0, 10.0, 8.0], [50.0, 0.5, 10.0, 8.0]])  # off the road
    with pytest.raises(ValueError, match=r"initial: expected safe starts \(failure margin >= 0\)"):
        simulate(crossing5d, LaneKeeper(), RandomInBound(), seed=0, initial=z0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(), "expected trials or initial states, got neither"),
    (dict(initial=five_d_starts([[50.0, 3.0, 10.0, 8.0]]), trials=[0, 1]),
     "trials: expected 1 indices, got 2"),
    (dict(initial=JointState(np.array([50.0, 3.0, 10.0, 8.0]), np.array([0.5, 0.5]))),
     r"initial: expected a batch \(N, n\)"),
    (dict(initial=JointState(np.array([[50.0, 3.0, 10.0, 8.0]]), np.array([[0.7, 0.7]]))),
     "marginal to sum to 1"),
])
def test_bad_simulate_arguments(crossing5d, kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate(crossing5d, LaneKeeper(), RandomInBound(), seed=0, **kwargs)

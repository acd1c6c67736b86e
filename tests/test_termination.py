"""games.termination: the one rule for when a trial ends (known answers)."""

import numpy as np

import games
from games.joint import JointState
from games.termination import freeze, step_outcome


class Margins:
    """g = x_0 and l = x_1: the margins are the state itself."""

    def failure(self, x):
        return x[..., 0]

    def target(self, x):
        return x[..., 1]


def test_failure_wins_over_completion_and_nan_is_a_failure():
    x = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [np.nan, 1.0], [0.0, 0.0]])
    ends = step_outcome(Margins(), x)
    assert ends.failed.tolist() == [True, False, False, True, False]
    assert ends.completed.tolist() == [False, True, False, False, True]  # l = 0 completes
    assert ends.ended.tolist() == [True, True, False, True, True]


def test_rows_that_ended_before_do_not_end_again():
    x = np.array([[-1.0, 1.0], [1.0, 1.0]])
    ends = step_outcome(Margins(), x, alive=np.array([False, False]))
    assert not ends.failed.any() and not ends.completed.any()
    assert np.array_equal(ends.failure_margin, [-1.0, 1.0])


def test_freeze_holds_the_rows_that_ended():
    z = JointState(np.zeros((3, 2)), np.full((3, 2), 0.5))
    z_next = JointState(np.ones((3, 2)), np.array([[1.0, 0.0]] * 3))
    freeze(z_next, z, np.array([True, False, True]))
    assert z_next.physical.tolist() == [[1, 1], [0, 0], [1, 1]]
    assert z_next.belief[1].tolist() == [0.5, 0.5] and z_next.belief[0].tolist() == [1.0, 0.0]


def test_the_simulator_ends_trials_by_this_rule():
    sc = games.scenario("crossing-5d")
    from planners import LaneKeeper, NoisilyRationalHuman

    res = games.simulate.simulate(sc, LaneKeeper(), NoisilyRationalHuman(), seed=0,
                                  trials=range(20), record=True)
    Outcome = games.simulate.Outcome
    ended = np.isin(res.outcome, [int(Outcome.FAILED), int(Outcome.COMPLETED)])
    assert ended.any()
    for k in np.flatnonzero(ended):
        step = int(res.end_step[k])
        before = step_outcome(sc.margins, res.physical[k, 1:step])  # still running then
        assert not before.ended.any()
        last = step_outcome(sc.margins, res.physical[k, step][None])
        assert last.ended[0] and bool(last.failed[0]) == (res.outcome[k] == int(Outcome.FAILED))


def test_violations_are_counted_for_unmodelled_opponents_only():
    """A projected opponent never leaves the inferred bound; the same adversary unprojected does,
    and the simulator's count equals a recount from the recorded trajectory."""
    from games.violation import bound_violation
    from planners import LaneKeeper, ScriptedDeceptiveHuman

    sc = games.scenario("crossing-18d")
    modelled = games.simulate.simulate(sc, LaneKeeper(), ScriptedDeceptiveHuman(), seed=0,
                                       trials=range(30), record=True)
    assert modelled.violation_steps.sum() == 0 and (modelled.first_violation_step == -1).all()
    for k in range(30):  # independently: the applied (projected) actions lie in the bound
        steps = int(modelled.active_steps[k])
        assert not bound_violation(sc.hypotheses, modelled.physical[k, :steps],
                                   modelled.belief[k, :steps],
                                   modelled.opponent_controls[k, :steps]).any()

    class Switcher:
        """Walks like a pedestrian until the belief rules segways out, then runs at a segway's
        speed: outside the inferred bound, unprojected (an unmodelled opponent)."""

        projected = False

        def reset(self, scenario, initial, trials, seed):
            pass

        def act(self, z, u_e, step):
            centres = sc.hypotheses.families[0].centres(z.physical)  # (N, 2 types, 2)
            return centres[:, 0 if step < 20 else 1]

    free = games.simulate.simulate(sc, LaneKeeper(), Switcher(), seed=0, trials=range(30),
                                   record=True)
    assert free.violation_steps.sum() > 0
    for k in range(30):
        steps = int(free.active_steps[k])
        v = bound_violation(sc.hypotheses, free.physical[k, :steps], free.belief[k, :steps],
                            free.opponent_controls[k, :steps])
        assert int(v.sum()) == int(free.violation_steps[k])
        assert int(free.first_violation_step[k]) == (int(np.argmax(v)) if v.any() else -1)

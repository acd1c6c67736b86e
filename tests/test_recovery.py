"""The violation monitor and the recovery to a robust shield (``shield.recovery``), and the
per-family violation scores of ``games.violation`` (against the inferred bound itself)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import games
from games.hypotheses import BoxSet, HypothesisSpace, make_family
from games.violation import family_scores, family_violations
from shield.recovery import RecoveringPolicy, RecoveringShield, RecoveryConfig, ViolationTracker


def _space(threshold=0.2):
    """One family of three 1-D boxes on [-3, 3]: [-3, -1], [-1.5, 1.5], [1, 3]."""
    fam = make_family("type", [("left", BoxSet((-3.0,), (-1.0,))),
                               ("mid", BoxSet((-1.5,), (1.5,))),
                               ("right", BoxSet((1.0,), (3.0,)))], threshold, 1.0, (0,))
    return HypothesisSpace((fam,), (-3.0,), (3.0,))


@given(st.lists(st.floats(0.001, 1.0), min_size=3, max_size=3), st.floats(-3.0, 3.0),
       st.floats(0.0, 1.0))
def test_family_score_inverts_the_inferred_bound(weights, action, eps):
    """Inside the bound at threshold eps exactly when the family's score is >= eps (checked
    against ``inferred_bound(..., thresholds=[eps])`` wherever that bound is not relaxed)."""
    space = _space()
    belief = np.array(weights) / np.sum(weights)
    x, u = np.zeros((1, 1)), np.array([[action]])
    score = family_scores(space, x, belief[None], u)[0, 0]
    bound = space.inferred_bound(x, belief[None], thresholds=[eps])
    if bound.level[0] == 1:  # some hypothesis is plausible: the bound is the family's union
        inside = bool(bound.contains(u, 1e-6)[0])
        assert inside == (score >= eps - 1e-9)


def test_family_violations_name_the_family_that_broke(crossing18d):
    """On crossing-18d's families, random beliefs and actions: out of the (unrelaxed) joint
    bound exactly when some family's plausible sets miss the action."""
    space = crossing18d.hypotheses
    assert len(space.families) >= 1
    rng = np.random.default_rng(0)
    x = crossing18d.sample_initial(0, np.arange(50), None).physical
    b = np.concatenate([rng.dirichlet(np.full(f.size, 0.3), size=50) for f in space.families],
                       axis=1)
    u = rng.uniform(space.full_lower, space.full_upper, size=(50, space.control_dim))
    per_family = family_violations(space, x, b, u)
    joint = games.violation.bound_violation(space, x, b, u)
    # the joint bound is the product of the families' unions: out of it iff some family broke
    bound = space.inferred_bound(x, b)
    unrelaxed = bound.level == len(space.families)
    assert np.array_equal(joint[unrelaxed], per_family[unrelaxed].any(axis=1))
    assert joint[unrelaxed].any() and not joint[unrelaxed].all()  # not vacuous


def _tracker(hold=3, clear=2):
    return ViolationTracker(_space(), RecoveryConfig(hold_steps=hold, clear_steps=clear))


def test_tracker_enters_on_a_violation_and_leaves_after_hold_and_clear_steps():
    t = _tracker(hold=3, clear=2)
    t.reset(1)
    x, b = np.zeros((1, 1)), np.array([[0.0, 1.0, 0.0]])  # only "mid" plausible: [-1.5, 1.5]
    inside, outside = np.array([[0.0]]), np.array([[2.5]])
    seq = [inside, outside, inside, outside, inside, inside, inside, inside]
    states = []
    for u in seq:
        t.update(x, b, u)
        states.append(bool(t.recovering[0]))
    # enters at the first violation; the second restarts the clean count, not the hold; leaves
    # after >= 3 steps held and 2 clean ones
    assert states == [False, True, True, True, True, False, False, False]
    assert int(t.violations[0]) == 2
    sticky = ViolationTracker(_space(), RecoveryConfig(hold_steps=None))
    sticky.reset(1)
    for u in seq:
        sticky.update(x, b, u)
    assert bool(sticky.recovering[0])  # never released before reset
    sticky.reset_rows([0])
    assert not sticky.recovering[0]


def test_tracker_counts_nonfinite_observations_as_violations_and_skips_finished_rows():
    t = _tracker()
    t.reset(3)
    x, b = np.zeros((3, 1)), np.tile([0.0, 1.0, 0.0], (3, 1))
    u = np.array([[np.nan], [2.9], [0.0]])
    violated = t.update(x, b, u, active=np.array([True, False, True]))
    assert violated.tolist() == [True, False, False]
    assert t.recovering.tolist() == [True, False, False]
    with pytest.raises(ValueError, match="expected 3 states"):
        t.update(x, b, np.zeros((2, 1)))


def test_recovery_config_refuses_bad_values():
    with pytest.raises(ValueError, match="hold_steps"):
        RecoveryConfig(hold_steps=-1)
    with pytest.raises(ValueError, match="clear_steps"):
        RecoveryConfig(clear_steps=None)
    with pytest.raises(ValueError, match="hold_steps"):
        RecoveryConfig(hold_steps=2.5)
    with pytest.raises(ValueError, match="tol"):
        RecoveryConfig(tol=float("nan"))
    with pytest.raises(ValueError, match="unknown keys"):
        RecoveryConfig.from_dict({"hold": 3})


class _Constant:
    """A fallback/value function: constant control, value v everywhere."""

    def __init__(self, u, v):
        self.u, self.v = np.asarray(u, float), float(v)

    def control(self, z):
        return np.tile(self.u, (np.shape(z.physical)[0], 1))

    def value(self, z):
        return np.full(np.shape(z.physical)[0], self.v)

    def q_value(self, z, u):
        return np.full(np.shape(z.physical)[0], self.v)


def test_recovering_rows_are_decided_by_the_robust_shield(crossing5d, caplog):
    """A primary that certifies everything and a robust shield that certifies nothing: rows in
    recovery get the robust fallback, the others the nominal; decisions say which."""
    from shield.core import Shield

    brake = np.array([crossing5d.dynamics.ego.control_lower[0], 0.0])
    ok, never = _Constant(brake, 1.0), _Constant(brake, -1.0)
    primary = Shield(crossing5d, fallback=ok, value_function=ok)
    robust = Shield(crossing5d, fallback=never, value_function=never)
    guard = RecoveringShield(primary, robust, RecoveryConfig(hold_steps=5, clear_steps=5))
    z = crossing5d.sample_initial(0, np.arange(4), None)
    guard.reset(4)
    u_nom = np.tile([0.5, 0.0], (4, 1))
    first = guard.filter(z, u_nom)
    assert not first.recovering.any() and not first.intervened.any()
    space = crossing5d.hypotheses
    u_o = np.zeros((4, space.control_dim))
    u_o[2] = np.asarray(space.full_upper) + 1.0  # outside the bound (and the box): a violation
    violated = guard.observe(None, u_o)
    assert violated.tolist() == [False, False, True, False]
    second = guard.filter(z, u_nom)
    assert second.recovering.tolist() == [False, False, True, False]
    assert np.allclose(second.control[2], robust.filter(z[2:3], u_nom[2:3]).control[0])
    assert np.allclose(second.control[[0, 1, 3]], u_nom[[0, 1, 3]])
    assert second.as_dict()["recovering"] == [False, False, True, False]
    import logging

    with caplog.at_level(logging.WARNING, logger="shield.recovery"):
        guard.filter(z, u_nom)  # no observe since the last filter: the monitor is blind
        guard.filter(z, u_nom)
    assert sum("without observe" in r.message for r in caplog.records) == 1
    assert guard.describe()["recovery"]["hold_steps"] == 5


def test_simulated_recovery_reacts_the_step_after_the_first_violation(crossing18d):
    """An unmodelled opponent that leaves the bound at step 20: the recovering ego reports its
    first recovery at step 21 (detection delay 1); a projected opponent never triggers it."""
    from planners import LaneKeeper, ScriptedDeceptiveHuman

    sc = crossing18d

    class Switcher:
        projected = False

        def reset(self, scenario, initial, trials, seed):
            pass

        def act(self, z, u_e, step):
            centres = sc.hypotheses.families[0].centres(z.physical)
            return centres[:, 0 if step < 20 else 1]

    ego = RecoveringPolicy(LaneKeeper(), LaneKeeper(), RecoveryConfig(hold_steps=3))
    res = games.simulate.simulate(sc, ego, Switcher(), seed=0, trials=range(20))
    hit = res.first_violation_step >= 0
    assert hit.any()
    assert np.array_equal(res.first_recovery_step[hit], res.first_violation_step[hit] + 1)
    assert (res.first_recovery_step[~hit] == -1).all()
    # attribution: acting as the ruled-out type breaks the type family (family 0)
    fam = res.violation_family_steps
    assert fam.shape == (20, len(sc.hypotheses.families))
    assert fam[:, 0].sum() > 0 and np.all(fam <= res.violation_steps[:, None])
    calm = games.simulate.simulate(sc, ego, ScriptedDeceptiveHuman(), seed=0, trials=range(20))
    assert (calm.first_recovery_step == -1).all() and calm.violation_steps.sum() == 0


def test_value_source_recovery_is_on_by_default_and_can_be_switched_off(crossing5d):
    from dgshield.registry import make_shield
    from shield.core import Shield

    guard = make_shield("deception-game", crossing5d)
    assert isinstance(guard, RecoveringShield)
    record = guard.describe()["recovery"]
    assert record["source"] == "robust" and record["shield"]["value_source"].endswith("robust")
    plain = make_shield("deception-game", crossing5d, shield_overrides={"recovery": False})
    assert isinstance(plain, Shield) and plain.describe()["overrides"] == {"recovery": False}
    assert isinstance(make_shield("robust", crossing5d), Shield)
    with pytest.raises(ValueError, match="no recovery source"):
        make_shield("robust", crossing5d, shield_overrides={"recovery": True})


def test_shielded_rows_report_recovery_and_detection_delay(crossing5d):
    """compare's rows of a recovering shield against the unmodelled adversary carry the rates;
    against the modelled adversary there are no violations and no false alarms."""
    from dgshield.evaluation import compare

    rows = compare(crossing5d, ["lane-keep+deception-game"],
                   ["belief-adversary", "belief-adversary-unmodeled"], trials=20, seed=0,
                   progress=False)[0]
    modelled, free = rows
    assert modelled.violation_rate == 0.0 and modelled.recovery_rate == 0.0
    assert modelled.false_alarm_rate == 0.0
    assert free.violation_rate > 0  # the unmodelled adversary leaves the bound
    assert free.recovery_rate > 0 and free.detection_delay_steps == 1.0
    assert free.false_alarm_rate == 0.0

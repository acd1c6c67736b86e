"""Shield mechanics against stub value functions whose answers are known in closed form."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games.joint import JointState
from games.simulate import simulate
from shield.core import Shield
from shield.monitors import RolloutMonitor
from shield.qp import qpsolvers_blend
from shield.wrappers import ShieldedPolicy, shielded

SC = games.scenario("crossing-5d")
LO, HI = SC.dynamics.ego.control_lower, SC.dynamics.ego.control_upper
BRAKE = np.array([-6.0, 0.0])


class LinearQ:
    """Q(z, u) = c + a . u (so the linearised blend condition is exact)."""

    def __init__(self, c=0.0, a=(0.1, 0.0), nan=False, fail=False):
        self.c, self.a, self.nan, self.fail = c, np.asarray(a, float), nan, fail

    def value(self, z):
        return np.full(z.physical.shape[0], self.c)

    def q_value(self, z, u):
        if self.fail:
            raise RuntimeError("value network exploded")
        q = self.c + u @ self.a
        return np.full_like(q, np.nan) if self.nan else q


class Constant:
    def __init__(self, u, fail=False):
        self.u, self.fail = np.asarray(u, float), fail

    def control(self, z):
        if self.fail:
            raise RuntimeError("fallback exploded")
        return np.tile(self.u, (z.physical.shape[0], 1))

    def action(self, z, u):
        return np.tile(self.u, (z.physical.shape[0], 1))


def _states(n=4):
    return SC.sample_initial(0, range(n))


def _shield(value, mode="switch", fallback=BRAKE, **kw):
    return Shield(SC, fallback=Constant(fallback), value_function=value, mode=mode, **kw)


def test_certified_nominal_passes_unchanged():
    z = _states()
    u = np.tile([1.0, 0.5], (4, 1))
    d = _shield(LinearQ(c=0.0, a=(0.1, 0.0))).filter(z, u)  # Q = 0.1 >= 0
    assert np.array_equal(d.control, u) and not d.intervened.any()
    assert d.reasons() == ["CERTIFIED"] * 4
    assert np.allclose(d.nominal_value, 0.1)


def test_switch_applies_the_fallback_when_not_certified():
    z = _states()
    u = np.tile([-1.0, 0.0], (4, 1))
    d = _shield(LinearQ(c=0.0, a=(0.1, 0.0))).filter(z, u)  # Q = -0.1 < 0
    assert np.array_equal(d.control, np.tile(BRAKE, (4, 1))) and d.intervened.all()
    assert set(d.reasons()) == {"SWITCHED"}


def test_blend_is_the_qp_solution_of_the_exact_linear_condition():
    z = _states()
    a = np.array([0.1, 0.05])
    u = np.tile([-2.0, -1.5], (4, 1))  # Q = -0.275
    shield = _shield(LinearQ(c=0.0, a=a), mode="blend", fallback=(4.0, 2.0), margin=0.05,
                     blend_weights=(1.0, 2.0))
    d = shield.filter(z, u)
    ref = qpsolvers_blend(u, np.tile(LO, (4, 1)), np.tile(HI, (4, 1)), np.tile(a, (4, 1)),
                          np.full(4, 0.05), np.array([1.0, 2.0]))
    assert set(d.reasons()) == {"BLENDED"}
    assert np.allclose(d.control, ref.control, atol=1e-5)
    assert np.allclose(d.control @ a, 0.05, atol=1e-5)  # on the boundary of the condition


@pytest.mark.parametrize("backend", ["osqp-persistent", "osqp"])
def test_blend_backends_agree_with_the_closed_form(backend):
    z = _states(3)
    kw = dict(mode="blend", fallback=(4.0, 2.0), margin=0.05)
    u = np.tile([-2.0, -1.5], (3, 1))
    fast = _shield(LinearQ(c=0.0, a=(0.1, 0.05)), **kw).filter(z, u)
    other = _shield(LinearQ(c=0.0, a=(0.1, 0.05)), qp_backend=backend, **kw).filter(z, u)
    assert other.reasons() == fast.reasons() == ["BLENDED"] * 3
    assert np.allclose(other.control, fast.control, atol=1e-4)


def test_blend_uses_finite_differences_that_match_the_analytic_gradient():
    z = _states(2)
    shield = _shield(LinearQ(c=0.0, a=(0.1, 0.05)), mode="blend", fallback=(4.0, 2.0))
    q, grad = shield._q_and_gradient(z, np.tile([0.0, 0.0], (2, 1)))
    assert np.allclose(grad, [[0.1, 0.05]] * 2) and np.allclose(q, 0.0)


def test_infeasible_blend_switches_to_the_fallback():
    z = _states(2)
    shield = _shield(LinearQ(c=-10.0, a=(0.1, 0.0)), mode="blend", fallback=(4.0, 0.0))
    d = shield.filter(z, np.zeros((2, 2)))
    assert set(d.reasons()) == {"BLEND_INFEASIBLE"}
    assert np.array_equal(d.control, np.tile([4.0, 0.0], (2, 1)))


@pytest.mark.parametrize("value, fallback_fails, nominal, reason, control", [
    (LinearQ(nan=True), False, [1.0, 0.0], "NONFINITE_VALUE", BRAKE),
    (LinearQ(fail=True), False, [1.0, 0.0], "MONITOR_ERROR", BRAKE),
    (LinearQ(), False, [np.nan, 0.0], "BAD_NOMINAL", BRAKE),
    (LinearQ(), False, [9.0, 0.0], "BAD_NOMINAL", BRAKE),
    (LinearQ(c=-1.0), True, [1.0, 0.0], "FALLBACK_ERROR", BRAKE),
])
def test_never_a_silent_pass(value, fallback_fails, nominal, reason, control):
    z = _states(3)
    shield = Shield(SC, fallback=Constant([-6.0, 0.0], fail=fallback_fails),
                    value_function=value)
    d = shield.filter(z, np.tile(nominal, (3, 1)))
    assert d.reasons() == [reason] * 3
    assert np.array_equal(d.control, np.tile(control, (3, 1))) and d.intervened.all()


@pytest.mark.parametrize("value, fallback_fails", [
    (LinearQ(), False), (LinearQ(nan=True), False), (LinearQ(fail=True), False),
    (LinearQ(c=-1.0), True), (LinearQ(c=-0.05), False)])
def test_switch_path_equals_the_general_path(value, fallback_fails):
    """Switch mode without latching asks for the fallback only where the monitor does not
    certify; its decisions and reasons equal those of the general path (taken with latching on,
    whose first call latches nothing yet), on a batch mixing every case."""
    z = _states(6)
    x = z.physical.copy()
    x[5, 0] = np.nan  # a bad state
    z = JointState(x, z.belief)
    nominal = np.array([[1.0, 0.0], [-1.0, 0.0], [0.2, 0.5], [np.nan, 0.0], [9.0, 0.0],
                        [1.0, 0.0]])
    calls = []

    class Counting(Constant):
        def control(self, zz):
            calls.append(zz.physical.shape[0])
            return super().control(zz)

    lazy = Shield(SC, fallback=Counting([-6.0, 0.0], fail=fallback_fails), value_function=value)
    general = Shield(SC, fallback=Constant([-6.0, 0.0], fail=fallback_fails),
                     value_function=value, latch=True)
    a, b = lazy.filter(z, nominal), general.filter(z, nominal)
    assert a.reasons() == b.reasons()
    np.testing.assert_array_equal(a.control, b.control)
    np.testing.assert_array_equal(a.nominal_value, b.nominal_value)
    uncertified = sum(r not in ("CERTIFIED", "BAD_STATE") for r in a.reasons())
    assert calls[0] == uncertified  # the fallback ran on exactly those rows
    # a raising batched fallback is asked again row by row (one row cannot spoil the others)
    assert calls[1:] == ([1] * uncertified if fallback_fails and uncertified > 1 else [])


def test_bad_state_rows_get_the_default_control_and_others_are_unaffected():
    z = _states(3)
    x, b = z.physical.copy(), z.belief.copy()
    x[0, 1] = np.nan
    b[1] = [0.7, 0.7]  # off the simplex
    d = _shield(LinearQ(c=1.0)).filter(JointState(x, b), np.zeros((3, 2)))
    assert d.reasons() == ["BAD_STATE", "BAD_STATE", "CERTIFIED"]
    assert np.array_equal(d.control[:2], np.tile(BRAKE, (2, 1)))


def test_wrong_nominal_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"nominal_control: expected shape \(4, 2\)"):
        _shield(LinearQ()).filter(_states(), np.zeros((4, 3)))


def test_latch_holds_until_release_with_hysteresis_and_reset_clears_it():
    value = LinearQ(c=-1.0)
    shield = _shield(value, latch=True, release_hysteresis=0.5)
    z = _states(1)
    u = np.zeros((1, 2))
    assert shield.filter(z, u).reasons() == ["SWITCHED"]
    value.c = 0.2  # certified, but below margin + hysteresis: stay latched
    assert shield.filter(z, u).reasons() == ["LATCHED"]
    value.c = 0.6  # above margin + hysteresis: release
    assert shield.filter(z, u).reasons() == ["CERTIFIED"]
    value.c = -1.0
    shield.filter(z, u)
    shield.reset()
    value.c = 0.2
    assert shield.filter(z, u).reasons() == ["CERTIFIED"]


def test_latch_keeps_the_fallback_for_min_hold_steps_steps_in_all():
    """min_hold_steps counts the steps on the fallback, the switch included: with 3, a
    certified nominal right after a switch is held twice, then released; a row that was never
    switched is not held."""
    value = LinearQ(c=-1.0)
    shield = _shield(value, latch=True, min_hold_steps=3)
    z, u = _states(1), np.zeros((1, 2))
    reasons = [shield.filter(z, u).reasons()[0]]
    value.c = 1.0
    reasons += [shield.filter(z, u).reasons()[0] for _ in range(3)]
    assert reasons == ["SWITCHED", "LATCHED", "LATCHED", "CERTIFIED"]
    d = shield.filter(_states(2), np.zeros((2, 2)))  # a new batch size: fresh latches
    assert d.reasons() == ["CERTIFIED", "CERTIFIED"]


def test_unbatched_state_gives_an_unbatched_decision():
    z = _states(1)
    d = _shield(LinearQ(c=1.0)).filter(z[0], np.array([1.0, 0.0]))
    assert d.control.shape == (2,) and d.reasons() == ["CERTIFIED"]


def test_rollout_monitor_equals_a_hand_rolled_imagined_game():
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(60, 80, 40), np.full(40, 3.0), np.full(40, 14.0),
                         rng.uniform(0, 8, 40)])
    z = JointState(x, np.tile([0.5, 0.5], (40, 1)))
    u = np.tile([4.0, 0.0], (40, 1))
    fallback, adversary = Constant([-6.0, 0.0]), Constant([-2.0])
    monitor = RolloutMonitor(SC, fallback, adversary, horizon=15)
    result = monitor.check(z, u)
    for i in range(40):
        zi, ok, act = z[i:i + 1], True, u[i:i + 1]
        for _ in range(16):
            zi, _ = SC.game.step(zi, act, np.array([[-2.0]]), project=True)
            if SC.margins.failure(zi.physical)[0] < 0:
                ok = False
                break
            if SC.margins.target(zi.physical)[0] >= 0:
                break
            act = np.array([[-6.0, 0.0]])
        assert result.certified[i] == ok
    assert 0 < result.certified.sum() < 40  # both outcomes occur


def test_shielded_policy_in_the_simulator_reports_planner_errors():
    class Exploding:
        def reset(self, *args):
            pass

        def act(self, z, step):
            if step == 3:
                raise RuntimeError("solver crashed")
            return np.tile([1.0, 0.0], (z.physical.shape[0], 1))

    policy = ShieldedPolicy(Exploding(), _shield(LinearQ(c=1.0)))
    from planners import NoisilyRationalHuman

    seen = []

    class Spy(ShieldedPolicy):
        def act(self, z, step):
            out = super().act(z, step)
            seen.append(self.last_decision.reasons())
            return out

    spy = Spy(policy.nominal, policy.shield)
    result = simulate(SC, spy, NoisilyRationalHuman(), seed=0, trials=range(5), record=True)
    assert seen[3] == ["PLANNER_ERROR"] * 5 and seen[2] == ["CERTIFIED"] * 5
    assert result.intervention_steps.min() == 1


def test_shielded_single_state_callable():
    guard = shielded(lambda z: np.array([1.0, 0.0]), _shield(LinearQ(c=-1.0)))
    control, decision = guard(_states(1)[0])
    assert np.array_equal(control, BRAKE) and decision.reasons() == ["SWITCHED"]


nominals = st.lists(st.one_of(st.floats(-10, 10), st.just(np.nan), st.just(np.inf)),
                    min_size=2, max_size=2)


@settings(max_examples=80, deadline=None)
@given(nominals, st.floats(-0.5, 0.5), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2),
       st.sampled_from(["switch", "blend"]), st.sampled_from([(4.0, 2.0), (-6.0, 0.0)]))
def test_properties_finite_in_box_least_restrictive(nominal, c, a0, a1, mode, fallback):
    z = _states(1)
    u = np.array([nominal], dtype=float)
    shield = _shield(LinearQ(c=c, a=(a0, a1)), mode=mode, fallback=fallback)
    d = shield.filter(z, u)
    assert np.all(np.isfinite(d.control))
    assert np.all(d.control >= LO) and np.all(d.control <= HI)
    in_box = np.all(np.isfinite(u)) and np.all((u >= LO) & (u <= HI))
    if in_box and c + u[0] @ np.array([a0, a1]) >= 0:
        assert np.array_equal(d.control, u) and d.reasons() == ["CERTIFIED"]
    if in_box:
        dist = np.sum((d.control - u) ** 2)
        assert dist <= np.sum((np.asarray(fallback) - u) ** 2) + 1e-9


@settings(max_examples=80, deadline=None)
@given(nominals, st.floats(-0.5, 0.5), st.floats(-0.2, 0.2),
       st.sampled_from([None, "nan_state", "bad_belief", "value_fails", "fallback_fails"]))
def test_single_state_fast_path_agrees_with_the_batched_filter(nominal, c, a0, trouble):
    z = _states(1)
    x, b = z.physical[0].copy(), z.belief[0].copy()
    if trouble == "nan_state":
        x[2] = np.nan
    if trouble == "bad_belief":
        b[:] = [0.9, 0.9]
    value = LinearQ(c=c, a=(a0, 0.0), fail=trouble == "value_fails")
    shield = Shield(SC, fallback=Constant(BRAKE, fail=trouble == "fallback_fails"),
                    value_function=value)
    u = np.array(nominal, dtype=float)
    control, reason, _ = shield.filter_single(x, b, u)
    d = shield.filter(JointState(x, b), u)
    assert reason.name == d.reasons()[0]
    assert np.array_equal(control, d.control)


@pytest.mark.parametrize("default, match", [
    ((np.nan, 0.0), "finite"), ((np.inf, 0.0), "finite"), ((-7.0, 0.0), "inside the ego box"),
    ((0.0, 0.0, 0.0), "2 values")])
def test_a_bad_default_control_is_refused(default, match):
    with pytest.raises(ValueError, match=match):
        _shield(LinearQ(), default_control=default)


def test_a_certified_nominal_with_a_broken_fallback_says_fallback_error():
    """Blend (and latch) compute the fallback for every row; where it raises, the certificate
    is void (it promises a fallback) and the row gets the default control, FALLBACK_ERROR."""
    z = _states(3)
    for kw in ({"mode": "blend"}, {"latch": True}):
        shield = Shield(SC, fallback=Constant([-6.0, 0.0], fail=True),
                        value_function=LinearQ(c=1.0), **kw)
        d = shield.filter(z, np.tile([1.0, 0.0], (3, 1)))
        assert d.reasons() == ["FALLBACK_ERROR"] * 3
        np.testing.assert_array_equal(d.control, np.tile(BRAKE, (3, 1)))
        np.testing.assert_allclose(d.nominal_value, 1.1)  # the monitor's value is still reported


def test_shield_config_round_trips_through_a_dict_and_refuses_unknown_keys():
    import json

    from shield.core import ShieldConfig

    cfg = ShieldConfig(mode="blend", monitor="rollout", horizon=12, terminal_margin=0.3,
                       blend_weights=(1.0, 2.0), default_control=(-6.0, 0.0))
    again = ShieldConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg
    with pytest.raises(ValueError, match="unknown keys"):
        ShieldConfig.from_dict({"mode": "switch", "margn": 0.1})
    with pytest.raises(ValueError, match="monitor"):
        ShieldConfig.from_dict({"monitor": "vibes"})
    with pytest.raises(ValueError, match="terminal_margin"):
        ShieldConfig(terminal_margin=float("nan"))


def test_an_adversary_set_certifies_only_what_every_member_cannot_break():
    """Brute force: the set's rollout equals the AND (certified) and the min (value) of the
    rollouts against each member alone, row by row."""
    from shield.adversaries import AdversarySet, ConstantAdversary, bound_adversaries

    rng = np.random.default_rng(4)
    z = _states(12)
    x = z.physical.copy()  # close to the crossing line, fast, near the human: some cannot stop
    x[:, 0] = rng.uniform(60.0, 85.0, 12)
    x[:, 2] = rng.uniform(8.0, 20.0, 12)
    z = JointState(x, z.belief)
    u = rng.uniform(LO, HI, size=(12, 2))
    members = (Constant([0.0]), *bound_adversaries(SC))
    assert any(isinstance(m, ConstantAdversary) for m in members)
    together = RolloutMonitor(SC, Constant(BRAKE), AdversarySet(members), 15).check(z, u)
    alone = [RolloutMonitor(SC, Constant(BRAKE), m, 15).check(z, u) for m in members]
    np.testing.assert_array_equal(together.certified,
                                  np.all([a.certified for a in alone], axis=0))
    np.testing.assert_allclose(together.value, np.min([a.value for a in alone], axis=0))
    assert not together.certified.all() and together.certified.any()  # the check can fail
    assert together.certified.sum() < min(a.certified.sum() for a in alone[:1])  # set is stricter


def test_shield_config_source_plus_bound_imagines_the_set():
    from shield.adversaries import AdversarySet

    guard = Shield(SC, fallback=Constant([-6.0, 0.0]), adversary=Constant([0.0]),
                   monitor="rollout", adversaries="source+bound")
    assert isinstance(guard.monitor.adversary, AdversarySet)
    assert len(guard.monitor.adversary) == 1 + 2 + 1  # source, the two vy corners, intercept
    with pytest.raises(ValueError, match="adversaries"):
        Shield(SC, fallback=Constant([-6.0, 0.0]), adversary=Constant([0.0]),
               monitor="rollout", adversaries="everyone")


class _Poisoned:
    """Value, fallback and adversary that raise for the whole batch when any row is poisoned
    (x > 200: like a grid value asked about a state off its grid) and return NaN for rows with
    y > 50 (a per-row unusable answer); otherwise LinearQ-like answers that depend on the row."""

    def _guard(self, z):
        if np.any(z.physical[:, 0] > 200.0):
            raise RuntimeError("state off the grid")

    def value(self, z):
        self._guard(z)
        v = 80.0 - z.physical[:, 0]
        return np.where(z.physical[:, 1] > 50.0, np.nan, v)

    def q_value(self, z, u):
        return self.value(z) + 0.5 * u[:, 0]

    def control(self, z):
        self._guard(z)
        u = np.tile([-6.0, 0.0], (z.physical.shape[0], 1))
        u[z.physical[:, 1] > 50.0] = np.nan
        return u

    def action(self, z, u):
        self._guard(z)
        return np.tile([-1.0], (z.physical.shape[0], 1))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.sampled_from(["ok", "poison", "nan", "bad_state", "bad_nominal"]),
                min_size=1, max_size=7),
       st.sampled_from([("switch", "value"), ("blend", "value"), ("switch", "rollout")]),
       st.integers(0, 10_000))
def test_a_batched_decision_equals_its_rows_taken_one_at_a_time(kinds, setup, seed):
    """One row's failure never changes another row's decision: the batch and the rows alone
    give the same controls and reasons, whatever mix of poisoned rows the batch holds."""
    mode, monitor = setup
    rng = np.random.default_rng(seed)
    n = len(kinds)
    z = _states(n)
    x, b = z.physical.copy(), z.belief.copy()
    x[:, 0] = rng.uniform(40.0, 95.0, n)
    u = rng.uniform(LO, HI, size=(n, 2))
    for i, kind in enumerate(kinds):
        if kind == "poison":
            x[i, 0] = 250.0
        elif kind == "nan":
            x[i, 1] = 60.0
        elif kind == "bad_state":
            b[i] = [0.9, 0.9]
        elif kind == "bad_nominal":
            u[i, 0] = np.nan
    z = JointState(x, b)
    src = _Poisoned()
    guard = Shield(SC, fallback=src, value_function=src, adversary=src, mode=mode,
                   monitor=monitor, horizon=5)
    together = guard.filter(z, u)
    alone = [guard.filter(z[i:i + 1], u[i:i + 1]) for i in range(n)]
    assert together.reasons() == [a.reasons()[0] for a in alone]
    np.testing.assert_array_equal(together.control, np.concatenate([a.control for a in alone]))
    assert np.all(np.isfinite(together.control))
    assert np.all((together.control >= LO) & (together.control <= HI))

"""The compiled batch-1 path (shield.fast_networks, shield.fast) against the numpy
networks and the general (batched) shield: same values to float32 rounding, same decisions."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from games.joint import JointState
from learned_values.isaacs.policies import load
from shield import fast_networks as compiled
from shield.core import Reason, Shield
from shield.fast import closed_form_single
from shield.qp import QPStatus, closed_form_blend

pytestmark = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba or a C compiler is missing")

GAMES = ("crossing-18d/deception-game", "crossing-5d/deception-game", "crossing-18d/robust")


@pytest.fixture(scope="module", params=GAMES)
def game(request):
    return load(request.param)


def _states(game, n=300, seed=3):
    sc = game.scenario
    z = sc.sample_initial(seed, range(n))
    rng = np.random.default_rng(seed)
    ego = sc.dynamics.ego
    u = rng.uniform(ego.control_lower, ego.control_upper, (n, ego.control_dim))
    return z, u


def test_kernels_match_the_numpy_networks(game):
    z, u = _states(game)
    arrays = compiled.program_of(game).arrays
    q_ref = game.q_value(z, u)
    u_ref = game.control(z)
    q_fb_ref, g_ref = game.q_value_and_gradient(z, u)
    out, grad = np.empty(2), np.empty(2)
    for k in range(len(u)):
        x, b = z.physical[k], z.belief[k]
        assert compiled.q_value(arrays, x, b, u[k]) == pytest.approx(q_ref[k], abs=1e-5)
        compiled.control(arrays, x, b, out)
        np.testing.assert_allclose(out, u_ref[k], atol=1e-4)
        q = compiled.q_and_gradient(arrays, x, b, u[k], grad)
        assert q == pytest.approx(q_fb_ref[k], abs=1e-5)
        np.testing.assert_allclose(grad, g_ref[k], atol=1e-4 * (1 + np.abs(g_ref[k]).max()))


def test_gradient_is_the_derivative_of_the_compiled_value(game):
    """Central differences of the compiled Q itself (independent of the numpy back-propagation);
    float32 rounding limits the step, so only states away from ReLU kinks are compared."""
    z, u = _states(game, n=40, seed=5)
    arrays = compiled.program_of(game).arrays
    grad, h = np.empty(2), 1e-2
    agree = 0
    for k in range(len(u)):
        x, b = z.physical[k], z.belief[k]
        compiled.q_and_gradient(arrays, x, b, u[k], grad)
        fd = np.empty(2)
        for i in range(2):
            e = np.zeros(2)
            e[i] = h
            fd[i] = (compiled.q_value(arrays, x, b, u[k] + e)
                     - compiled.q_value(arrays, x, b, u[k] - e)) / (2 * h)
        agree += np.allclose(grad, fd, atol=2e-3 + 0.05 * np.abs(fd).max())
    assert agree >= 0.8 * len(u)


def test_packing_checks_the_layer_shapes():
    with pytest.raises(ValueError, match="layer"):
        compiled._pack([[(np.zeros((3, 4)), np.zeros(5))]])


def _corrupt(z, u, rng):
    """Copies with bad rows: NaN state, belief off the simplex, nominal NaN / outside the box."""
    x, b, u = z.physical.copy(), z.belief.copy(), u.copy()
    n = len(u)
    rows = rng.permutation(n)[:40]
    x[rows[:8], 0] = np.nan
    b[rows[8:16], 0] += 0.1
    b[rows[16:20], -1] = np.inf
    u[rows[20:28], 1] = np.nan
    u[rows[28:40], 0] = 1e3
    return JointState(x, b), u


@pytest.mark.parametrize("mode", ["switch", "blend"])
def test_compiled_decisions_equal_the_general_path(game, mode):
    z, u = _states(game)
    margin = float(np.median(game.q_value(z, u)))
    z, u = _corrupt(z, u, np.random.default_rng(0))
    fast = Shield(game.scenario, fallback=game, value_function=game, margin=margin, mode=mode)
    general = Shield(game.scenario, fallback=game, value_function=game, margin=margin, mode=mode)
    general._program = None  # the batched numpy path
    assert fast.compiled and not general.compiled
    ref = general.filter(z, u)
    seen = set()
    for k in range(len(u)):
        if abs(ref.nominal_value[k] - margin) < 1e-4:
            continue  # float32 rounding may decide either way at the margin
        c, why, value = fast.filter_single(z.physical[k], z.belief[k], u[k])
        assert why == ref.reason[k], k
        seen.add(why)
        tol = 1e-4 if why != Reason.BLENDED else 2e-3  # float32 rounding (and the gradient)
        np.testing.assert_allclose(c, ref.control[k], atol=tol)
        assert np.isnan(value) == np.isnan(ref.nominal_value[k])
        lo, hi = game.scenario.dynamics.ego.control_lower, game.scenario.dynamics.ego.control_upper
        assert np.all(np.isfinite(c)) and np.all(c >= lo) and np.all(c <= hi)
        d = fast.filter(JointState(z.physical[k], z.belief[k]), u[k])  # unbatched filter
        assert int(d.reason) == int(why) and np.array_equal(d.control, c)
    expected = {Reason.CERTIFIED, Reason.BAD_STATE, Reason.BAD_NOMINAL}
    assert expected <= seen
    if mode == "switch":
        assert Reason.SWITCHED in seen
    else:
        assert seen & {Reason.BLENDED, Reason.BLEND_RECHECK_FAILED, Reason.BLEND_INFEASIBLE}


def test_a_broken_fallback_gives_the_default_control():
    game = load("crossing-5d/deception-game")
    z, u = _states(game, n=50)
    shield = Shield(game.scenario, fallback=game, value_function=game, margin=1e9)
    params, layers, nets = compiled.unpack(shield._program)[:3]
    last = layers[nets[3, 0] + nets[3, 1] - 1]
    params[last[3]:last[3] + last[2]] = np.nan  # the ego actor's output bias
    for k in range(len(u)):
        c, why, _ = shield.filter_single(z.physical[k], z.belief[k], u[k])
        assert why == Reason.FALLBACK_ERROR
        np.testing.assert_array_equal(c, shield.default_control)


def test_a_nan_value_is_never_certified():
    game = load("crossing-5d/deception-game")
    z, u = _states(game, n=20)
    shield = Shield(game.scenario, fallback=game, value_function=game, margin=-1e9)
    params, layers, nets = compiled.unpack(shield._program)[:3]
    last = layers[nets[1, 0] + nets[1, 1] - 1]
    params[last[3]] = np.nan  # critic twin 1's output bias
    for k in range(len(u)):
        c, why, value = shield.filter_single(z.physical[k], z.belief[k], u[k])
        assert why == Reason.NONFINITE_VALUE and np.isnan(value)
        assert np.all(np.isfinite(c))


def test_compiled_path_is_used_only_where_it_applies():
    game = load("crossing-5d/deception-game")
    sc = game.scenario
    assert Shield(sc, fallback=game, value_function=game).compiled
    assert Shield(sc, fallback=game, value_function=game, mode="blend").compiled
    assert Shield(sc, fallback=game, value_function=game, latch=True).compiled
    assert not Shield(sc, fallback=game, value_function=game, mode="blend",
                      qp_backend="osqp-persistent").compiled
    assert not Shield(sc, fallback=game, value_function=game, monitor="rollout",
                      adversary=game).compiled


class _Batched:
    """The game's batched methods only (no network description): the numpy single path."""

    def __init__(self, game):
        self.q_value, self.control = game.q_value, game.control


@pytest.mark.parametrize("compiled_path", [True, False])
def test_a_latched_single_state_sequence_equals_the_batched_latch(game, compiled_path):
    """One state after another, as a 100 Hz loop calls it: filter_single with a latch (compiled,
    or the numpy single path) gives the reasons and controls of the batched general path (a
    batch of one) with the same latch, including LATCHED steps and releases."""
    z, u = _states(game, n=80, seed=11)
    margin = float(np.median(game.q_value(z, u)))  # about half the steps certified
    source = game if compiled_path else _Batched(game)
    options = dict(value_function=source, margin=margin, latch=True, min_hold_steps=3,
                   release_hysteresis=0.05)
    single = Shield(game.scenario, fallback=source, **options)
    batched = Shield(game.scenario, fallback=source, **options)
    assert single.compiled == compiled_path
    seen = set()
    for k in range(len(u)):
        x, b = z.physical[k], z.belief[k]
        c, why, _ = single.filter_single(x, b, u[k])
        ref = batched.filter(JointState(x[None], b[None]), u[k][None])
        assert why == Reason(int(ref.reason[0]))
        np.testing.assert_allclose(c, ref.control[0], atol=1e-4)
        seen.add(why)
    assert {Reason.CERTIFIED, Reason.SWITCHED, Reason.LATCHED} <= seen


@settings(max_examples=300, deadline=None)
@given(st.floats(-10, 8), st.floats(-5, 5), st.floats(-2, 2), st.floats(-2, 2),
       st.floats(-6, 6), st.floats(0.1, 10), st.floats(0.1, 10), st.booleans())
def test_closed_form_single_equals_the_batched_closed_form(u0, u1, a0, a1, bound, w0, w1, one):
    lo, hi = np.array([-6.0, -2.5]), np.array([4.0, 2.5])
    u, a, w = np.array([u0, u1]), np.array([a0, a1]), np.array([w0, w1])
    if one:
        lo, hi, u, a, w = lo[:1], hi[:1], u[:1], a[:1], w[:1]
    ref = closed_form_blend(u[None], lo[None], hi[None], a[None], np.array([bound]), w)
    out = np.empty(u.size)
    solved = closed_form_single(u, lo, hi, a, bound, w, out)
    assert solved == (ref.status[0] == QPStatus.SOLVED)
    if solved:
        np.testing.assert_allclose(out, ref.control[0], atol=1e-9)


@pytest.mark.parametrize("terminal", [None, 0.2])
@pytest.mark.parametrize("project", [True, False])
def test_compiled_rollout_equals_the_numpy_rollout(game, terminal, project):
    from shield.monitors import RolloutMonitor

    sc = game.scenario
    dist = "training" if sc.name == "crossing-18d" else None  # starts near the human
    z = sc.sample_initial(7, range(150), dist)
    rng = np.random.default_rng(7)
    ego = sc.dynamics.ego
    u = rng.uniform(ego.control_lower, ego.control_upper, (150, ego.control_dim))
    # a fifth of the rows start 3.5 m behind the human at full throttle: the imagined game fails
    # whatever the networks do, so both outcomes are compared
    human = sc.opponent_position(z.physical[:30])
    z.physical[:30, 0], z.physical[:30, 1] = human[:, 0] - 3.5, human[:, 1]
    u[:30] = ego.control_upper * np.array([1.0, 0.0])
    monitor = RolloutMonitor(sc, game, game, horizon=20, project=project, value_function=game,
                             terminal_margin=terminal)
    assert monitor.compiled
    ref = monitor.check(z, u)  # batched: the numpy path
    for k in range(len(u)):
        one = monitor.check(z[k:k + 1], u[k:k + 1])
        assert one.certified[0] == ref.certified[k], k
        assert one.finite[0] == ref.finite[k]
        assert one.value[0] == pytest.approx(ref.value[k], abs=1e-4)
    assert not ref.certified[:30].any()
    if sc.name == "crossing-18d" or terminal is None:
        assert ref.certified[30:].any()


@pytest.mark.parametrize("terminal", [None, 0.2])
def test_compiled_adversary_set_equals_the_numpy_set(game, terminal):
    """``adversaries="source+bound"`` at batch 1 runs the compiled kernel once per member (the
    game's adversary, every corner of the box as a constant raw action, the lateral intercept)
    and must certify exactly the rows the batched numpy set certifies (an AND over members, the
    smallest margin)."""
    from shield.adversaries import AdversarySet, bound_adversaries
    from shield.monitors import RolloutMonitor

    sc = game.scenario
    dist = "training" if sc.name == "crossing-18d" else None
    z = sc.sample_initial(11, range(120), dist)
    rng = np.random.default_rng(11)
    ego = sc.dynamics.ego
    u = rng.uniform(ego.control_lower, ego.control_upper, (120, ego.control_dim))
    members = bound_adversaries(sc)
    adversary = AdversarySet((game, *members))
    monitor = RolloutMonitor(sc, game, adversary, horizon=20, value_function=game,
                             terminal_margin=terminal)
    assert monitor.compiled and len(monitor._compiled[3]) == len(members) + 1
    ref = monitor.check(z, u)
    single = RolloutMonitor(sc, game, game, horizon=20, value_function=game,
                            terminal_margin=terminal).check(z, u)
    for k in range(len(u)):
        one = monitor.check(z[k:k + 1], u[k:k + 1])
        assert one.certified[0] == ref.certified[k], k
        assert one.finite[0] == ref.finite[k]
        assert one.value[0] == pytest.approx(ref.value[k], abs=1e-4)
    # the set certifies a subset of what the game's own adversary certifies
    assert not np.any(ref.certified & ~single.certified)


def test_lateral_indices_of_the_intercept():
    import games
    from shield.monitors import _lateral_indices

    assert _lateral_indices(games.scenario("crossing-18d")) == (1, 6)
    assert _lateral_indices(games.scenario("crossing-5d")) == (1, 3)


def test_a_user_adversary_in_the_set_takes_the_numpy_path():
    from shield.adversaries import AdversarySet, ConstantAdversary
    from shield.monitors import RolloutMonitor

    game = load("crossing-5d/deception-game")

    class Mine:
        def action(self, z, u):
            return np.zeros((np.shape(z.physical)[0], 1))

    sc = game.scenario
    assert RolloutMonitor(sc, game, AdversarySet((game, ConstantAdversary((0.5,))))).compiled
    assert not RolloutMonitor(sc, game, AdversarySet((game, Mine()))).compiled


def test_compiled_rollout_reports_a_broken_network():
    from shield.monitors import MonitorError, RolloutMonitor

    game = load("crossing-5d/deception-game")
    z, u = _states(game, n=3)
    monitor = RolloutMonitor(game.scenario, game, game, horizon=5)
    params, layers, nets = compiled.unpack(monitor._compiled[0])[:3]
    last = layers[nets[0, 0] + nets[0, 1] - 1]
    params[last[3]] = np.nan  # the opponent actor's output bias
    with pytest.raises(MonitorError, match="adversary"):
        monitor.check(z[:1], u[:1])
    shield = Shield(game.scenario, fallback=game, value_function=game, adversary=game,
                    monitor="rollout")
    compiled.unpack(shield.monitor._compiled[0])[0][last[3]] = np.nan
    d = shield.filter(z[:1], u[:1])
    assert d.reasons() == ["MONITOR_ERROR"] and np.all(np.isfinite(d.control))


def test_rollout_is_compiled_only_for_one_game():
    from shield.monitors import RolloutMonitor

    game = load("crossing-5d/deception-game")
    other = load("crossing-5d/deception-game")
    sc = game.scenario
    assert RolloutMonitor(sc, game, game).compiled
    if other is game:  # load() caches: build a second game object
        from learned_values.isaacs.policies import LearnedGame

        other = LearnedGame(game.artifact, sc)
    assert not RolloutMonitor(sc, game, other).compiled
    assert not RolloutMonitor(sc, game, game, value_function=other, terminal_margin=0.1).compiled


_GAME_5D = None


def _game_5d():
    global _GAME_5D
    if _GAME_5D is None:
        _GAME_5D = load("crossing-5d/deception-game")
    return _GAME_5D


_any = st.one_of(st.floats(-20, 20), st.just(np.nan), st.just(np.inf), st.just(-np.inf))


@settings(max_examples=300, deadline=None)
@given(x=st.tuples(st.floats(30, 110), st.floats(-1, 12), st.floats(0, 20), st.floats(-5, 20)),
       p=st.floats(0, 1), u=st.tuples(_any, _any), margin=st.floats(-1, 1),
       mode=st.sampled_from(["switch", "blend"]), bad_state=st.booleans())
def test_compiled_shield_properties(x, p, u, margin, mode, bad_state):
    """On any state and any nominal: the control is finite and in the box; a certified nominal
    comes back unchanged; a blended control is no farther from the nominal than the fallback."""
    game = _game_5d()
    ego = game.scenario.dynamics.ego
    x = np.array(x)
    if bad_state:
        x[0] = np.nan
    b = np.array([p, 1.0 - p])
    u = np.array(u)
    shield = _shields(game, mode, margin)
    c, why, _ = shield.filter_single(x, b, u)
    assert np.all(np.isfinite(c))
    assert np.all(c >= ego.control_lower) and np.all(c <= ego.control_upper)
    if why == Reason.CERTIFIED:
        np.testing.assert_array_equal(c, u)
    if why == Reason.BLENDED:
        u_fb = game.control_single(x, b)
        assert np.sum((c - u) ** 2) <= np.sum((u_fb - u) ** 2) + 1e-6


_SHIELDS = {}


def _shields(game, mode, margin):
    key = (mode, round(margin, 2))
    if key not in _SHIELDS:
        _SHIELDS[key] = Shield(game.scenario, fallback=game, value_function=game, mode=mode,
                               margin=key[1])
    return _SHIELDS[key]


def test_default_control_is_read_only():
    """The compiled path copies the default control at construction, so it cannot be changed
    afterwards (neither rebound nor written in place)."""
    game = _game_5d()
    shield = Shield(game.scenario, fallback=game, value_function=game,
                    default_control=(-3.0, 0.5))
    np.testing.assert_array_equal(shield.default_control, [-3.0, 0.5])
    with pytest.raises(AttributeError):
        shield.default_control = np.zeros(2)
    with pytest.raises(ValueError):
        shield.default_control[0] = 1.0


def test_rollout_monitor_rejects_wrong_shapes():
    from shield.monitors import RolloutMonitor

    game = _game_5d()
    sc = game.scenario
    monitor = RolloutMonitor(sc, game, game)
    z = sc.sample_initial(0, range(1))
    with pytest.raises(ValueError, match="expected physical"):
        monitor.check(JointState(np.zeros((1, 7)), z.belief), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="controls"):
        monitor.check(z, np.zeros((1, 3)))

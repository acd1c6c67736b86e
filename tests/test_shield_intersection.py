"""The shield on intersection-neural: which belief entries are probabilities (the marginals;
the mode belief's nominal actions and history are parameters, checked for finiteness only),
the same rejections on crossing-18d, and a shielded policy in the simulator with the mode
networks as the value source (untrained: a latency stand-in, so only the shield's guarantees
are tested here, never safety)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import games
from games.joint import JointState
from games.simulate import simulate
from shield import fast
from shield.core import Shield
from shield.reasons import Reason
from shield.wrappers import ShieldedPolicy


class ConstantQ:
    """Q = c everywhere; the fallback brakes."""

    def __init__(self, c=1.0):
        self.c = c

    def value(self, z):
        return np.full(z.physical.shape[0], self.c)

    def q_value(self, z, u):
        return np.full(z.physical.shape[0], self.c)

    def control(self, z):
        u = np.zeros((z.physical.shape[0], 2))
        u[:, 0] = -5.0
        return u


@pytest.fixture(scope="module")
def intersection():
    """intersection-neural with the bundled predictor, and states simulated from its starts
    (braking ego, opponent at full lock to alternating sides, projected), every step kept."""
    from learned_values.predictor import load_updater

    sc = games.scenario("intersection-neural", updater=load_updater())
    n = 6
    z = sc.sample_initial(0, range(n))
    xs, bs = [z.physical], [z.belief]
    lock = np.where(np.arange(n) % 2 == 0, 0.5, -0.5)
    for _ in range(10):
        z, _ = sc.game.step(z, np.tile([-5.0, 0.0], (n, 1)),
                            np.stack([np.full(n, 2.0), lock], axis=-1))
        xs.append(z.physical)
        bs.append(z.belief)
    return sc, JointState(np.concatenate(xs), np.concatenate(bs))


def test_real_intersection_states_are_valid(intersection):
    """Their beliefs have negative entries (nominal steering, history positions) off the weight
    slice, which the old check (every entry >= 0) refused; the shield now decides on them."""
    sc, z = intersection
    space = sc.hypotheses
    assert space.marginal_slice == slice(0, 6) and space.belief_dim == 98
    params = z.belief[:, space.marginal_slice.stop:]
    assert np.all(np.any(params < 0, axis=1))  # every state: the old check's BAD_STATE
    assert np.all(space.belief_ok(z.belief, tol=1e-9))
    guard = Shield(sc, fallback=ConstantQ(), value_function=ConstantQ(1.0))
    u = np.tile([1.0, 0.1], (z.physical.shape[0], 1))
    d = guard.filter(z, u)
    assert set(d.reasons()) == {"CERTIFIED"}
    np.testing.assert_array_equal(d.control, u)
    for i in range(0, z.physical.shape[0], 13):  # the one-state path agrees
        control, reason, value = guard.filter_single(z.physical[i], z.belief[i], u[i])
        assert reason is Reason.CERTIFIED and value == 1.0
        np.testing.assert_array_equal(control, u[i])


def _corrupt(space, z, kind):
    """One corrupted copy of the first state: (physical, belief)."""
    x, b = z.physical[0].copy(), z.belief[0].copy()
    sl = space.slices()[0]
    if kind == "negative weight":  # -0.05, still summing to 1
        b[sl.start + 1] += b[sl.start] + 0.05
        b[sl.start] = -0.05
    elif kind == "weights off the simplex":
        b[sl.start] += 0.3
    elif kind == "nan weight":
        b[sl.start] = np.nan
    elif kind == "nan parameter":
        b[-1] = np.nan
    elif kind == "inf parameter":
        b[space.num_marginals] = np.inf
    elif kind == "nan physical":
        x[2] = np.nan
    return x, b


KINDS = ["negative weight", "weights off the simplex", "nan weight", "nan parameter",
         "inf parameter", "nan physical"]


@pytest.fixture(scope="module")
def crossing18():
    sc = games.scenario("crossing-18d")
    return sc, sc.sample_initial(0, range(4))


@pytest.mark.parametrize("which", ["intersection", "crossing18"])
@pytest.mark.parametrize("kind", KINDS)
def test_bad_states_are_rejected_and_other_rows_unaffected(which, kind, request):
    sc, z = request.getfixturevalue(which)
    space = sc.hypotheses
    if kind.endswith("parameter") and not space.parameter_names:
        pytest.skip("crossing-18d's belief has no parameters")
    x, b = _corrupt(space, z, kind)
    xs = np.stack([x, z.physical[1]])
    bs = np.stack([b, z.belief[1]])
    m = sc.dynamics.ego.control_dim
    u = np.zeros((2, m))
    u[:, 0] = 1.0
    guard = Shield(sc, fallback=ConstantQ(), value_function=ConstantQ(1.0))
    d = guard.filter(JointState(xs, bs), u)
    assert d.reasons() == ["BAD_STATE", "CERTIFIED"]
    np.testing.assert_array_equal(d.control[0], guard.default_control)
    control, reason, _ = guard.filter_single(x, b, u[0])
    assert reason is Reason.BAD_STATE
    np.testing.assert_array_equal(control, guard.default_control)
    assert not fast.state_ok(x, b, guard._family_bounds)
    assert fast.state_ok(z.physical[1], z.belief[1], guard._family_bounds)


@pytest.mark.parametrize("which", ["intersection", "crossing18"])
def test_a_wrong_shape_is_a_clear_error(which, request):
    sc, z = request.getfixturevalue(which)
    nb, n = sc.hypotheses.belief_dim, sc.dynamics.state_dim
    m = sc.dynamics.ego.control_dim
    guard = Shield(sc, fallback=ConstantQ(), value_function=ConstantQ(1.0))
    with pytest.raises(ValueError, match=rf"belief \(N, {nb}\), got \(2, {n}\), \(2, {nb - 1}\)"):
        guard.filter(JointState(z.physical[:2], z.belief[:2, :-1]), np.zeros((2, m)))
    with pytest.raises(ValueError, match=rf"physical \({n},\), belief \({nb},\)"):
        guard.filter_single(z.physical[0], z.belief[0, :-1], np.zeros(m))
    with pytest.raises(ValueError, match=rf"expected shape \(\.\.\., {nb}\), got \(3, {nb + 1}\)"):
        sc.hypotheses.belief_ok(np.zeros((3, nb + 1)))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["intersection", "crossing18"]), st.integers(0, 10_000),
       st.sampled_from(["none", *KINDS]))
def test_belief_ok_is_validate_belief_without_raising(which, seed, kind):
    """The per-row check and the raising one agree, on valid and corrupted beliefs, and the
    compiled kernel's check agrees with both."""
    sc, z = {"intersection": _INTERSECTION, "crossing18": _CROSSING}[which]()
    space = sc.hypotheses
    assume(not (kind.endswith("parameter") and not space.parameter_names))
    rng = np.random.default_rng(seed)
    i = int(rng.integers(z.physical.shape[0]))
    zi = z[i:i + 1]
    x, b = (zi.physical[0], zi.belief[0]) if kind == "none" else _corrupt(space, zi, kind)
    ok = bool(space.belief_ok(b, tol=1e-9, sum_tol=1e-6))
    try:
        space.validate_belief(b, tol=1e-9)
        raised = False
    except ValueError:
        raised = True
    assert ok == (not raised)
    bounds = np.array([s.start for s in space.slices()] + [space.num_marginals])
    assert fast.state_ok(x, b, bounds) == (ok and bool(np.all(np.isfinite(x))))


def _cached(make):
    cache = {}

    def get():
        if "v" not in cache:
            cache["v"] = make()
        return cache["v"]

    return get


def _make_intersection():
    from learned_values.predictor import load_updater

    sc = games.scenario("intersection-neural", updater=load_updater())
    z = sc.sample_initial(1, range(5))
    z, _ = sc.game.step(z, np.tile([0.0, 0.0], (5, 1)), np.tile([0.0, -0.3], (5, 1)))
    return sc, z


def _make_crossing():
    sc = games.scenario("crossing-18d")
    return sc, sc.sample_initial(1, range(5))


_INTERSECTION, _CROSSING = _cached(_make_intersection), _cached(_make_crossing)


# --- a shielded policy on intersection-neural -----------------------------------------------
NOMINALS = np.array([[5.0, 0.7],    # steering outside the box: never passed through
                     [2.0, 0.0],    # inside: the monitor decides
                     [1.0, 0.1],    # inside, NaN every other step
                     [-1.0, -0.2]])  # inside


class Nominal:
    """Per-trial nominal controls (``NOMINALS``), some the shield must never pass through."""

    def __init__(self):
        self.calls = 0

    def __call__(self, z):
        self.calls += 1
        u = NOMINALS[:z.physical.shape[0]].copy()
        if self.calls % 2 == 0:
            u[2] = np.nan
        return u


@pytest.mark.parametrize("monitor", ["value", "rollout"])
def test_a_shielded_policy_runs_on_intersection_neural(intersection, monitor):
    pytest.importorskip("torch")
    from learned_values.isaacs.mode_game import untrained_mode_game
    from planners.opponents import RandomInBound

    sc, _ = intersection
    sc = sc.with_time_limit(0.6)  # six steps
    game = untrained_mode_game(sc, seed=0, hidden=32, head=(32,))
    assert not game.trained and "latency stand-in" in game.describe()["note"]
    guard = Shield(sc, fallback=game, value_function=game, adversary=game, monitor=monitor,
                   horizon=3)
    policy = ShieldedPolicy(Nominal(), guard)
    res = simulate(sc, policy, RandomInBound(), seed=0, trials=range(4))
    steps = res.ego_controls.shape[1]
    assert res.ego_controls.shape[0] == 4 and 1 <= steps <= 6
    lo, hi = sc.dynamics.ego.control_lower, sc.dynamics.ego.control_upper
    ran = np.arange(steps)[None, :] < res.active_steps[:, None]
    u = res.ego_controls[ran]
    assert np.all(np.isfinite(u)) and np.all((u >= lo) & (u <= hi))
    codes = res.intervention_code
    # the states are real (never refused) and the adapter never raised
    assert not np.isin(codes[ran], [int(Reason.BAD_STATE), int(Reason.MONITOR_ERROR),
                                    int(Reason.FALLBACK_ERROR), int(Reason.OUTPUT_GUARD)]).any()
    assert np.all(codes[0][ran[0]] == int(Reason.BAD_NOMINAL))
    decided = codes[[1, 3]][ran[[1, 3]]]  # in-box nominals: the monitor's verdict
    assert np.isin(decided, [int(Reason.CERTIFIED), int(Reason.SWITCHED)]).all()
    certified = codes == int(Reason.CERTIFIED)
    for i in (1, 3):  # a certified nominal is applied unchanged
        np.testing.assert_array_equal(res.ego_controls[i][certified[i]],
                                      np.broadcast_to(NOMINALS[i], (certified[i].sum(), 2)))


def test_the_mode_game_refuses_bad_input(intersection):
    pytest.importorskip("torch")
    from learned_values.isaacs.mode_game import ModeGame, untrained_mode_game

    sc, z = intersection
    game = untrained_mode_game(sc, hidden=16, head=(16,))
    with pytest.raises(ValueError, match=r"z: expected physical \(N, 8\) and belief \(N, 98\)"):
        game.value(JointState(z.physical[0], z.belief[0]))
    with pytest.raises(ValueError, match=r"ego_control: expected shape \(2, 2\), got \(2, 3\)"):
        game.q_value(z[:2], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="backend: expected one of"):
        untrained_mode_game(sc, hidden=16, head=(16,), backend="jax")
    free = games.scenario("intersection-neural-free")
    with pytest.raises(ValueError, match="adversary: expected admissible=False"):
        ModeGame(free, game.actor, game.adversary, game.critic, trained=False)
    with pytest.raises(TypeError, match="critic: expected a TwinModeCritic"):
        ModeGame(sc, game.actor, game.adversary, game.critic.twins[0], trained=False)
    other = untrained_mode_game(games.scenario("intersection-neural", num_modes=4),
                                hidden=16, head=(16,))
    with pytest.raises(ValueError, match="actor: expected a mode layout of this scenario"):
        ModeGame(sc, other.actor, game.adversary, game.critic, trained=False)


def test_the_gymnasium_wrapper_runs_on_intersection_neural(intersection):
    pytest.importorskip("torch")
    pytest.importorskip("gymnasium")
    import shield
    from dgshield.envs import CrossingEnv
    from learned_values.isaacs.mode_game import untrained_mode_game
    from planners.opponents import RandomInBound

    sc, _ = intersection
    game = untrained_mode_game(sc, seed=1, hidden=32, head=(32,))
    guard = Shield(sc, fallback=game, value_function=game, adversary=game, monitor="value")
    env = shield.ShieldWrapper(CrossingEnv(sc, RandomInBound()), guard)
    env.reset(seed=0)
    lo, hi = sc.dynamics.ego.control_lower, sc.dynamics.ego.control_upper
    for action in ([5.0, 0.7], [np.nan, 0.0], [1.0, 0.0], [0.0, -0.1]):
        _, _, terminated, truncated, info = env.step(np.array(action))
        d = info["shield"]
        assert d["reason"] not in ("BAD_STATE", "MONITOR_ERROR", "FALLBACK_ERROR")
        u = np.array(d["control"])
        assert np.all(np.isfinite(u)) and np.all((u >= lo) & (u <= hi))
        if not np.all((np.array(action) >= lo) & (np.array(action) <= hi)):
            assert d["reason"] == "BAD_NOMINAL"
        if terminated or truncated:
            break

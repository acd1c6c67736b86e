"""The permutation-invariant ISAACS networks over a mode belief (learned_values.isaacs
.mode_networks): shapes, invariance to the order of the modes, the mask, the adversary's
samples inside the inferred bound (of the free game, and of the lane-discipline game on states
simulated with the bundled predictor, including the bound's relaxations), its mixture density,
and the critic's composition."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import games  # noqa: E402
from games.scenarios import intersection as ix  # noqa: E402
from learned_values.isaacs.mode_networks import (  # noqa: E402
    POINT_WIDTH,
    ModeAdversary,
    ModeCritic,
    ModeEgoActor,
    TwinModeCritic,
    admissible_bounds,
)
from learned_values.isaacs.networks import Normalizer  # noqa: E402

K = 4


@pytest.fixture(scope="module")
def setup():
    sc = games.scenario("intersection-neural", num_modes=K)
    lay = sc.updater.layout
    car = ix.vehicle()
    box = (car.control_lower, car.control_upper)
    norm = Normalizer(np.zeros(8, np.float32), np.array([20, 20, 10, 1] * 2, np.float32))
    torch.manual_seed(0)
    nets = {
        "actor": ModeEgoActor(lay, norm, box, box, ix.MODE_THRESHOLD, hidden=32, head=(32,)),
        "adversary": ModeAdversary(lay, norm, box, box, ix.MODE_THRESHOLD, ix.MODE_HALF_WIDTH,
                                   hidden=32, head=(32,)),
        "critic": ModeCritic(lay, norm, box, box, ix.MODE_THRESHOLD, 4, hidden=32, head=(32,),
                             static_hidden=(32,)),
    }
    return sc, lay, nets


def beliefs(sc, lay, n, seed=0, implausible=1):
    """Joint states ``(n, 8 + belief_dim)`` with random weights (``implausible`` modes below the
    threshold) and nominal actions anywhere in the box."""
    rng = np.random.default_rng(seed)
    z = sc.sample_initial(seed, range(n))
    w = rng.uniform(0.2, 1.0, (n, K))
    w[:, :implausible] = 0.01
    w /= w.sum(axis=1, keepdims=True)
    nominal = np.stack([rng.uniform(-5, 5, (n, K)), rng.uniform(-0.5, 0.5, (n, K))], axis=-1)
    past = lay.unpack(z.belief)[2]
    belief = lay.pack(w, nominal, past)
    return z.physical, belief, np.concatenate([z.physical, belief], axis=-1)


def permuted(lay, physical, belief, order):
    w, nominal, past = lay.unpack(belief)
    return np.concatenate([physical, lay.pack(w[:, order], nominal[:, order], past)], axis=-1)


def t(a):
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


def test_shapes_and_boxes(setup):
    sc, lay, nets = setup
    _, _, z = beliefs(sc, lay, 5)
    u_e = nets["actor"].deterministic(t(z))
    assert u_e.shape == (5, 2)
    assert torch.all(u_e.abs() <= torch.tensor([5.0, 0.5]) + 1e-6)
    a, logp = nets["actor"].sample(t(z))
    assert a.shape == (5, 2) and logp.shape == (5,)
    u_o, logq = nets["adversary"].sample(t(z), u_e)
    assert u_o.shape == (5, 2) and logq.shape == (5,) and torch.all(torch.isfinite(logq))
    q = nets["critic"](t(z), u_e, u_o)
    assert q.shape == (5,)
    twin = TwinModeCritic(lay, nets["critic"].inputs.norm, (np.array([-5, -0.5]),
                                                           np.array([5, 0.5])),
                          (np.array([-5, -0.5]), np.array([5, 0.5])), 0.05, 4, hidden=16)
    assert twin(t(z), u_e, u_o).shape == (2, 5)
    assert not torch.allclose(*twin(t(z), u_e, u_o))  # independently initialised


@pytest.mark.parametrize("seed", range(3))
def test_permuting_the_modes_changes_no_output(setup, seed):
    sc, lay, nets = setup
    physical, belief, z = beliefs(sc, lay, 6, seed)
    order = np.random.default_rng(seed + 10).permutation(K)
    zp = permuted(lay, physical, belief, order)
    u_e = t(np.tile([1.0, 0.1], (6, 1)))
    u_o = t(np.tile([-0.5, 0.02], (6, 1)))
    with torch.no_grad():
        pairs = [
            (nets["actor"].deterministic(t(z)), nets["actor"].deterministic(t(zp))),
            (nets["adversary"].deterministic(t(z), u_e),
             nets["adversary"].deterministic(t(zp), u_e)),
            (nets["critic"](t(z), u_e, u_o), nets["critic"](t(zp), u_e, u_o)),
        ]
        a, _ = nets["adversary"].sample(t(z), u_e)
        pairs.append((nets["adversary"].log_prob(t(z), u_e, a),
                      nets["adversary"].log_prob(t(zp), u_e, a)))
    for x, y in pairs:
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)


def test_implausible_modes_are_masked(setup):
    """Changing the nominal action of a mode below the threshold changes nothing."""
    sc, lay, nets = setup
    physical, belief, z = beliefs(sc, lay, 4, 5, implausible=2)
    w, nominal, past = lay.unpack(belief)
    nominal = nominal.copy()
    nominal[:, 0] = [4.0, -0.4]
    z2 = np.concatenate([physical, lay.pack(w, nominal, past)], axis=-1)
    u_e = t(np.zeros((4, 2)))
    with torch.no_grad():
        torch.testing.assert_close(nets["actor"].deterministic(t(z)),
                                   nets["actor"].deterministic(t(z2)))
        torch.testing.assert_close(nets["critic"](t(z), u_e, u_e),
                                   nets["critic"](t(z2), u_e, u_e))
        log_pi = nets["adversary"].components(t(z), u_e)[0]
    assert torch.all(torch.isinf(log_pi[:, :2])) and torch.all(torch.isfinite(log_pi[:, 2:]))


def test_adversary_samples_lie_in_the_inferred_bound(setup):
    """On the free game (no admissible set; lane discipline below)."""
    sc, lay, nets = setup
    space = sc.hypotheses.with_admissible(None)  # intersection-neural-free's space
    physical, belief, z = beliefs(sc, lay, 64, 7)
    gen = torch.Generator().manual_seed(0)
    u_e = t(np.zeros((64, 2)))
    with torch.no_grad():
        for _ in range(5):
            a, logp = nets["adversary"].sample(t(z), u_e, generator=gen)
            bound = space.inferred_bound(physical, belief)
            assert np.all(bound.contains(a.numpy().astype(np.float64), tol=1e-5))
            assert torch.all(torch.isfinite(logp))
        det = nets["adversary"].deterministic(t(z), u_e).numpy().astype(np.float64)
    assert np.all(space.inferred_bound(physical, belief).contains(det, tol=1e-5))
    outside = t(np.tile([5.0, 0.5], (64, 1)))  # a corner no mode box reaches here
    nominal = lay.unpack(belief)[1]
    far = np.all(np.abs(nominal - [5.0, 0.5]) > [2.0, 0.1], axis=(1, 2))
    with torch.no_grad():
        logp = nets["adversary"].log_prob(t(z), u_e, outside)
    assert torch.all(torch.isinf(logp[torch.as_tensor(far)]))


def test_adversary_density_integrates_to_one(setup):
    """The mixture density over the physical box, integrated on a fine grid."""
    sc, lay, nets = setup
    _, _, z = beliefs(sc, lay, 1, 3)
    n_a, n_d = 800, 400
    a = (np.arange(n_a) + 0.5) / n_a * 10 - 5
    d = (np.arange(n_d) + 0.5) / n_d * 1.0 - 0.5
    grid = np.stack(np.meshgrid(a, d, indexing="ij"), axis=-1).reshape(-1, 2)
    zz = t(np.repeat(z, grid.shape[0], axis=0))
    with torch.no_grad():
        logp = nets["adversary"].log_prob(zz, t(np.zeros_like(grid)), t(grid)).double()
    total = float(torch.exp(logp).sum()) * (10 / n_a) * (1.0 / n_d)
    assert total == pytest.approx(1.0, abs=0.03)


def test_critic_is_static_minus_the_softplus_of_the_worst_mode(setup):
    sc, lay, nets = setup
    _, _, z = beliefs(sc, lay, 8, 9, implausible=1)
    u_e, u_o = t(np.tile([0.5, 0.0], (8, 1))), t(np.tile([1.0, 0.1], (8, 1)))
    critic = nets["critic"]
    with torch.no_grad():
        q = critic(t(z), u_e, u_o)
        q_s = critic.static(t(z), u_e)
        r, plausible = critic.residuals(t(z), u_e, u_o)
    worst = np.max(np.where(plausible.numpy(), r.numpy(), -np.inf), axis=1)
    np.testing.assert_allclose(q.numpy(), q_s.numpy() - np.log1p(np.exp(worst)), rtol=1e-5,
                               atol=1e-6)
    assert torch.all(q <= q_s)
    # the static critic sees the ego only: moving the opponent changes Q_s, not at all
    z2 = z.copy()
    z2[:, 4:8] += [3.0, -2.0, 1.0, 0.2]
    with torch.no_grad():
        torch.testing.assert_close(critic.static(t(z2), u_e), q_s)


# --- lane discipline: the admissible steering interval as an input --------------------------

@pytest.fixture(scope="module")
def lane():
    """Joint states of ``intersection-neural`` with the bundled predictor's beliefs, simulated
    from ``sample_initial``: a braking ego and an opponent steering at full lock to one side
    (projected onto the bound by the joint step, as the simulator does), kept every 6 steps
    for 2.4 s. Near the corridor's edge the lane-discipline interval cuts the mode boxes and,
    in some rows, meets none of them (tested below, so the tests stay meaningful)."""
    from learned_values.predictor import load_updater
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor (dgshield train-predictor --bundle)")
    sc = games.scenario("intersection-neural", updater=load_updater())
    n = 32
    z = sc.sample_initial(3, range(n))
    rng = np.random.default_rng(0)
    lock = np.where(np.arange(n) % 2 == 0, 0.5, -0.5)
    kept = []
    for step in range(1, 25):
        u_o = np.stack([rng.uniform(-5, 5, n), lock], axis=-1)
        z, _ = sc.game.step(z, np.tile([-5.0, 0.0], (n, 1)), u_o)
        if step % 6 == 0:
            kept.append(z)
    physical = np.concatenate([k.physical for k in kept])
    belief = np.concatenate([k.belief for k in kept])
    lay = sc.updater.layout
    car = ix.vehicle()
    box = (car.control_lower, car.control_upper)
    norm = Normalizer(np.zeros(8, np.float32), np.array([20, 20, 10, 1] * 2, np.float32))
    torch.manual_seed(1)
    kw = dict(hidden=32, head=(32,))
    adversary = ModeAdversary(lay, norm, box, box, ix.MODE_THRESHOLD, ix.MODE_HALF_WIDTH,
                              admissible=True, **kw)
    free = ModeAdversary(lay, norm, box, box, ix.MODE_THRESHOLD, ix.MODE_HALF_WIDTH, **kw)
    actor = ModeEgoActor(lay, norm, box, box, ix.MODE_THRESHOLD, **kw)
    critic = ModeCritic(lay, norm, box, box, ix.MODE_THRESHOLD, 4, static_hidden=(32,), **kw)
    return dict(sc=sc, space=sc.hypotheses, lay=lay, physical=physical, belief=belief,
                z=np.concatenate([physical, belief], axis=-1), adversary=adversary, free=free,
                actor=actor, critic=critic)


def lane_inputs(lane, physical=None, belief=None, space=None):
    physical = lane["physical"] if physical is None else physical
    belief = lane["belief"] if belief is None else belief
    space = lane["space"] if space is None else space
    z = t(np.concatenate([physical, belief], axis=-1))
    u_e = t(np.tile([-5.0, 0.0], (len(physical), 1)))
    return z, u_e, admissible_bounds(space, physical, belief)


def cut_rows(lane):
    """Rows where the admissible interval cuts a plausible mode box, and the lane bound."""
    space, physical, belief = lane["space"], lane["physical"], lane["belief"]
    free = space.with_admissible(None).inferred_bound(physical, belief)
    lo, hi = space.admissible_box(physical, belief)
    outside = (free.lower[..., 1] < lo[:, None, 1] - 1e-9) | (
        free.upper[..., 1] > hi[:, None, 1] + 1e-9)
    return np.any(outside & free.active, axis=-1), space.inferred_bound(physical, belief)


def test_the_lane_states_cut_the_mode_boxes(lane):
    """The premise of the tests below: the interval binds in many rows, and in some no
    plausible mode box meets it (the bound relaxes to the admissible box, level 0)."""
    cut, bound = cut_rows(lane)
    assert cut.mean() >= 0.3, cut.mean()
    assert np.any(bound.level == 0) and np.any(bound.level == 1)


def test_lane_adversary_samples_lie_in_the_lane_bound(lane):
    """Samples and the deterministic action lie in the lane-discipline bound (with its level-0
    rows); the same network without the input (mode boxes only) leaves it."""
    z, u_e, adm = lane_inputs(lane)
    bound = lane["space"].inferred_bound(lane["physical"], lane["belief"])
    gen = torch.Generator().manual_seed(0)
    left_by_free = 0
    with torch.no_grad():
        for _ in range(5):
            a, logp = lane["adversary"].sample(z, u_e, adm, generator=gen)
            assert np.all(bound.contains(a.numpy().astype(np.float64), tol=1e-5))
            assert torch.all(torch.isfinite(logp))
            torch.testing.assert_close(lane["adversary"].log_prob(z, u_e, a, adm), logp)
            a_free, _ = lane["free"].sample(z, u_e, generator=gen)
            left_by_free += int(np.sum(~bound.contains(a_free.numpy().astype(np.float64),
                                                       tol=1e-5)))
        det = lane["adversary"].deterministic(z, u_e, adm).numpy().astype(np.float64)
    assert np.all(bound.contains(det, tol=1e-5))
    assert left_by_free > 0


def test_lane_adversary_is_invariant_to_the_order_of_the_modes(lane):
    lay = lane["lay"]
    z, u_e, adm = lane_inputs(lane)
    order = np.random.default_rng(4).permutation(lay.num_modes)
    zp = t(permuted(lay, lane["physical"], lane["belief"], order))
    a = t(np.tile([0.5, 0.0], (len(z), 1)))
    with torch.no_grad():
        adv = lane["adversary"]
        torch.testing.assert_close(adv.deterministic(z, u_e, adm),
                                   adv.deterministic(zp, u_e, adm), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(adv.log_prob(z, u_e, a, adm), adv.log_prob(zp, u_e, a, adm),
                                   rtol=1e-5, atol=1e-5)


def test_without_a_plausible_mode_the_networks_relax_as_the_bound(lane):
    """Every weight below the threshold (a user's updater may do that): the bound is the
    admissible box (level 0); the adversary samples there, and no network returns NaN."""
    lay, space = lane["lay"], lane["space"]
    w, nominal, past = lay.unpack(lane["belief"])
    belief = lay.pack(np.full_like(w, 0.01), nominal, past)
    bound = space.inferred_bound(lane["physical"], belief)
    assert np.all(bound.level == 0)
    z, u_e, adm = lane_inputs(lane, belief=belief)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        a, logp = lane["adversary"].sample(z, u_e, adm, generator=gen)
        det = lane["adversary"].deterministic(z, u_e, adm)
        outputs = [logp, det, lane["actor"].deterministic(z), lane["critic"](z, u_e, a)]
    assert np.all(bound.contains(a.numpy().astype(np.float64), tol=1e-5))
    assert np.all(bound.contains(det.numpy().astype(np.float64), tol=1e-5))
    assert all(torch.all(torch.isfinite(o)) for o in outputs)


class _EmptySteering:
    """An admissible set that is empty (steering lower > upper) everywhere."""

    def box(self, state, belief=None):
        shape = state.shape[:-1] + (2,)
        return (np.broadcast_to([-5.0, 0.3], shape).copy(),
                np.broadcast_to([5.0, 0.2], shape).copy())


def test_an_empty_admissible_set_gives_the_physical_box(lane):
    """As ``HypothesisSpace.inferred_bound``: where even the admissible set is empty the bound
    is the physical box; the adversary's samples then cover it (not only the mode boxes)."""
    space = lane["space"].with_admissible(_EmptySteering())
    bound = space.inferred_bound(lane["physical"], lane["belief"])
    assert np.all(bound.contains(np.array([5.0, 0.5])) & bound.contains(np.array([-5.0, -0.5])))
    z, u_e, adm = lane_inputs(lane, space=space)
    modes_only = space.with_admissible(None).inferred_bound(lane["physical"], lane["belief"])
    gen = torch.Generator().manual_seed(2)
    left_modes = 0
    with torch.no_grad():
        for _ in range(4):
            a = lane["adversary"].sample(z, u_e, adm, generator=gen)[0].numpy().astype(float)
            assert np.all(bound.contains(a, tol=1e-5))
            left_modes += int(np.sum(~modes_only.contains(a)))
    assert left_modes > 0


def integral(adv, z, u_e, adm, a_grid, d_grid):
    """The mixture density of one row summed on the midpoint grid ``a_grid x d_grid``."""
    with torch.no_grad():
        comps = adv.components(z, u_e, adm)
        grid = np.stack(np.meshgrid(a_grid, d_grid, indexing="ij"), axis=-1).reshape(-1, 2)
        logp = adv.log_prob_of(t(grid), *(c.expand(len(grid), *c.shape[1:]) for c in comps))
    cell = (a_grid[1] - a_grid[0]) * (d_grid[1] - d_grid[0] if len(d_grid) > 1 else 1.0)
    return float(torch.exp(logp.double()).sum()) * cell, logp


def midpoints(lo, hi, n):
    return lo + (np.arange(n) + 0.5) / n * (hi - lo)


@pytest.mark.parametrize("case", ["cut", "relaxed", "empty admissible set"])
def test_lane_adversary_density_integrates_to_one(lane, case):
    """On a row whose interval cuts a mode box, on a level-0 row, and with an empty admissible
    set (physical box); zero outside the admissible interval (the first two)."""
    cut, bound = cut_rows(lane)
    space = lane["space"]
    if case == "empty admissible set":
        space = space.with_admissible(_EmptySteering())
        row = 0
    else:
        lo, hi = space.admissible_box(lane["physical"], lane["belief"])
        wide = hi[:, 1] - lo[:, 1] >= 0.1
        pick = (cut & (bound.level == 1) & wide) if case == "cut" else (bound.level == 0)
        row = int(np.flatnonzero(pick)[0])
    physical, belief = lane["physical"][row:row + 1], lane["belief"][row:row + 1]
    z, u_e, adm = lane_inputs(lane, physical, belief, space)
    d_lo, d_hi = (-0.5, 0.5) if case == "empty admissible set" else (
        float(adm[0][0, 1]), float(adm[1][0, 1]))
    total, _ = integral(lane["adversary"], z, u_e, adm, midpoints(-5.0, 5.0, 800),
                        midpoints(d_lo, d_hi, 400))
    assert total == pytest.approx(1.0, abs=0.03)
    if case != "empty admissible set":
        _, logp = integral(lane["adversary"], z, u_e, adm, midpoints(-5.0, 5.0, 50),
                           np.array([d_lo - 0.01, d_hi + 0.01]))
        assert torch.all(torch.isinf(logp))


def test_a_one_point_steering_interval_is_a_point_mass(lane):
    """Admissible steering a single value (``RouteCorridorSet``'s full counter-steering): every
    sample steers exactly that, the density over the acceleration alone integrates to 1, and
    it is zero off the point."""
    z, u_e, _ = lane_inputs(lane)
    n = len(z)
    adm = (t(np.tile([-5.0, 0.2], (n, 1))), t(np.tile([5.0, 0.2], (n, 1))))
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        a, logp = lane["adversary"].sample(z, u_e, adm, generator=gen)
    assert torch.all(a[:, 1] == t(0.2)) and torch.all(torch.isfinite(logp))
    total, _ = integral(lane["adversary"], z[:1], u_e[:1], (adm[0][:1], adm[1][:1]),
                        midpoints(-5.0, 5.0, 4000), np.array([0.2], np.float32))
    assert total == pytest.approx(1.0, abs=0.01)
    _, off = integral(lane["adversary"], z[:1], u_e[:1], (adm[0][:1], adm[1][:1]),
                      midpoints(-5.0, 5.0, 10), np.array([0.2 + 10 * POINT_WIDTH]))
    assert torch.all(torch.isinf(off))


def test_an_action_on_a_box_face_has_a_finite_density():
    """float32 rounding at a face (tanh saturates to 1 for large pre-activations) stays inside."""
    lower, upper = t([[[-1.0, 0.1]]]), t([[[1.0, 0.3]]])
    comps = (t([[0.0]]), t([[[0.0, 0.0]]]), t([[[0.0, 0.0]]]), lower, upper)
    face = t([[1.0, 0.3 * (1 + 1e-7)]])
    assert torch.isfinite(ModeAdversary.log_prob_of(face, *comps)).all()
    assert torch.isinf(ModeAdversary.log_prob_of(t([[1.0, 0.31]]), *comps)).all()


def test_the_admissible_input_is_checked(lane, setup):
    z, u_e, adm = lane_inputs(lane)
    adv = lane["adversary"]
    with pytest.raises(ValueError, match="admissible: expected .lower, upper. of the game"):
        adv.sample(z, u_e)
    with pytest.raises(ValueError, match="built for a game without an admissible set"):
        lane["free"].deterministic(z, u_e, adm)
    with pytest.raises(ValueError, match=r"admissible lower: expected shape \(128, 2\)"):
        adv.log_prob(z, u_e, u_e, (adm[0][:3], adm[1]))
    bad = adm[1].clone()
    bad[0, 1] = float("nan")
    with pytest.raises(ValueError, match="admissible upper: expected finite values"):
        adv.deterministic(z, u_e, (adm[0], bad))
    with pytest.raises(TypeError, match="expected a .lower, upper. pair"):
        adv.deterministic(z, u_e, adm[0])
    with pytest.raises(ValueError, match="expected a HypothesisSpace with an admissible set"):
        admissible_bounds(lane["space"].with_admissible(None), lane["physical"], lane["belief"])
    box = (np.array([-5.0, -0.5]), np.array([5.0, 0.5]))
    with pytest.raises(TypeError, match="admissible: expected a bool"):
        ModeAdversary(lane["lay"], setup[2]["actor"].inputs.norm, box, box, 0.05, (2.0, 0.1),
                      admissible="yes")


# --- the numpy twin of the deterministic forward passes (mode_networks_numpy) ---------------

def _twin_cases(lane):
    """(space, physical, belief) on which torch and numpy are compared: the lane states (cut
    rows and level-0 rows), every weight below the threshold, an empty admissible set."""
    lay, space = lane["lay"], lane["space"]
    physical, belief = lane["physical"], lane["belief"]
    w, nominal, past = lay.unpack(belief)
    implausible = lay.pack(np.full_like(w, 0.01), nominal, past)
    return {"lane states": (space, physical, belief),
            "no plausible mode": (space, physical, implausible),
            "empty admissible set": (space.with_admissible(_EmptySteering()), physical, belief)}


@pytest.mark.parametrize("case", ["lane states", "no plausible mode", "empty admissible set"])
def test_the_numpy_twin_equals_torch(lane, case):
    """Actor, adversary (deterministic) and the twin critic's minimum, within float32 rounding;
    the twin's adversary actions lie in the inferred bound."""
    from learned_values.isaacs.mode_game import untrained_mode_game
    from learned_values.isaacs.mode_networks_numpy import NumpyModeNetworks

    space, physical, belief = _twin_cases(lane)[case]
    game = untrained_mode_game(lane["sc"], seed=3, hidden=32, head=(32,))
    twin = NumpyModeNetworks(game.actor, game.adversary, game.critic)
    z = np.concatenate([physical, belief], axis=-1)
    rng = np.random.default_rng(5)
    u_e = rng.uniform([-5.0, -0.5], [5.0, 0.5], (len(z), 2))
    lo, hi = space.admissible_box(physical, belief)
    with torch.no_grad():
        adm = (t(np.array(lo)), t(np.array(hi)))
        want_actor = game.actor.deterministic(t(z)).numpy()
        want_adv = game.adversary.deterministic(t(z), t(u_e), adm).numpy()
        want_q = game.critic(t(z), t(u_e), t(want_adv)).min(dim=0).values.numpy()
    got_adv = twin.adversary(z, u_e, (lo, hi))
    np.testing.assert_allclose(twin.actor(z), want_actor, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got_adv, want_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(twin.critic(z, u_e, want_adv), want_q, rtol=1e-5, atol=1e-5)
    assert np.all(space.inferred_bound(physical, belief).contains(got_adv, tol=1e-5))
    assert len(np.unique(np.round(want_q, 4))) > len(z) // 2  # not a constant network


@pytest.mark.parametrize("case", ["lane states", "no plausible mode", "empty admissible set",
                                  "free game"])
def test_the_numpy_gradient_equals_autograd(lane, case):
    """``NumpyModeNetworks.q_value_and_gradient`` against torch autograd through the adversary
    (``mode_game._autograd_q_and_gradient``) on the cases above and on the free game (no
    admissible input), on networks whose adversary answers u_e strongly (its u_e input weights
    x30, the critic's u_o ones x100; the relaxed bounds included), where the path through the
    adversary is over 3 % of the gradient: q to the bit of the twin's critic at the twin's
    answer, the gradient within 1e-3 of each control's largest entry."""
    from learned_values.isaacs.mode_game import _autograd_q_and_gradient, untrained_mode_game
    from learned_values.isaacs.mode_networks_numpy import NumpyModeNetworks
    from tests.test_mpc_vc_intersection import _strongly_answering

    sc = lane["sc"]
    if case == "free game":
        sc = games.scenario("intersection-neural-free", updater=sc.updater)
        physical, belief, adm = lane["physical"], lane["belief"], None
    else:
        space, physical, belief = _twin_cases(lane)[case]
        adm = space.admissible_box(physical, belief)
    game = _strongly_answering(untrained_mode_game(sc, seed=3, hidden=32, head=(32,)), sc,
                               adversary=30.0, critic=100.0)
    twin = NumpyModeNetworks(game.actor, game.adversary, game.critic)
    z = np.concatenate([physical, belief], axis=-1)
    u_e = np.random.default_rng(6).uniform([-5.0, -0.5], [5.0, 0.5], (len(z), 2))
    q, grad = twin.q_value_and_gradient(z, u_e, adm)
    want_q, want = _autograd_q_and_gradient(game.adversary, game.critic, z, u_e, adm)
    assert np.array_equal(q, twin.critic(z, u_e, twin.adversary(z, u_e, adm)))
    np.testing.assert_allclose(q, want_q, rtol=1e-5, atol=1e-5)
    scale = np.max(np.abs(want), axis=0)
    assert np.all(scale > 0) and np.all(np.abs(grad - want) <= 1e-3 * scale)
    u = t(u_e).requires_grad_()  # the critic's partial derivative, the adversary's answer held
    adm_t = None if adm is None else tuple(t(np.array(v)) for v in adm)
    with torch.no_grad():
        u_o = game.adversary.deterministic(t(z), u, adm_t)
    held = torch.autograd.grad(game.critic(t(z), u, u_o).min(dim=0).values.sum(), u)[0]
    assert np.all(np.max(np.abs(want - held.numpy()), axis=0) > 0.03 * scale)


def test_the_numpy_game_equals_the_torch_game(lane):
    """``ModeGame(backend="numpy")`` against the torch game, on the free game (no admissible
    input) and on the lane game, through the shield's protocols."""
    from learned_values.isaacs.mode_game import untrained_mode_game

    free = games.scenario("intersection-neural-free", updater=lane["sc"].updater)
    z = games.JointState(lane["physical"], lane["belief"])
    u_e = np.tile([1.0, -0.1], (len(lane["physical"]), 1))
    for sc in (lane["sc"], free):
        a, b = (untrained_mode_game(sc, seed=4, hidden=32, head=(32,), backend=backend)
                for backend in ("torch", "numpy"))
        np.testing.assert_allclose(b.control(z), a.control(z), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(b.action(z, u_e), a.action(z, u_e), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(b.q_value(z, u_e), a.q_value(z, u_e), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(b.value(z), a.value(z), rtol=1e-5, atol=1e-5)

"""The permutation-invariant ISAACS networks over a mode belief (learned_values.isaacs
.mode_networks): shapes, invariance to the order of the modes, the mask, the adversary's
samples inside the inferred bound, its mixture density, and the critic's composition."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import games  # noqa: E402
from games.scenarios import intersection as ix  # noqa: E402
from learned_values.isaacs.mode_networks import (  # noqa: E402
    ModeAdversary,
    ModeCritic,
    ModeEgoActor,
    TwinModeCritic,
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
    sc, lay, nets = setup
    physical, belief, z = beliefs(sc, lay, 64, 7)
    gen = torch.Generator().manual_seed(0)
    u_e = t(np.zeros((64, 2)))
    with torch.no_grad():
        for _ in range(5):
            a, logp = nets["adversary"].sample(t(z), u_e, generator=gen)
            bound = sc.hypotheses.inferred_bound(physical, belief)
            assert np.all(bound.contains(a.numpy().astype(np.float64), tol=1e-5))
            assert torch.all(torch.isfinite(logp))
        det = nets["adversary"].deterministic(t(z), u_e).numpy().astype(np.float64)
    assert np.all(sc.hypotheses.inferred_bound(physical, belief).contains(det, tol=1e-5))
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

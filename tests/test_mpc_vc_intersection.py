"""``mpc-vc`` on intersection-neural (dgshield.plugins.value_constrained, docs/value_constraint.md
"On intersection-neural"): ``ModeGame.q_value_and_gradient`` against central differences of
``ModeGame.q_value`` (untrained networks) and, with the numpy backend, against torch autograd,
the linearised first-step row built from the learned mode critic, closed-loop and single solves
of ``mpc-vc`` on the tiny trained checkpoint of ``tests/conftest.py`` and the error without a
checkpoint. Of the values of the tiny networks
nothing is asserted: they only exercise the code (docs: results on the trained value pending)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dgshield import registry  # noqa: E402
from games.joint import JointState  # noqa: E402
from games.simulate import simulate  # noqa: E402
from learned_values.isaacs import policies  # noqa: E402
from planners.plan import PlanStatus  # noqa: E402

STATUSES = {s.value for s in PlanStatus}


def _central_differences(game, z, u, h):
    """``(B, m)``: central differences of ``game.q_value`` with steps ``h`` (m,)."""
    out = np.empty_like(u)
    for j in range(u.shape[1]):
        e = np.zeros(u.shape[1])
        e[j] = h[j]
        out[:, j] = (game.q_value(z, u + e) - game.q_value(z, u - e)) / (2 * h[j])
    return out


def _held_adversary_gradient(game, z, u):
    """``dQ/du_e`` with the adversary's answer held fixed (the critic's partial derivative)."""
    joint = torch.as_tensor(game._joint(z), dtype=torch.float32)
    u_t = torch.tensor(u, dtype=torch.float32, requires_grad=True)
    u_o = torch.as_tensor(game.action(z, u), dtype=torch.float32)
    q = game.critic(joint, u_t, u_o).min(dim=0).values
    return torch.autograd.grad(q.sum(), u_t)[0].numpy().astype(np.float64)


def _checked_gradient(game, z, u, half):
    """The worst ``|dq/du - central difference|`` per control, as a share of that control's
    largest gradient entry, over the states where the differences at h and h/2 agree (off the
    ReLU kinks and the adversary's component switches, where the function is not smooth);
    also the partial derivative's error there and how many states were kept."""
    q, grad = game.q_value_and_gradient(z, u)
    assert q.shape == (len(u),) and grad.shape == u.shape
    assert np.array_equal(q, game.q_value(z, u))  # the same Q as q_value, to the bit
    h = 3e-3 * half  # small against the kinks, large against float32 rounding
    fd, fd_half = _central_differences(game, z, u, h), _central_differences(game, z, u, h / 2)
    scale = np.max(np.abs(grad), axis=0)
    smooth = np.all(np.abs(fd - fd_half) <= 2e-3 * scale, axis=1)
    held = _held_adversary_gradient(game, z, u)
    error = np.max(np.abs(fd - grad)[smooth], axis=0) / scale
    held_error = np.max(np.abs(fd - held)[smooth], axis=0) / scale
    return error, held_error, int(smooth.sum())


@pytest.mark.parametrize("backend", ["torch", "numpy"])
def test_the_q_gradient_is_the_total_derivative_of_q_value(neural, backend):
    """On untrained networks of the default size, and on a game whose adversary answers the
    ego's control strongly (its and the critic's input weights scaled up), where the partial
    derivative with the adversary held fixed is wrong by far more than the differences' error:
    the gradient goes through the adversary's answer."""
    from learned_values.isaacs.mode_game import untrained_mode_game

    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    z = neural.sample_initial(3, range(24))
    u = np.random.default_rng(0).uniform(lo, hi, (24, 2))
    half = 0.5 * (hi - lo)
    game = untrained_mode_game(neural, seed=1, backend=backend)
    error, _, kept = _checked_gradient(game, z, u, half)
    assert kept >= 12 and np.all(error < 0.03)

    error, held_error, kept = _checked_gradient(_strongly_answering(game, neural), z, u, half)
    assert kept >= 12 and np.all(error < 0.03)
    assert np.max(held_error) > 0.1 and np.max(held_error) > 10 * np.max(error)


def _strongly_answering(game, scenario, adversary=100.0, critic=300.0):
    """A new game on ``game``'s networks, scaled in place so that the adversary answers the ego's
    control strongly: the context's u_e columns of the adversary times ``adversary``, the
    critic's u_o ones times ``critic`` (a numpy backend's twin copies the scaled weights)."""
    n = scenario.dynamics.state_dim
    with torch.no_grad():
        game.adversary.encoder.state[0].weight[:, n:n + 2] *= adversary
        for twin in game.critic.twins:
            twin.encoder.state[0].weight[:, n + 2:n + 4] *= critic
    return type(game)(scenario, game.actor, game.adversary, game.critic, trained=False,
                      backend=game.backend)


@pytest.mark.parametrize("strong", [False, True], ids=["untrained", "strongly answering"])
def test_the_numpy_gradient_equals_autograd(neural, strong):
    """The numpy backend's hand-derived gradient against torch autograd on the same networks
    (default size) at 400 random starts and controls, within 1e-3 of each control's largest
    entry; its q is ``q_value`` to the bit, and the torch value's within float32 rounding. On
    the strongly answering game the adversary's path is a large part of the gradient."""
    from learned_values.isaacs.mode_game import untrained_mode_game

    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    z = neural.sample_initial(11, range(400))
    u = np.random.default_rng(3).uniform(lo, hi, (400, 2))
    game = untrained_mode_game(neural, seed=2, backend="numpy")
    if strong:
        game = _strongly_answering(game, neural)
    q, grad = game.q_value_and_gradient(z, u)
    want_q, want = game.autograd_q_value_and_gradient(z, u)
    assert np.array_equal(q, game.q_value(z, u))
    np.testing.assert_allclose(q, want_q, rtol=1e-5, atol=1e-5)
    scale = np.max(np.abs(want), axis=0)
    assert np.all(scale > 0) and np.all(np.abs(grad - want) <= 1e-3 * scale)
    through_adversary = np.max(np.abs(want - _held_adversary_gradient(game, z, u)), axis=0)
    assert np.all(through_adversary > 0.1 * scale) == strong


def test_without_a_checkpoint_mpc_vc_says_what_mpc_plus_deception_game_says(
        neural, monkeypatch, tmp_path):
    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    monkeypatch.setattr(policies, "DATA", tmp_path)  # no bundled file
    messages = []
    for name in ("mpc-vc", "mpc+deception-game"):
        with pytest.raises(ValueError, match="dgshield train --scenario intersection-neural") \
                as raised:
            registry.make_ego(name, neural)
        messages.append(str(raised.value))
    assert messages[0] == messages[1] and "DGSHIELD_CHECKPOINTS" in messages[0]


def test_the_condition_linearises_the_mode_critic(neural, named_mode_checkpoint):
    from dgshield.plugins.value_constrained import ValueCondition
    from planners.value_constraint import LinearisedValueConstraint

    condition = ValueCondition()(neural)
    assert isinstance(condition, LinearisedValueConstraint)
    assert condition.margin == pytest.approx(0.0 + 1e-3)  # the value monitor's margin 0
    assert condition.describe["evaluator"] == "ModeGame.q_value_and_gradient"
    n, nb = neural.dynamics.state_dim, neural.hypotheses.belief_dim
    assert condition.context_dim == n + nb and condition.parameter_dim == 5
    game = registry.make_value_source("deception-game", neural).value_function
    z = neural.sample_initial(2, range(3))
    contexts = condition.parameters(z)
    u = np.array([0.7, -0.05])
    for i in range(3):
        q, g = condition.evaluate(contexts[i], u)
        want_q, want_g = game.q_value_and_gradient(z[i:i + 1], u[None])
        assert q == want_q[0] and np.array_equal(g, want_g[0])


def _grid_best(game, zi, scenario, n=41) -> float:
    """The largest ``q_value`` over an n x n grid of the ego's control box at one state."""
    lo, hi = scenario.dynamics.ego.control_lower, scenario.dynamics.ego.control_upper
    a, d = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    grid = np.stack([a.ravel(), d.ravel()], axis=1)
    many = JointState(np.repeat(zi.physical, len(grid), 0), np.repeat(zi.belief, len(grid), 0))
    return float(np.max(game.q_value(many, grid)))


def _check_record(game, zi, result, condition, tol):
    """The record of a linearised solve against the game's own ``q_value``; returns that Q."""
    record = result.value_constraint
    assert set(record.statuses) <= STATUSES and record.linearisations == len(record.statuses)
    assert result.solved and record.statuses[-1] == "solved"
    q = float(game.q_value(zi, result.u0[None])[0])
    assert record.value == pytest.approx(q, abs=1e-6)
    assert record.satisfied == (q >= condition.margin - tol)
    # met, or reported: slack > 0, or the solves' cap (the linearisation inexact there)
    assert (record.satisfied or record.slack > 1e-6
            or record.linearisations >= condition.max_linearisations)
    # the linearised row holds at the solution (up to the solver's tolerance)
    assert record.model_value + record.slack >= condition.margin - 10 * tol
    return q


def test_an_active_condition_is_met_or_its_slack_reported(neural, named_mode_checkpoint):
    """Single solves at three starts with the margin halfway between the plain MPC's Q and the
    best Q of a grid over the control box (active and reachable), and at one start 0.05 above
    the grid's best (unreachable): each record is checked by ``_check_record``; the condition
    raises Q above the plain MPC's, and the unreachable one reports its slack. (Interpreted
    NLPs: the margin is a constant of the NLP, and a compiled one costs a C build each.)"""
    from dgshield.plugins.value_constrained import ValueCondition
    from planners import MPCConfig, PlannerPolicy
    from planners.intersection import opponent_stage_parameters

    game = registry.make_value_source("deception-game", neural).value_function
    z = neural.sample_initial(7, range(3))
    P = opponent_stage_parameters(neural, z, 20, "map-constant-velocity")
    x0 = neural.dynamics.split(z.physical)[0]
    config = MPCConfig(compiled=False)
    tol = config.constraint_tolerance
    plain = PlannerPolicy("mpc", config=config).build(neural)

    def solve(i, margin):
        planner = PlannerPolicy("mpc", config=config, first_step=ValueCondition(
            margin=margin, margin_offset=0.0)).build(neural)
        condition = planner.first_step
        result = planner.plan(x0[i], parameters=P[i],
                              constraint_parameters=condition.parameters(z[i:i + 1])[0])
        return _check_record(game, z[i:i + 1], result, condition, tol), result.value_constraint

    for i in range(3):
        zi = z[i:i + 1]
        q_plain = float(game.q_value(zi, plain.plan(x0[i], parameters=P[i]).u0[None])[0])
        best = _grid_best(game, zi, neural)
        assert best > q_plain + 1e-3  # room for the condition to be active and reachable
        q, _ = solve(i, 0.5 * (q_plain + best))
        assert q > q_plain
    _, record = solve(0, _grid_best(game, z[0:1], neural) + 0.05)
    # reported: slack of the linearised row > 0 (the row's slack, not the true gap)
    assert not record.satisfied and record.slack > 1e-6
    assert record.value < record.margin - 0.04


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_mpc_vc_runs_in_the_simulator(neural, named_mode_checkpoint, compiled):
    """Two short closed-loop trials against the learned adversary: finite controls inside the
    box, a plan record with solve statuses on every call, the value monitor's shield. (By
    default the interpreted NLP; the compiled one, the registry's default, is the same problem
    and costs a C build on a fresh cache, about 30 s: slow.)"""
    from planners import MPCConfig

    ego = registry.make_ego("mpc-vc", neural, config=MPCConfig(compiled=compiled))
    opp = registry.make_opponent("belief-adversary", neural)
    records = []

    def collect(step):
        records.extend(p.value_constraint for p in ego.nominal.last_plans() if p is not None)

    result = simulate(neural, ego, opp, seed=5, trials=range(2), on_step=collect)
    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    for i in range(2):
        u = result.ego_controls[i, :result.active_steps[i]]
        assert u.shape[0] > 0 and np.all(np.isfinite(u))
        assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))
    assert records and all(r is not None and r.statuses for r in records)
    assert all(set(r.statuses) <= STATUSES for r in records)
    stats = ego.nominal.statistics()
    assert stats["calls"] == int(result.active_steps.sum())
    assert "value_constraint" in stats
    assert ego.shield.describe()["config"]["monitor"] == "value"

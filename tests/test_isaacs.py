"""ISAACS trainer parts: configs, networks (numpy == torch, hand gradient), replay, the lock-step
environment (each of the authors' bugs fixed on purpose), the Bellman target, the checkpoint
metadata checks, the baselines' modified beliefs and the loaded policies' protocols."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

import games
from games.joint import JointDynamics, JointState
from learned_values.isaacs import checkpoint, config
from learned_values.isaacs.networks import (
    GaussianActor,
    Normalizer,
    TwinCritic,
    numpy_actor,
    numpy_critic,
)
from learned_values.isaacs.policies import (
    ContingencyEgo,
    LearnedGame,
    contingency_belief,
    map_belief,
)
from learned_values.isaacs.replay import Batch, ReplayBuffer
from learned_values.isaacs.trainer import Learner, Trainer, normalizer_from_starts
from learned_values.isaacs.vec_env import VecEnv, observe, sample_starts


def tiny_config(scenario: str = "crossing-18d", game: str = "deception", **over):
    cfg = config.preset(scenario, game, "smoke")
    net = config.NetworkConfig(actor_hidden=(16, 16), critic_hidden=(16, 16))
    return dataclasses.replace(cfg, network=net, **over)


# --- configs -----------------------------------------------------------------------------------

@pytest.mark.parametrize("make, match", [
    (lambda: config.SACConfig(gamma=1.0), "gamma"),
    (lambda: config.SACConfig(tau=0.0), "tau"),
    (lambda: config.SACConfig(batch_size=0), "batch_size"),
    (lambda: config.SACConfig(critic_lr=0.0), "critic_lr"),
    (lambda: config.SACConfig(grad_clip=-1.0), "grad_clip"),
    (lambda: config.SACConfig(optimizer="sgd"), "optimizer"),
    (lambda: config.NetworkConfig(actor_hidden=()), "actor_hidden"),
    (lambda: config.NetworkConfig(log_std_bounds=(1.0, -1.0)), "log_std_bounds"),
    (lambda: config.PhaseConfig(kind="warmup", env_steps=1), "kind"),
    (lambda: config.PhaseConfig(kind="joint", env_steps=-1), "env_steps"),
    (lambda: config.PhaseConfig(kind="joint", env_steps=1, actor_period=0), "actor_period"),
    (lambda: config.GameConfig(scenario="crossing-18d", game="map"), "game"),
    (lambda: config.GameConfig(scenario="crossing-18d", timeout_steps=0), "timeout_steps"),
    (lambda: config.GameConfig(scenario="crossing-18d", distributions=(("demo", 0.0),)),
     "weights"),
    (lambda: config.LeaderboardConfig(eval_states=0), "eval_states"),
    (lambda: config.LeaderboardConfig(ego_rule="fast"), "ego_rule"),
    (lambda: config.LeaderboardConfig(max_failure=1.0), "max_failure"),
    (lambda: config.LeaderboardConfig(eval_steps=50, progress_steps=51), "progress_steps"),
    (lambda: dataclasses.replace(tiny_config(), phases=()), "phases"),
    (lambda: dataclasses.replace(tiny_config(), replay_capacity=4), "replay_capacity"),
    (lambda: config.preset("crossing-99d"), "scenario"),
    (lambda: config.GameConfig(scenario="crossing-18d", thresholds=(0.5, 1.0)), "thresholds"),
    (lambda: config.preset("crossing-18d", budget="huge"), "budget"),
])
def test_config_validation(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_config_round_trip_through_json():
    import json

    cfg = config.preset("crossing-18d", "robust", "full", seed=3)
    back = config.config_from_dict(json.loads(json.dumps(config.config_to_dict(cfg))))
    assert back == cfg


def test_recorded_configs_without_an_optimizer_read_as_foreach():
    """Runs recorded before ``sac.optimizer`` existed ran the foreach AdamW; reading their
    config must say so, so that their command regenerates them."""
    cfg = config.preset("crossing-18d", "deception", "full", seed=0)
    assert cfg.sac.optimizer == "fused"
    record = config.config_to_dict(cfg)
    del record["sac"]["optimizer"]
    assert config.config_from_dict(record).sac.optimizer == "foreach"


@pytest.mark.parametrize("kernel", ["fused", "foreach"])
def test_learner_optimisers_use_the_configured_kernel_and_agree(kernel):
    """Both AdamW kernels are the same algorithm: one step from equal weights and gradients
    gives the same weights (to float32 rounding)."""
    from learned_values.isaacs.sac import _adamw

    scenario = games.scenario("crossing-18d")
    cfg = dataclasses.replace(tiny_config(), sac=config.SACConfig(optimizer=kernel))
    lrn = _learner(scenario, cfg)
    for opt in (lrn.critic_opt, lrn.ego_opt, lrn.opponent_opt):
        assert opt.defaults[kernel] is True
    other = "foreach" if kernel == "fused" else "fused"
    twin = copy.deepcopy(lrn.ego)
    opt_a, opt_b = lrn.ego_opt, _adamw(twin, cfg.sac.actor_lr, config.SACConfig(optimizer=other))
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        for p, q in zip(lrn.ego.parameters(), twin.parameters(), strict=True):
            p.grad = torch.randn(p.shape, generator=gen)
            q.grad = p.grad.clone()
        opt_a.step()
        opt_b.step()
    for p, q in zip(lrn.ego.parameters(), twin.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)


def test_temperature_gradient_by_hand_equals_autograd():
    from learned_values.isaacs.trainer import Learner

    gen = torch.Generator().manual_seed(3)
    log_prob = torch.randn(128, generator=gen) * 2.0
    log_alpha = torch.tensor(-4.0, requires_grad=True)
    (-(log_alpha * (log_prob - 2)).mean()).backward()
    torch.testing.assert_close(Learner.alpha_gradient(log_prob, 2), log_alpha.grad)


# --- networks -------------------------------------------------------------------------------------

def _nets(obs_dim=5, seed=0):
    torch.manual_seed(seed)
    norm = Normalizer(np.linspace(-1, 1, obs_dim), np.full(obs_dim, 2.0))
    actor = GaussianActor(obs_dim, [-6.0, -2.5], [4.0, 2.5], (32, 32), norm)
    critic = TwinCritic(obs_dim, ([-6.0, -2.5], [4.0, 2.5]), ([-0.75, -8.0], [0.75, 2.0]),
                        (32, 32), norm, generator=torch.Generator().manual_seed(seed))
    return actor, critic


def test_twin_critics_are_initialised_independently_and_stay_apart():
    _, critic = _nets()
    for w in critic.weights:
        assert not torch.equal(w[0], w[1])
    opt = torch.optim.AdamW(critic.parameters(), lr=1e-2)
    obs, u_e, u_o = torch.randn(64, 5), torch.zeros(64, 2), torch.zeros(64, 2)
    for _ in range(5):
        loss = ((critic(obs, u_e, u_o) - 1.0) ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    q = critic(obs, u_e, u_o)
    assert not torch.allclose(q[0], q[1])


def test_actor_samples_lie_in_the_box_and_log_prob_is_finite():
    actor, _ = _nets()
    obs = torch.randn(500, 5) * 50
    a, logp = actor.sample(obs)
    assert torch.all(a[:, 0] >= -6) and torch.all(a[:, 0] <= 4)
    assert torch.all(a[:, 1].abs() <= 2.5)
    assert torch.all(torch.isfinite(logp))


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    """1-D check: density of a = mid + half tanh(x), x ~ N(mu, sigma), by the Jacobian."""
    actor, _ = _nets()
    obs = torch.randn(3, 5)
    torch.manual_seed(1)
    a, logp = actor.sample(obs)
    mu, log_std = actor._head(obs)
    pre = torch.atanh(((a - actor.mid) / actor.half_range).clamp(-1 + 1e-6, 1 - 1e-6))
    normal = torch.distributions.Normal(mu, log_std.exp())
    expected = (normal.log_prob(pre) - torch.log(actor.half_range * (1 - torch.tanh(pre) ** 2))
                ).sum(-1)
    assert torch.allclose(logp, expected, atol=1e-3)


def test_numpy_inference_equals_torch():
    actor, critic = _nets()
    obs = np.random.default_rng(0).standard_normal((7, 5))
    u_e = np.random.default_rng(1).uniform([-6, -2.5], [4, 2.5], (7, 2))
    u_o = np.random.default_rng(2).uniform([-0.75, -8], [0.75, 2], (7, 2))
    t = lambda a: torch.from_numpy(a.astype(np.float32))  # noqa: E731
    with torch.no_grad():
        ref_a = actor.deterministic(t(obs)).numpy()
        ref_q = critic(t(obs), t(u_e), t(u_o)).numpy()
    np.testing.assert_allclose(numpy_actor(actor)(obs), ref_a, atol=1e-5)
    np.testing.assert_allclose(numpy_critic(critic).twins(obs, u_e, u_o), ref_q, atol=1e-5)
    # the batch-1 paths (normalisation folded into the first layer) give the same numbers
    npa, npc = numpy_actor(actor), numpy_critic(critic)
    for k in range(7):
        np.testing.assert_allclose(npa.single(obs[k]), ref_a[k], atol=1e-5)
        assert npc.q_single(obs[k], u_e[k], u_o[k]) == pytest.approx(ref_q[:, k].min(), abs=1e-5)


def test_hand_gradient_equals_finite_differences():
    _, critic = _nets()
    npc = numpy_critic(critic, dtype=np.float64)
    rng = np.random.default_rng(3)
    obs = rng.standard_normal((6, 5))
    u_e = rng.uniform([-6, -2.5], [4, 2.5], (6, 2))
    u_o = rng.uniform([-0.75, -8], [0.75, 2], (6, 2))
    q, grad = npc.q_and_input_gradient(obs, u_e, u_o)
    np.testing.assert_allclose(q, npc.q(obs, u_e, u_o))
    h = 1e-6
    for k in range(2):
        du = np.zeros(2)
        du[k] = h
        fd = (npc.q(obs, u_e + du, u_o) - npc.q(obs, u_e - du, u_o)) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, atol=1e-5)


# --- replay ---------------------------------------------------------------------------------------

def test_replay_is_fifo_and_samples_stored_rows():
    buf = ReplayBuffer(5, 1, 1, 1)
    for i in range(7):
        buf.add(np.array([[i]]), np.array([[i]]), np.array([[i]]), np.array([i]),
                np.array([[i]]), np.array([0]))
    assert len(buf) == 5
    assert sorted(buf.obs[:, 0].tolist()) == [2, 3, 4, 5, 6]
    batch = buf.sample(np.random.default_rng(0), 50)
    assert set(batch.obs[:, 0].tolist()) <= {2, 3, 4, 5, 6}
    assert torch.equal(batch.obs, batch.margin_next[:, None])
    with pytest.raises(ValueError, match="at most"):
        buf.add(*(np.zeros((6, 1)),) * 3, np.zeros(6), np.zeros((6, 1)), np.zeros(6))


# --- environment (authors' bugs fixed) -----------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _CountingUpdater:
    inner: object
    calls: list

    @property
    def space(self):
        return self.inner.space

    def update(self, belief, state, action):
        self.calls.append(state.shape[0])
        return self.inner.update(belief, state, action)


def test_belief_updated_once_per_step_even_when_bounds_split_the_step(crossing18d):
    calls: list = []
    game = crossing18d.game
    spy = dataclasses.replace(crossing18d, game=JointDynamics(game.physical, game.space,
                                                              _CountingUpdater(game.updater,
                                                                               calls)))
    env = VecEnv(spy, config.GameConfig(scenario="crossing-18d"), 8, seed=0)
    u_e = np.tile([4.0, 2.5], (8, 1))  # hits the steering bound within the step: a split step
    for _ in range(3):
        env.step(u_e, np.zeros((8, 2)))
    assert calls == [8, 8, 8]


def test_deception_game_projects_and_robust_game_does_not(crossing18d):
    u_o = np.tile([0.75, -8.0], (16, 1))  # fastest segway move
    for name, projected in (("deception", True), ("robust", False)):
        env = VecEnv(crossing18d, config.GameConfig(scenario="crossing-18d", game=name), 16, 1)
        z = env.z.copy()
        bound = crossing18d.hypotheses.inferred_bound(z.physical, z.belief)
        res = env.step(np.zeros((16, 2)), u_o)
        moved = (res.obs_next[:, 5:7] - z.physical[:, 5:7]) / crossing18d.dt
        want = bound.project(u_o) if projected else u_o
        np.testing.assert_allclose(moved, want, atol=1e-9)
        if projected:
            assert np.all(bound.contains(moved, tol=1e-7))


def test_timeouts_are_truncations_not_terminal(crossing5d):
    env = VecEnv(crossing5d, config.GameConfig(scenario="crossing-5d", timeout_steps=1), 32, 0)
    res = env.step(np.zeros((32, 2)), np.zeros((32, 1)))
    assert np.all(res.terminal == (res.failed | res.completed))
    assert np.all(res.truncated == ~res.terminal)
    assert res.truncated.any()
    assert np.all(env.steps == 0)  # everything was reset


def test_starts_are_safe_and_follow_the_mixture(crossing18d):
    rng = np.random.default_rng(0)
    z = sample_starts(crossing18d, (("demo", 1.0), ("notebook", 1.0)), rng, 400)
    assert np.all(crossing18d.margins.failure(z.physical) >= 0)
    notebook = np.all(z.physical == [24.0, 4.0, 12.0, 0.0, 0.0, 82.5, 19.0], axis=1)
    assert 120 < notebook.sum() < 280


def test_opponent_warmup_samples_the_opponent_box(crossing18d):
    cfg = tiny_config()
    learner_cfg = cfg
    trainer = _trainer(crossing18d, learner_cfg)
    phase = learner_cfg.phases[1]
    assert phase.kind == "pretrain-opponent" and phase.warmup_steps > 0
    samples = np.concatenate([trainer._actions(phase)[1] for _ in range(200)])
    opp = crossing18d.dynamics.opponent
    lo, hi = opp.control_lower, opp.control_upper
    assert np.all(samples >= lo) and np.all(samples <= hi)
    assert samples[:, 1].min() < -7.0 and samples[:, 1].max() > 1.0  # beyond the ego's box
    assert samples[:, 0].min() > -0.76


def _trainer(scenario, cfg, tmp=None):
    import tempfile

    out = tmp if tmp is not None else tempfile.mkdtemp()
    return Trainer(scenario, cfg, out, progress=False, tensorboard=False)


# --- Bellman target ------------------------------------------------------------------------------

def _learner(scenario, cfg):
    return Learner(scenario, cfg, *normalizer_from_starts(scenario, cfg, 500))


def _constant_target_learner(scenario, mode, constant=0.5):
    cfg = tiny_config("crossing-5d")
    cfg = dataclasses.replace(cfg, game=dataclasses.replace(cfg.game, mode=mode))
    lrn = _learner(scenario, cfg)
    with torch.no_grad():  # make the target critic a constant (zero weights, last bias)
        for w, b in zip(lrn.critic_target.weights, lrn.critic_target.biases, strict=True):
            w.zero_()
            b.zero_()
        lrn.critic_target.biases[-1].fill_(constant)
    return lrn, cfg.sac.gamma


def test_reach_avoid_target_by_hand(crossing5d):
    lrn, gamma = _constant_target_learner(crossing5d, "reach-avoid", -0.4)
    lrn.cfg = dataclasses.replace(lrn.cfg, game=dataclasses.replace(lrn.cfg.game,
                                                                      target_floor=None))
    g = torch.tensor([1.0, 1.0, 0.3, -0.2, 1.0])
    l = torch.tensor([-1.0, 0.5, -5.0, 0.1, 0.2])  # -5 is clipped to -2
    terminal = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0])
    obs = torch.zeros(5, 5)
    y = lrn.bellman_target(Batch(obs, torch.zeros(5, 2), torch.zeros(5, 1), g, obs, terminal, l))
    expected = torch.tensor([
        (1 - gamma) * -1.0 + gamma * min(1.0, max(-1.0, -0.4)),
        (1 - gamma) * 0.5 + gamma * min(1.0, max(0.5, -0.4)),
        (1 - gamma) * -2.0 + gamma * min(0.3, max(-2.0, -0.4)),
        -0.2, 0.2])
    assert torch.allclose(y, expected, atol=1e-6)


def test_reach_avoid_target_floor_clips_only_the_approach(crossing5d):
    """target_floor: l is clipped to [-floor, target_clip]; a reached target keeps its value."""
    lrn, gamma = _constant_target_learner(crossing5d, "reach-avoid", 0.3)
    lrn.cfg = dataclasses.replace(lrn.cfg, game=dataclasses.replace(lrn.cfg.game,
                                                                      target_floor=0.05))
    assert lrn.cfg.game.target_range == (-0.05, 2.0)
    g = torch.tensor([1.0, 1.0, 1.0])
    l = torch.tensor([-40.0, 0.4, 5.0])
    terminal = torch.tensor([0.0, 1.0, 1.0])
    obs = torch.zeros(3, 5)
    y = lrn.bellman_target(Batch(obs, torch.zeros(3, 2), torch.zeros(3, 1), g, obs, terminal, l))
    expected = torch.tensor([(1 - gamma) * -0.05 + gamma * min(1.0, max(-0.05, 0.3)), 0.4, 1.0])
    assert torch.allclose(y, expected, atol=1e-6)
    with pytest.raises(ValueError, match="target_floor"):
        dataclasses.replace(lrn.cfg.game, target_floor=0.0)


def test_bellman_target_terminal_bootstrap_and_cap(crossing5d):
    lrn, gamma = _constant_target_learner(crossing5d, "avoid")
    g = torch.tensor([1.0, 0.2, -0.3, 1.0])
    terminal = torch.tensor([0.0, 0.0, 1.0, 1.0])
    obs = torch.zeros(4, 5)
    batch = Batch(obs, torch.zeros(4, 2), torch.zeros(4, 1), g, obs, terminal)
    y = lrn.bellman_target(batch)
    expected = torch.tensor([(1 - gamma) * 1.0 + gamma * 0.5,  # bootstrapped, Q' < g'
                             (1 - gamma) * 0.2 + gamma * 0.2,  # capped by g' < Q'
                             -0.3, 1.0])  # terminal: g'
    assert torch.allclose(y, expected, atol=1e-6)


@pytest.mark.slow
def test_critic_converges_to_a_constant_margin(crossing5d):
    """Analytic fixed point: with g' = c on every (non-terminal) transition, Q = c."""
    cfg = tiny_config("crossing-5d")
    cfg = dataclasses.replace(cfg, game=dataclasses.replace(cfg.game, mode="avoid"),
                              sac=config.SACConfig(gamma=0.5, critic_lr=1e-3, tau=0.2,
                                                   weight_decay=0.0,
                                                   target_period=1))
    torch.manual_seed(0)
    lrn = _learner(crossing5d, cfg)
    rng = np.random.default_rng(0)
    n = 512
    obs = torch.from_numpy(rng.uniform(-1, 1, (n, 5)).astype(np.float32)) * 10 + 50
    u_e = torch.from_numpy(rng.uniform([-6, -2], [4, 2], (n, 2)).astype(np.float32))
    u_o = torch.from_numpy(rng.uniform(-8, 2, (n, 1)).astype(np.float32))
    batch = Batch(obs, u_e, u_o, torch.full((n,), 0.7), obs, torch.zeros(n))
    for _ in range(1000):
        lrn.critic_step(batch)
    q = lrn.critic(obs, batch.u_ego, batch.u_opponent).detach()
    assert abs(float(q.mean()) - 0.7) < 0.02
    assert float((q - 0.7).abs().max()) < 0.15


# --- checkpoints ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_artifact(tmp_path_factory):
    scenario = games.scenario("crossing-18d")
    cfg = tiny_config()
    lrn = _learner(scenario, cfg)
    path = tmp_path_factory.mktemp("ckpt") / "m.safetensors"
    checkpoint.save_artifact(path, scenario, cfg, lrn.ego, lrn.opponent, lrn.critic,
                             steps={"env_steps": 0})
    return path, lrn


def test_checkpoint_round_trip(tiny_artifact, crossing18d):
    path, lrn = tiny_artifact
    art = checkpoint.load_artifact(path, crossing18d)
    z = crossing18d.sample_initial(0, range(5))
    obs = torch.from_numpy(observe(crossing18d, "deception", z).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(art.ego.deterministic(obs), lrn.ego.deterministic(obs))
        u = art.ego.deterministic(obs)
        assert torch.equal(art.critic(obs, u, u), lrn.critic(obs, u, u))
    meta = art.metadata
    assert meta["scenario"] == "crossing-18d" and meta["game"] == "deception"
    assert meta["thresholds"] == {"type": 0.4995, "goal": 0.111}
    assert meta["observation_names"] == list(crossing18d.observation_names)
    assert set(meta["versions"]) >= {"torch", "numpy", "safetensors", "python"}
    assert art.config == tiny_config()


@pytest.mark.parametrize("scenario, game, match", [
    (lambda: games.scenario("crossing-5d"), None, "scenario"),
    (lambda: games.scenarios.crossing18d.make(type_threshold=0.3), None, "thresholds"),
    (lambda: games.scenario("crossing-18d"), "robust", "game"),
])
def test_checkpoint_refuses_mismatches(tiny_artifact, scenario, game, match):
    path, _ = tiny_artifact
    with pytest.raises(ValueError, match=match):
        checkpoint.load_artifact(path, scenario(), game=game)


def test_other_thresholds_travel_from_the_config_to_the_checkpoint(tmp_path):
    """A run for other belief thresholds (``dgshield train --thresholds``; here the paper's
    designer epsilon, the default being the calibrated one) records them in its config and
    checkpoint; loading then asks for a scenario built with them. The robust game,
    which no threshold enters, loads either way."""
    from learned_values.isaacs import Trainer

    default = games.scenario("crossing-18d")
    designer = default.with_thresholds([0.2, 0.05])
    cfg = tiny_config()
    cfg = dataclasses.replace(cfg, game=dataclasses.replace(cfg.game, thresholds=(0.2, 0.05)))
    with pytest.raises(ValueError, match="thresholds"):
        Trainer(default, cfg, tmp_path / "run", progress=False, tensorboard=False)
    assert config.config_from_dict(config.config_to_dict(cfg)) == cfg
    for game in ("deception", "robust"):
        g_cfg = tiny_config("crossing-18d", game)
        g_cfg = dataclasses.replace(g_cfg, game=dataclasses.replace(g_cfg.game,
                                                                    thresholds=(0.2, 0.05)))
        lrn = _learner(designer, g_cfg)
        path = tmp_path / f"{game}.safetensors"
        checkpoint.save_artifact(path, designer, g_cfg, lrn.ego, lrn.opponent, lrn.critic,
                                 steps={"env_steps": 0})
        meta = checkpoint.read_metadata(path)
        assert meta["thresholds"] == {"type": 0.2, "goal": 0.05}
        assert meta["config"]["game"]["thresholds"] == [0.2, 0.05]
        assert checkpoint.load_artifact(path, designer).config == g_cfg
        if game == "deception":
            with pytest.raises(ValueError, match="thresholds"):
                checkpoint.load_artifact(path, default)
        else:
            checkpoint.load_artifact(path, default)


def test_registry_loads_a_checkpoint_for_the_scenario_thresholds(tmp_path, monkeypatch):
    """The registry's learned egos, opponents and value sources load an override checkpoint
    trained for other thresholds on the scenario built with them, and refuse it on the default
    scenario (the robust game, which no threshold enters, serves both)."""
    from dgshield import registry
    from learned_values.isaacs import policies

    default = games.scenario("crossing-18d")
    designer = default.with_thresholds([0.2, 0.05])
    cfg = tiny_config()
    cfg = dataclasses.replace(cfg, game=dataclasses.replace(cfg.game, thresholds=(0.2, 0.05)))
    lrn = _learner(designer, cfg)
    path = tmp_path / "cal.safetensors"
    checkpoint.save_artifact(path, designer, cfg, lrn.ego, lrn.opponent, lrn.critic,
                             steps={"env_steps": 0})
    monkeypatch.setenv(policies.CHECKPOINTS_ENV, f"crossing-18d/deception-game={path}")
    z = designer.sample_initial(0, range(3))
    obs = torch.from_numpy(observe(designer, "deception", z).astype(np.float32))
    with torch.no_grad():
        expected = lrn.ego.deterministic(obs).numpy()
    ego = registry.make_ego("deception-game", designer)
    ego.reset(designer, z, 3, 0)
    np.testing.assert_allclose(ego.act(z, 0), expected, rtol=1e-5, atol=1e-6)
    registry.make_ego("contingency", designer)
    registry.make_value_source("deception-game", designer)
    with pytest.raises(ValueError, match="thresholds"):
        registry.make_ego("deception-game", default)


@pytest.mark.parametrize("text, match", [("0.5", "2 values"), ("0.5,x", "numbers"),
                                         ("0.5,1.5", "in \\(0, 1\\)")])
def test_thresholds_option_refuses_bad_input(text, match):
    from dgshield.commands.scenario_options import apply_thresholds

    with pytest.raises(ValueError, match=match):
        apply_thresholds(games.scenario("crossing-18d"), text)


def test_thresholds_option_builds_the_scenario():
    from dgshield.commands.scenario_options import apply_thresholds

    base = games.scenario("crossing-18d")
    assert apply_thresholds(base, None) is base
    got = apply_thresholds(base, "0.2,0.05")
    assert [f.threshold for f in got.hypotheses.families] == [0.2, 0.05]


def test_checkpoint_refuses_foreign_files(tmp_path, crossing18d):
    from safetensors.torch import save_file

    path = tmp_path / "x.safetensors"
    save_file({"a": torch.zeros(1)}, str(path), metadata={"format": "other"})
    with pytest.raises(ValueError, match="format"):
        checkpoint.load_artifact(path, crossing18d)
    with pytest.raises(FileNotFoundError):
        checkpoint.load_artifact(tmp_path / "missing.safetensors", crossing18d)


def test_checkpoint_override_replaces_the_bundled_file_by_name(tiny_artifact, crossing18d,
                                                               monkeypatch):
    """``DGSHIELD_CHECKPOINTS`` puts one's own checkpoint under a bundled name: ``load`` by name,
    the registry's egos / value source and ``dgshield table2 --checkpoint`` then use it; its
    metadata is checked for the name's game."""
    import os

    from dgshield import registry
    from dgshield.commands import table2
    from learned_values.isaacs import policies

    path, lrn = tiny_artifact
    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    bundled = policies.checkpoint_path("crossing-18d", "deception-game")
    assert bundled == policies.bundled_path("crossing-18d", "deception")
    monkeypatch.setenv(policies.CHECKPOINTS_ENV, f"crossing-18d/deception-game={path}")
    assert policies.checkpoint_path("crossing-18d", "deception") == path.resolve()
    z = crossing18d.sample_initial(0, range(4))
    lg = policies.load("crossing-18d/deception-game")
    obs = torch.from_numpy(observe(crossing18d, "deception", z).astype(np.float32))
    with torch.no_grad():
        expected = lrn.ego.deterministic(obs).numpy()
    np.testing.assert_allclose(lg.control(z), expected, rtol=1e-5, atol=1e-6)
    source = registry.make_value_source("deception-game", crossing18d)
    np.testing.assert_allclose(source.fallback.control(z), expected, rtol=1e-5, atol=1e-6)
    # the robust name still reads the bundled robust file
    assert policies.checkpoint_path("crossing-18d", "robust") == policies.bundled_path(
        "crossing-18d", "robust")
    # a deception-game checkpoint under the robust name is refused by its metadata
    monkeypatch.setenv(policies.CHECKPOINTS_ENV, f"crossing-18d/robust={path}")
    with pytest.raises(ValueError, match="game"):
        policies.load("crossing-18d/robust")
    # the CLI helper merges into the environment and checks names and files
    monkeypatch.delenv(policies.CHECKPOINTS_ENV)
    table2.use_checkpoints([f"crossing-18d/deception-game={path}"])
    assert os.environ[policies.CHECKPOINTS_ENV] == f"crossing-18d/deception={path.resolve()}"
    with pytest.raises(ValueError, match="crossing-18d name"):
        table2.use_checkpoints([f"crossing-5d/deception-game={path}"])


@pytest.mark.parametrize("text, match", [
    ("crossing-18d/deception-game", "NAME=PATH"),
    ("crossing-18d/deception-game=", "NAME=PATH"),
    ("crossing-18d=x.safetensors", "scenario>/<game"),
    ("crossing-18d/lane-keep=x.safetensors", "game"),
    ("crossing-18d/deception-game=missing.safetensors", "existing .safetensors"),
])
def test_checkpoint_override_refuses_malformed_entries(text, match):
    from learned_values.isaacs.policies import checkpoint_overrides

    with pytest.raises(ValueError, match=match):
        checkpoint_overrides(text)


def test_checkpoint_override_refuses_a_name_twice(tiny_artifact):
    import os

    from learned_values.isaacs.policies import checkpoint_overrides

    path, _ = tiny_artifact
    text = os.pathsep.join([f"crossing-18d/deception-game={path}",
                            f"crossing-18d/deception={path}"])
    with pytest.raises(ValueError, match="once"):
        checkpoint_overrides(text)


# --- policies -------------------------------------------------------------------------------------

def test_the_opponent_memo_is_transparent(tiny_artifact, crossing18d):
    """The last opponent batch is reused only for equal observations; a fresh game (no memo)
    gives the same numbers, and ``action`` returns a writable copy."""
    path, _ = tiny_artifact
    art = checkpoint.load_artifact(path, crossing18d)
    lg = LearnedGame(art, crossing18d)
    z = crossing18d.sample_initial(0, range(6))
    u = lg.control(z)
    q = lg.q_value(z, u)
    a = lg.action(z, u)  # same observations: from the memo
    np.testing.assert_array_equal(a, LearnedGame(art, crossing18d).action(z, u))
    a[:] = 1e3  # the caller's copy; the memo is not changed
    np.testing.assert_array_equal(lg.q_value(z, u), q)
    z2 = JointState(z.physical + 0.5, z.belief)
    np.testing.assert_array_equal(lg.q_value(z2, u), LearnedGame(art, crossing18d).q_value(z2, u))
    np.testing.assert_array_equal(lg.action(z[:3], u[:3]),
                                  LearnedGame(art, crossing18d).action(z[:3], u[:3]))


def test_learned_game_implements_the_shield_protocols(tiny_artifact, crossing18d):
    from shield.protocols import Adversary, DifferentiableValue, FallbackPolicy, ValueFunction

    path, _ = tiny_artifact
    lg = LearnedGame(checkpoint.load_artifact(path, crossing18d), crossing18d)
    for proto in (ValueFunction, DifferentiableValue, FallbackPolicy, Adversary):
        assert isinstance(lg, proto)
    z = crossing18d.sample_initial(0, range(4))
    u = lg.control(z)
    assert u.shape == (4, 2) and u.dtype == np.float64
    np.testing.assert_allclose(lg.value(z), lg.q_value(z, u))
    q, grad = lg.q_value_and_gradient(z, u)
    np.testing.assert_allclose(q, lg.q_value(z, u))
    assert grad.shape == (4, 2)
    a = lg.action(z, u)
    opp = crossing18d.dynamics.opponent
    assert np.all(a >= opp.control_lower) and np.all(a <= opp.control_upper)
    with pytest.raises(ValueError, match="ego_control"):
        lg.q_value(z, u[:2])
    # the batch-1 fast paths used by Shield.filter_single agree with the batched ones
    q_nom = lg.q_value(z, u)
    for k in range(4):
        np.testing.assert_allclose(lg.control_single(z.physical[k], z.belief[k]), u[k],
                                   atol=1e-5)
        assert lg.q_value_single(z.physical[k], z.belief[k], u[k]) == pytest.approx(
            q_nom[k], abs=1e-5)
    with pytest.raises(ValueError, match="expected one state"):
        lg.q_value_single(z.physical[:2], z.belief[0], u[0])
    with pytest.raises(ValueError, match="ego_control"):
        lg.q_value_single(z.physical[0], z.belief[0], u[:2])


def test_map_belief_is_one_hot_at_the_argmax(crossing18d):
    b = np.concatenate([[0.3, 0.7], np.full(9, 0.05)])
    b[2 + 4] = 0.6
    out = map_belief(crossing18d, b[None])[0]
    assert out.tolist() == [0, 1] + [0, 0, 0, 0, 1, 0, 0, 0, 0]


def test_contingency_belief_rules_by_hand(crossing18d):
    designer = crossing18d.with_thresholds([0.2, 0.05])  # the thresholds the cases are built on
    uniform_goals = np.full(9, 1 / 9)
    # type: b_P = 0.15 <= 0.2 -> one-hot segway; goals untouched (none <= 0.05)
    b1 = np.concatenate([[0.15, 0.85], uniform_goals])
    # goals: five at 0.02 (<= 0.05) -> dropped and renormalised; type untouched
    goals = np.array([0.02] * 5 + [0.3, 0.3, 0.2, 0.1])
    b2 = np.concatenate([[0.5, 0.5], goals])
    # four low goals: "more than 4" is not met -> nothing pruned
    b3 = np.concatenate([[0.5, 0.5], np.array([0.02] * 4 + [0.46, 0.2, 0.1, 0.1, 0.06])])
    out, pruned = contingency_belief(designer, np.stack([b1, b2, b3]))
    assert pruned.tolist() == [True, True, False]
    np.testing.assert_allclose(out[0], np.concatenate([[0.0, 1.0], uniform_goals]))
    np.testing.assert_allclose(out[1, 2:], [0] * 5 + [0.3 / 0.9, 0.3 / 0.9, 0.2 / 0.9, 0.1 / 0.9])
    np.testing.assert_allclose(out[2], b3)


def test_contingency_ego_switches_between_belief_and_robust(tiny_artifact, crossing18d):
    path, _ = tiny_artifact
    belief = LearnedGame(checkpoint.load_artifact(path, crossing18d), crossing18d)

    class Robust:
        def control(self, z):
            return np.full((z.physical.shape[0], 2), 0.123)

    z = crossing18d.sample_initial(0, range(2))
    z.belief[0, :2] = [0.1, 0.9]
    ego = ContingencyEgo(belief, Robust())
    u = ego.act(z, 0)
    np.testing.assert_allclose(u[1], [0.123, 0.123])
    modified = JointState(z.physical[:1], np.concatenate([[[0.0, 1.0]], z.belief[:1, 2:]], 1))
    np.testing.assert_allclose(u[0], belief.control(modified)[0])


def test_registry_names_on_scenarios_without_a_checkpoint(crossing5d):
    from dgshield.registry import make_ego, make_opponent

    with pytest.raises(ValueError, match="bundled ISAACS"):
        make_opponent("physical-adversary", crossing5d)
    with pytest.raises(ValueError, match="bundled ISAACS"):
        make_ego("deception-game", crossing5d)


@pytest.mark.parametrize("command", ["table2", "compare"])
def test_shield_flags_are_explicit_overrides_of_the_sources_configuration(command):
    """No flag: no override (the value source's own configuration runs); each flag given
    overrides exactly its field; a negative terminal margin switches the terminal check off."""
    from dgshield.cli import build_parser
    from dgshield.commands.compare import shield_overrides

    base = [command] + (["--scenario", "crossing-18d"] if command == "compare" else [])
    assert shield_overrides(build_parser().parse_args(base)) == {}
    args = build_parser().parse_args(base + ["--terminal-margin", "-1", "--horizon", "12"])
    assert shield_overrides(args) == {"terminal_margin": None, "horizon": 12}


def test_a_value_sources_shield_is_the_one_in_its_checkpoint(tiny_artifact, crossing18d,
                                                             tmp_path):
    """One name, one shield: the value source built from a checkpoint carries the configuration
    stored in its metadata; overrides apply on top and are recorded; a checkpoint without one
    gets the documented uncalibrated default, and says so."""
    import shutil

    from dgshield.plugins.learned import learned_value_source, uncalibrated_config
    from shield.core import ShieldConfig

    path, _ = tiny_artifact
    plain = learned_value_source(LearnedGame(checkpoint.load_artifact(path, crossing18d),
                                             crossing18d))
    assert plain.shield_config == uncalibrated_config()
    assert "uncalibrated" in plain.origin["calibration"]
    calibrated = tmp_path / "calibrated.safetensors"
    shutil.copyfile(path, calibrated)
    cfg = ShieldConfig(monitor="rollout", horizon=7, terminal_margin=0.4)
    checkpoint.write_shield_metadata(calibrated, {"config": cfg.to_dict(),
                                                  "calibration": {"seed": 1}})
    source = learned_value_source(LearnedGame(checkpoint.load_artifact(calibrated, crossing18d),
                                              crossing18d))
    assert source.shield_config == cfg
    guard = source.shield(crossing18d)
    record = guard.describe()
    assert guard.config == cfg and record["config_from"] == "value source"
    assert record["calibration"] == {"seed": 1}
    (art,) = record["artifacts"].values()
    assert art["sha256"] == checkpoint.content_hash(calibrated)
    override = source.shield(crossing18d, horizon=3)
    assert override.config.horizon == 3 and override.config.terminal_margin == 0.4
    assert override.describe()["overrides"] == {"horizon": 3}


def test_table2_subsets_and_layout():
    from dgshield.commands import table2
    from dgshield.evaluation import ComparisonRow

    assert table2._subset(None, table2.EGOS, "egos") == list(table2.EGOS)
    assert table2._subset("map, robust", table2.EGOS, "egos") == ["map", "robust"]
    with pytest.raises(ValueError, match="expected a comma-separated subset"):
        table2._subset("map,lane-keep", table2.EGOS, "egos")
    # mpc-vc only on request: not in the default set, accepted by name
    opt = table2.OPTIONAL_EGOS
    assert "mpc-vc" not in table2._subset(None, table2.EGOS, "egos", opt)
    assert table2._subset("mpc,mpc-vc", table2.EGOS, "egos", opt) == ["mpc", "mpc-vc"]
    row = ComparisonRow(scenario="crossing-18d", ego="map", opponent="noisily-rational",
                        trials=10, seed=0, distribution="demo", failure_rate=0.1,
                        completion_rate=0.8, timeout_rate=0.1, incompletion_rate=0.2,
                        completion_time_mean=6.5, completion_time_std=0.25,
                        intervention_rate=0.0, wall_time_s=1.0, ego_time_s=0.5)
    text = table2.format_table2([row], ["map", "robust"], ["noisily-rational"])
    assert "10.0% (20.0%)" in text and "6.50 +- 0.25" in text


def test_preset_mode_override():
    ra = config.preset("crossing-18d", "deception", mode="reach-avoid")
    assert ra.game.mode == "reach-avoid" and ra.game.target_range == (-0.05, 2.0)
    assert config.preset("crossing-18d", "deception").game.mode == "avoid"
    assert config.preset("crossing-5d", mode="avoid").game.target_floor is None
    with pytest.raises(ValueError, match="mode"):
        config.preset("crossing-5d", mode="reach")


def test_authors_budget_has_the_authors_step_counts_and_nothing_else_changes():
    full = config.preset("crossing-18d", "deception")
    authors = config.preset("crossing-18d", "deception", budget="authors")
    assert [p.env_steps for p in authors.phases] == [1_000_000, 1_000_000, 5_000_000]
    assert [p.kind for p in authors.phases] == [p.kind for p in full.phases]
    assert authors.sac == full.sac and authors.game == full.game
    assert authors.leaderboard == full.leaderboard


def test_floor_anchor_only_keeps_collisions_below_safe_stops(crossing5d):
    """floor_anchor_only: the floor clips l' in the anchor only; max(l', Q') and terminals use
    the symmetric clip, so a failure far from the line is worth min(-c, g'), not -floor."""
    lrn, gamma = _constant_target_learner(crossing5d, "reach-avoid", -1.5)
    lrn.cfg = dataclasses.replace(lrn.cfg, game=dataclasses.replace(
        lrn.cfg.game, target_floor=0.05, floor_anchor_only=True))
    g = torch.tensor([1.0, -0.01, 1.0])
    l = torch.tensor([-40.0, -40.0, 0.4])
    terminal = torch.tensor([0.0, 1.0, 1.0])
    obs = torch.zeros(3, 5)
    y = lrn.bellman_target(Batch(obs, torch.zeros(3, 2), torch.zeros(3, 1), g, obs, terminal, l))
    expected = torch.tensor([(1 - gamma) * -0.05 + gamma * min(1.0, max(-2.0, -1.5)),
                             min(-2.0, -0.01), 0.4])
    assert torch.allclose(y, expected, atol=1e-6)
    assert config.preset("crossing-18d", mode="reach-avoid",
                         floor_anchor_only=True).game.reach_range == (-2.0, 2.0)


def test_safe_progress_rule_ranks_admissible_egos_by_progress():
    """Among egos within the failure tolerance of the safest one, the one that reaches the
    target more often wins; an ego outside it ranks below every admissible one, whatever its
    progress; the "safe" rule (every earlier run's) prefers the ego that never fails, however
    rarely it arrives."""
    staller = (1.0, 1.0, 0.1, 0.2)      # worst / mean safe, worst / mean reached
    passer = (0.98, 0.99, 0.8, 0.9)     # 2 % worst-case failures
    gambler = (0.90, 0.95, 0.95, 0.97)  # 10 %
    egos = [staller, passer, gambler]
    best = max(e[0] for e in egos)
    rule = config.LeaderboardConfig(ego_rule="safe-progress", max_failure=0.03)
    ranked = sorted(egos, key=lambda e: rule.ego_key(*e, best), reverse=True)
    assert ranked == [passer, staller, gambler]
    safe = config.LeaderboardConfig()
    assert max(egos, key=lambda e: safe.ego_key(*e, best)) == staller
    # the tolerance is relative to the safest ego compared: without the staller, the gambler is
    # within 0.1 of the passer's worst case and wins on progress
    loose = config.LeaderboardConfig(ego_rule="safe-progress", max_failure=0.1)
    assert max([passer, gambler], key=lambda e: loose.ego_key(*e, 0.98)) == gambler
    strict = config.LeaderboardConfig(ego_rule="safe-progress", max_failure=0.0)
    assert max([passer, gambler], key=lambda e: strict.ego_key(*e, 0.98)) == passer


def test_preset_selection_counts_progress_within_the_tables_time_limit():
    cfg = config.preset("crossing-18d", "deception", "authors", selection="safe-progress")
    assert cfg.leaderboard.ego_rule == "safe-progress" and cfg.leaderboard.progress_steps == 100
    smoke = config.preset("crossing-18d", "deception", "smoke", selection="safe-progress")
    assert smoke.leaderboard.progress_steps == smoke.leaderboard.eval_steps == 20
    assert config.preset("crossing-18d").leaderboard.ego_rule == "safe"


def test_outcomes_count_arrivals_within_the_progress_limit_only(crossing18d):
    """A full-throttle ego against the standing human: the first step at which each start
    fails or arrives, found by a plain loop, gives both rates for every progress limit."""
    from learned_values.isaacs.vec_env import evaluate_outcomes

    sc = crossing18d
    starts = sample_starts(sc, (), np.random.default_rng(3), 8)
    game = config.GameConfig(scenario=sc.name)

    def ego(obs):
        return np.tile([4.0, 0.0], (obs.shape[0], 1))

    # brute force: the first step at which each start reaches the target, or fails
    z, first, fail = starts, np.full(8, -1), np.zeros(8, bool)
    for t in range(200):
        z, _ = sc.game.step_unchecked(z, ego(np.zeros((8, 1))), np.zeros((8, 2)), project=True)
        g, l = sc.margins.failure(z.physical), sc.margins.target(z.physical)
        new = (first < 0) & ~fail
        fail |= new & (g < 0)
        first[new & (g >= 0) & (l >= 0)] = t
        # once finished, later steps do not matter for this check
    for k in (20, 60, 200):
        safe, reached = evaluate_outcomes(sc, game, ego, [None], starts, 200, progress_steps=k)
        assert safe[0] == pytest.approx(1.0 - fail.mean())
        assert reached[0] == pytest.approx(np.mean((first >= 0) & (first < k)))


@pytest.mark.parametrize("damage", ["truncate", "garble-header", "empty"])
def test_a_truncated_or_corrupt_checkpoint_gives_the_librarys_error(tiny_artifact, crossing18d,
                                                                     tmp_path, damage):
    path, _ = tiny_artifact
    data = path.read_bytes()
    bad = tmp_path / f"{damage}.safetensors"
    if damage == "truncate":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "garble-header":
        bad.write_bytes(data[:8] + b"\xff" * 64 + data[72:])
    else:
        bad.write_bytes(b"")
    with pytest.raises(ValueError, match="truncated or corrupt"):
        checkpoint.load_artifact(bad, crossing18d)


def test_shield_metadata_is_written_without_touching_the_tensors(tiny_artifact, crossing18d,
                                                                  tmp_path):
    import shutil

    from safetensors.torch import load_file

    path, _ = tiny_artifact
    copy_path = tmp_path / "m.safetensors"
    shutil.copyfile(path, copy_path)
    record = {"config": {"monitor": "rollout", "horizon": 20}, "calibration": {"seed": 1}}
    checkpoint.write_shield_metadata(copy_path, record)
    assert checkpoint.read_metadata(copy_path)["shield"] == record
    before, after = load_file(str(path)), load_file(str(copy_path))
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert checkpoint.content_hash(copy_path) != checkpoint.content_hash(path)
    with pytest.raises(ValueError, match="config"):
        checkpoint.write_shield_metadata(copy_path, {"calibration": {}})

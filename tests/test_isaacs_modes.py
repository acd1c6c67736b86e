"""The ISAACS trainer on intersection-neural: the mode-network family (families.py), its
observation (the admissible box appended), the adversary's actions inside the inferred bound in
the trainer's own calls, the Bellman backup on the mode critic, a tiny resumable training whose
checkpoint loads into ModeGame and drives one shield decision, the checkpoint's checked
metadata (learning dynamics, network family) and the CLI path."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import games
from games.joint import JointState
from games.scenarios import intersection as ix
from learned_values.isaacs import NetworkConfig, preset
from learned_values.isaacs.config import LeaderboardConfig, PhaseConfig, _phases
from learned_values.isaacs.families import (
    ObservedModeAdversary,
    family_for,
    learning_dynamics,
    mode_layout_of,
    opponent_sample,
)
from learned_values.isaacs.vec_env import observation_names, observe


def tiny_config(seed: int = 0):
    """A few hundred environment steps over the three phases, networks of width 32."""
    cfg = preset("intersection-neural", budget="smoke", seed=seed)
    static = PhaseConfig(kind="pretrain-static", env_steps=128, warmup_steps=64,
                         steps_per_round=64, updates_per_round=3, min_replay=128)
    return dataclasses.replace(
        cfg, phases=(static, *_phases(128, 128, 256, per_round=64, updates=3, warmup=64,
                                      min_replay=128)),
        num_envs=16, replay_capacity=2048,
        network=NetworkConfig(mode_hidden=32, mode_head=(32,)),
        leaderboard=LeaderboardConfig(check_every_rounds=2, eval_states=8, eval_steps=12,
                                      keep_opponents=2, keep_egos=2))


def test_the_family_follows_the_belief_layout(neural):
    assert family_for(neural, "deception") == "mode"
    assert family_for(neural, "robust") == "flat"  # the physical state only: the flat actors
    assert family_for(games.scenario("intersection-neural-free"), "deception") == "mode"
    assert family_for(games.scenario("crossing-18d"), "deception") == "flat"
    assert family_for(games.scenario("crossing-5d"), "deception") == "flat"
    assert mode_layout_of(neural) == ix.mode_layout(6)
    assert mode_layout_of(games.scenario("crossing-18d")) is None


def test_the_observation_carries_the_admissible_box_where_the_game_has_one(neural):
    z = neural.sample_initial(1, range(6))
    obs = observe(neural, "deception", z)
    lo, hi = neural.hypotheses.admissible_box(z.physical, z.belief)
    assert obs.shape == (6, neural.observation_dim + 4)
    np.testing.assert_array_equal(obs[:, :neural.observation_dim], neural.observation(z))
    np.testing.assert_array_equal(obs[:, -4:-2], lo)
    np.testing.assert_array_equal(obs[:, -2:], hi)
    names = observation_names(neural, "deception")
    assert names[-4:] == ("admissible_lower_a", "admissible_lower_delta", "admissible_upper_a",
                          "admissible_upper_delta")
    free = games.scenario("intersection-neural-free")
    zf = free.sample_initial(1, range(3))
    assert observe(free, "deception", zf).shape == (3, free.observation_dim)
    crossing = games.scenario("crossing-18d")
    zc = crossing.sample_initial(0, range(3))
    np.testing.assert_array_equal(observe(crossing, "deception", zc), crossing.observation(zc))


def lane_states(sc, n=24, steps=18):
    """States near the corridors' edges (an opponent steering at full lock, projected), where
    the lane-discipline interval cuts the mode boxes."""
    z = sc.sample_initial(3, range(n))
    rng = np.random.default_rng(0)
    lock = np.where(np.arange(n) % 2 == 0, 0.5, -0.5)
    kept = []
    for step in range(1, steps + 1):
        u_o = np.stack([rng.uniform(-5, 5, n), lock], axis=-1)
        z, _ = sc.game.step(z, np.tile([-5.0, 0.0], (n, 1)), u_o)
        if step % 6 == 0:
            kept.append(z)
    return JointState(np.concatenate([k.physical for k in kept]),
                      np.concatenate([k.belief for k in kept]))


def test_the_trainers_adversary_acts_inside_the_lane_bound(neural):
    """The learner's opponent, called as the trainer calls it (the observation with the
    admissible box, the ego's action), samples inside the inferred bound of intersection-neural;
    reading the wrong columns as the box would leave it on these edge states."""
    from learned_values.isaacs.sac import Learner

    cfg = tiny_config()
    z = lane_states(neural)
    d = len(observation_names(neural, cfg.game))
    lrn = Learner(neural, cfg, np.zeros(d), np.ones(d))
    assert lrn.family == "mode" and isinstance(lrn.opponent, ObservedModeAdversary)
    obs = torch.from_numpy(observe(neural, cfg.game, z).astype(np.float32))
    u_e = torch.from_numpy(np.tile([-5.0, 0.0], (len(obs), 1)).astype(np.float32))
    bound = neural.hypotheses.inferred_bound(z.physical, z.belief)
    torch.manual_seed(0)
    with torch.no_grad():
        for _ in range(5):
            a, log_prob = opponent_sample(lrn.opponent, obs, u_e)
            assert torch.all(torch.isfinite(log_prob))
            assert np.all(bound.contains(a.numpy().astype(np.float64), tol=1e-5))
        det = lrn.opponent.deterministic(obs, u_e).numpy().astype(np.float64)
    assert np.all(bound.contains(det, tol=1e-5))
    # the premise: without the lane interval the bound is larger on some of these rows
    free = neural.hypotheses.with_admissible(None).inferred_bound(z.physical, z.belief)
    lo, hi = neural.hypotheses.admissible_box(z.physical, z.belief)
    assert np.any((free.lower[..., 1] < lo[:, None, 1] - 1e-6) & free.active)


def test_the_bellman_target_on_the_mode_critic(neural):
    """Terminal rows take g'; a bootstrapped row is (1 - gamma) g' + gamma min(g', Qbar') with
    Qbar' computed here from the target twins at the learner's own next actions."""
    from learned_values.isaacs.replay import Batch
    from learned_values.isaacs.sac import Learner

    cfg = tiny_config()
    z = lane_states(neural, n=4, steps=6)
    d = len(observation_names(neural, cfg.game))
    lrn = Learner(neural, cfg, np.zeros(d), np.ones(d))
    obs = torch.from_numpy(observe(neural, cfg.game, z).astype(np.float32))
    b = obs.shape[0]
    g = torch.linspace(-0.5, 2.0, b)
    terminal = (torch.arange(b) % 2 == 0).float()
    batch = Batch(obs, torch.zeros(b, 2), torch.zeros(b, 2), g, obs, terminal, torch.zeros(b))
    torch.manual_seed(5)
    y = lrn.bellman_target(batch, "policy", "policy")
    torch.manual_seed(5)
    with torch.no_grad():
        a_e, _ = lrn.ego.sample(obs)
        a_o, _ = lrn.opponent.sample(obs, a_e)
        q = lrn.critic_target(obs, a_e, a_o).min(dim=0).values
    gamma = cfg.sac.gamma
    want = torch.where(terminal > 0.5, g, (1 - gamma) * g + gamma * torch.minimum(g, q))
    torch.testing.assert_close(y, want)


def test_a_tiny_run_trains_resumes_loads_into_mode_game_and_shields(neural, tmp_path):
    from learned_values.isaacs.checkpoint import (
        load_artifact,
        load_mode_artifact,
        load_mode_game,
        read_metadata,
    )
    from learned_values.isaacs.trainer import Trainer
    from shield.core import Shield
    from shield.reasons import Reason

    cfg = tiny_config()
    out = tmp_path / "run"
    first = Trainer(neural, cfg, out, progress=False, tensorboard=False)
    assert first.run(stop_after_rounds=3) is None
    stopped_at = first.env_steps
    assert 0 < stopped_at < cfg.total_env_steps
    with pytest.raises(ValueError, match="learning dynamics"):  # the kinematic updater
        Trainer(games.scenario("intersection-neural"), cfg, out, progress=False,
                tensorboard=False)
    resumed = Trainer(neural, cfg, out, progress=False, tensorboard=False)
    assert resumed.env_steps == stopped_at
    result = resumed.run()
    assert result is not None and result.env_steps >= cfg.total_env_steps
    assert result.critic_steps > 0 and result.ego_steps > 0 and result.opponent_steps > 0
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert {r["phase"] for r in rows if r["kind"] == "round"} == {0, 1, 2, 3}
    assert all(np.isfinite(r["critic_loss"]) for r in rows if r["kind"] == "round")

    # the same seed without the stop: the same networks, bit for bit
    straight = Trainer(neural, cfg, tmp_path / "straight", progress=False,
                       tensorboard=False).run()
    for name in ("ego", "opponent", "critic"):
        got = getattr(resumed.learner, name).state_dict()
        want = load_mode_artifact(straight.artifact, neural)
        for key, value in getattr(want, name).state_dict().items():
            assert torch.equal(got[key], value), (name, key)

    meta = read_metadata(result.artifact)
    assert meta["network_family"] == "mode" and meta["scenario"] == "intersection-neural"
    assert meta["learning_dynamics"] == learning_dynamics(neural)
    assert meta["learning_dynamics"]["predictor"].endswith("NeuralPredictor")
    assert meta["admissible"] == "RouteCorridorSet"
    assert meta["thresholds"] == {"mode": ix.MODE_THRESHOLD}
    assert meta["config"]["network"]["mode_hidden"] == 32
    art = load_mode_artifact(result.artifact, neural)
    torch.testing.assert_close(art.critic.state_dict(), resumed.learner.critic.state_dict())

    with pytest.raises(ValueError, match="learning_dynamics"):  # another predictor
        load_mode_artifact(result.artifact, games.scenario("intersection-neural"))
    with pytest.raises(ValueError, match="'scenario'"):
        from learned_values.predictor import load_updater

        load_mode_artifact(result.artifact, games.scenario("intersection-neural-free",
                                                           updater=load_updater()))
    with pytest.raises(ValueError, match="network_family"):
        load_artifact(result.artifact, neural)
    with pytest.raises(ValueError, match="mode belief"):
        load_mode_artifact(result.artifact, games.scenario("crossing-18d"))

    game = load_mode_game(result.artifact, neural)
    assert game.trained and game.describe()["trained"] is True
    guard = Shield(neural, fallback=game, value_function=game, adversary=game, monitor="value")
    z = neural.sample_initial(7, range(2))
    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    for nominal in (np.array([1.0, 0.0]), np.array([5.0, 0.7]), np.array([np.nan, 0.0])):
        control, reason, value = guard.filter_single(z.physical[0], z.belief[0], nominal)
        assert np.all(np.isfinite(control)) and np.all((control >= lo) & (control <= hi))
        in_box = bool(np.all((nominal >= lo) & (nominal <= hi)))  # NaN is not
        if in_box:  # the trained value decides: finite, certified or switched
            assert reason in (Reason.CERTIFIED, Reason.SWITCHED) and np.isfinite(value)
            if reason is Reason.CERTIFIED:
                np.testing.assert_array_equal(control, nominal)
        else:
            assert reason is Reason.BAD_NOMINAL
    assert np.all(np.isfinite(game.value(z)))


def test_the_train_command_on_intersection_neural(tmp_path, capsys):
    """The CLI path: the preset, the predictor recorded, a stop (resuming is tested above);
    --predictor is refused on a crossing and a missing file is a clear error."""
    from dgshield.cli import main
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor")
    out = tmp_path / "cli"
    argv = ["train", "--scenario", "intersection-neural", "--budget", "smoke", "--out",
            str(out), "--no-progress", "--no-tensorboard", "--stop-after-rounds", "1"]
    assert main(argv) == 0
    assert "rerun the same command to resume" in capsys.readouterr().out
    recorded = json.loads((out / "learning_dynamics.json").read_text())
    assert recorded["predictor"]["path"] == str(bundled_path())
    assert len(recorded["predictor"]["sha256"]) == 64
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["game"]["scenario"] == "intersection-neural" and cfg["num_envs"] == 8
    capsys.readouterr()
    assert main(["train", "--scenario", "crossing-18d", "--predictor", str(bundled_path()),
                 "--out", str(tmp_path / "x"), "--budget", "smoke"]) == 2
    assert "--predictor: expected it only with" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="predictor checkpoint"):
        main(["train", "--scenario", "intersection-neural", "--predictor",
              str(tmp_path / "none.safetensors"), "--out", str(tmp_path / "y"),
              "--budget", "smoke"])


def test_bundle_is_refused_before_training_where_no_value_source_loads_it(tmp_path, capsys):
    """intersection-neural-free has no value source by name: --bundle fails at once, before a
    round is trained (nothing written in --out)."""
    from dgshield.cli import main
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor")
    out = tmp_path / "free"
    assert main(["train", "--scenario", "intersection-neural-free", "--budget", "smoke",
                 "--out", str(out), "--no-progress", "--no-tensorboard", "--bundle"]) == 2
    assert "--bundle: expected a scenario with a registered" in capsys.readouterr().err
    assert not (out / "config.json").exists()


def test_the_preset_refuses_a_robust_game_on_the_intersection():
    with pytest.raises(ValueError, match="game: expected 'deception'"):
        preset("intersection-neural", "robust")
    cfg = preset("intersection-neural")
    assert [p.kind for p in cfg.phases] == ["pretrain-static", "pretrain-ego",
                                            "pretrain-opponent", "joint"]
    assert [p.kind for p in preset("intersection-neural", budget="smoke").phases][0] == (
        "pretrain-static")
    assert "pretrain-static" not in [p.kind for p in preset("crossing-18d").phases]
    assert cfg.game.timeout_steps == 150 and cfg.game.mode == "avoid"


def test_static_pretraining_is_the_game_without_the_opponent(neural, tmp_path):
    """The ego-only margins ignore a collision but not the road; a static step moves the static
    parts of the critic only, towards the backup of Q_s; the flat family refuses the phase."""
    from learned_values.isaacs.families import ego_only_margins
    from learned_values.isaacs.replay import Batch
    from learned_values.isaacs.sac import Learner
    from learned_values.isaacs.trainer import Trainer

    margins = ego_only_margins(neural)
    x = neural.sample_initial(0, range(2)).physical.copy()
    x[1, 4:8] = x[1, 0:4]  # the opponent on top of the ego: a collision
    terms = neural.margins.failure_terms(x)
    assert neural.margins.failure(x)[1] < 0 and margins.failure(x)[1] > 0
    np.testing.assert_allclose(margins.failure(x), terms["road"])
    np.testing.assert_array_equal(margins.target(x), neural.margins.target(x))
    class OneTerm:  # margins that cannot say which part is the opponent's
        def failure_terms(self, state):
            return {"road": state[..., 0]}

    stub = SimpleNamespace(margins=OneTerm(), sample_initial=neural.sample_initial, name="stub")
    with pytest.raises(ValueError, match="'collision' failure term"):
        ego_only_margins(stub)

    cfg = tiny_config()
    d = len(observation_names(neural, cfg.game))
    lrn = Learner(neural, cfg, np.zeros(d), np.ones(d))
    z = lane_states(neural, n=4, steps=6)
    obs = torch.from_numpy(observe(neural, cfg.game, z).astype(np.float32))
    b = obs.shape[0]
    batch = Batch(obs, torch.zeros(b, 2), torch.zeros(b, 2), torch.full((b,), 0.5), obs,
                  torch.zeros(b), torch.zeros(b))
    before = {k: v.clone() for k, v in lrn.critic.state_dict().items()}
    y = lrn.static_target(batch)
    assert torch.all(y <= 0.5 + 1e-6)  # min(g', .) with g' = 0.5
    lrn.static_critic_step(batch)
    after = lrn.critic.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(".static_net." in k for k in moved)
    ego_before = {k: v.clone() for k, v in lrn.ego.state_dict().items()}
    lrn.static_ego_step(batch)
    assert any(not torch.equal(ego_before[k], v) for k, v in lrn.ego.state_dict().items())

    flat = preset("crossing-18d", budget="smoke")
    static = PhaseConfig(kind="pretrain-static", env_steps=64, steps_per_round=64)
    bad = dataclasses.replace(flat, phases=(static, *flat.phases))
    with pytest.raises(ValueError, match="pretrain-static"):
        Trainer(games.scenario("crossing-18d"), bad, tmp_path / "flat", progress=False,
                tensorboard=False)

"""The best-response adversary of ``dgshield exploit``: determinism, its actions and projection
flag, the command's rows. (How strong it gets is a question of its training budget, measured in
docs/shield.md, not something a unit test can settle.)"""

import numpy as np
import pytest
import torch

import games
from games.simulate import simulate
from games.violation import bound_violation
from learned_values.isaacs.best_response import (
    ActorOpponent,
    BestResponseConfig,
    train_best_response,
)
from planners import FullSpeedAhead


@pytest.fixture(scope="module")
def trained():
    sc = games.scenario("crossing-18d")
    cfg = BestResponseConfig(env_steps=4000, num_envs=32, warmup_steps=1000,
                             steps_per_round=1000, updates_per_round=20, batch_size=128,
                             hidden=(32, 32), seed=3)
    actor, summary = train_best_response(sc, FullSpeedAhead(), cfg)
    return sc, cfg, actor, summary


def test_training_is_deterministic_for_a_seed(trained):
    sc, cfg, actor, summary = trained
    again, summary2 = train_best_response(sc, FullSpeedAhead(), cfg)
    for a, b in zip(actor.parameters(), again.parameters(), strict=True):
        assert torch.equal(a, b)
    assert summary["env_steps"] == summary2["env_steps"] >= cfg.env_steps


def test_the_adversary_plays_inside_its_box_and_respects_the_projection_flag(trained):
    sc, cfg, actor, _ = trained
    z = sc.sample_initial(11, np.arange(50), "demo")
    for projected in (True, False):
        opp = ActorOpponent(actor, sc, projected)
        u = opp.act(z, FullSpeedAhead().act(z, 0), 0)
        lo, hi = sc.dynamics.opponent.control_lower, sc.dynamics.opponent.control_upper
        assert u.shape == (50, 2) and np.all((u >= lo) & (u <= hi))
        assert opp.projected is projected
        result = simulate(sc, FullSpeedAhead(), opp, seed=11, trials=np.arange(50), initial=z)
        assert result.num_trials == 50


def test_the_exploit_command_reports_rows_with_the_training_summary(tmp_path):
    import json

    from dgshield.cli import main

    out = tmp_path / "rows.json"
    assert main(["exploit", "--ego", "lane-keep", "--steps", "600", "--num-envs", "8",
                 "--trials", "10", "--out", str(tmp_path / "adv"), "--json", str(out),
                 "--no-progress"]) == 0
    (row,) = json.loads(out.read_text())
    assert row["opponent"] == "best-response" and row["trials"] == 10
    assert row["exploit"]["env_steps"] >= 600 and row["exploit"]["config"]["projected"]
    assert (tmp_path / "adv" / "best-response.safetensors").exists()
    progress = (tmp_path / "adv" / "best-response.progress.jsonl").read_text().splitlines()
    log = (tmp_path / "adv" / "best-response.log.jsonl").read_text().splitlines()
    assert progress == log and len(progress) == row["exploit"]["rounds"]


def test_only_unprojected_trains_the_unmodelled_adversary_alone(tmp_path):
    """--only-unprojected: one row, the unprojected adversary's (its label and config say so),
    and no projected adversary is trained or kept."""
    import json

    from dgshield.cli import main

    out = tmp_path / "rows.json"
    assert main(["exploit", "--ego", "lane-keep", "--steps", "600", "--num-envs", "8",
                 "--trials", "5", "--only-unprojected", "--out", str(tmp_path / "adv"),
                 "--json", str(out), "--no-progress"]) == 0
    (row,) = json.loads(out.read_text())
    assert row["opponent"] == "best-response-unmodeled"
    assert row["exploit"]["config"]["projected"] is False
    kept = sorted(p.name for p in (tmp_path / "adv").glob("*.safetensors"))
    assert kept == ["best-response-unmodeled.safetensors"]

def test_unprojected_and_only_unprojected_are_refused_together(capsys):
    from dgshield.cli import main

    assert main(["exploit", "--ego", "lane-keep", "--steps", "600", "--unprojected",
                 "--only-unprojected", "--no-progress"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_the_exploit_command_runs_on_the_predictor_scenario(tmp_path):
    """On intersection-neural the command builds the scenario with the bundled predictor (as
    train and table3 do) and the adversary observes the mode game's observation, admissible box
    included; its actions stay in the physical box."""
    import json

    from dgshield.cli import main

    out = tmp_path / "rows.json"
    assert main(["exploit", "--scenario", "intersection-neural", "--ego", "lane-keep",
                 "--steps", "400", "--num-envs", "8", "--trials", "3", "--distribution",
                 "default", "--out", str(tmp_path / "adv"), "--json", str(out),
                 "--no-progress"]) == 0
    (row,) = json.loads(out.read_text())
    assert row["scenario"] == "intersection-neural" and row["trials"] == 3
    assert "intersection-neural/predictor" in row["artifacts"]


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="env_steps"):
        BestResponseConfig(env_steps=0)
    with pytest.raises(ValueError, match="gamma"):
        BestResponseConfig(gamma=1.0)


class _ObservingEgo(FullSpeedAhead):
    """Records what the trainer tells it after each step, as games.simulate does."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def observe(self, z, opponent_action, active=None):
        self.seen.append((z.physical.copy(), z.belief.copy(),
                          np.asarray(opponent_action).copy(), np.asarray(active).copy()))


def test_training_feeds_the_egos_violation_monitor_the_applied_actions():
    sc = games.scenario("crossing-18d")
    cfg = BestResponseConfig(env_steps=200, num_envs=8, warmup_steps=100, steps_per_round=100,
                             updates_per_round=1, batch_size=16, hidden=(8,), seed=0)
    ego = _ObservingEgo()
    train_best_response(sc, ego, cfg)
    assert len(ego.seen) >= 200 // 8
    lo, hi = sc.dynamics.opponent.control_lower, sc.dynamics.opponent.control_upper
    for x, b, u, active in ego.seen:
        assert x.shape[0] == 8 and u.shape == (8, 2) and active.dtype == bool
        assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))
        # a projected opponent: what was applied lies inside the inferred bound of z's belief
        # (the raw warm-up actions are uniform over the whole box, so mostly outside it)
        assert not bound_violation(sc.game.space, x, b, u)[active].any()

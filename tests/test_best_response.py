"""The best-response adversary of ``dgshield exploit``: determinism, its actions and projection
flag, the command's rows. (How strong it gets is a question of its training budget, measured in
docs/shield.md, not something a unit test can settle.)"""

import numpy as np
import pytest
import torch

import games
from games.simulate import simulate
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


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="env_steps"):
        BestResponseConfig(env_steps=0)
    with pytest.raises(ValueError, match="gamma"):
        BestResponseConfig(gamma=1.0)

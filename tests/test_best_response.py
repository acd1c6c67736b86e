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


def _saved(trained, tmp_path, projected=True):
    import dataclasses

    from learned_values.isaacs.best_response import save_best_response

    sc, cfg, actor, summary = trained
    summary = dict(summary, config=dataclasses.asdict(dataclasses.replace(cfg,
                                                                          projected=projected)))
    return save_best_response(tmp_path / "adv.safetensors", sc, actor, summary)


@pytest.mark.parametrize("projected", [True, False])
def test_a_saved_best_response_replays_the_same_actions(trained, tmp_path, projected):
    """best-response:PATH is the trained actor: the same controls at 60 starts (exactly) and the
    projection flag it was saved with."""
    from dgshield.registry import make_opponent

    sc, _, actor, _ = trained
    path = _saved(trained, tmp_path, projected)
    loaded = make_opponent(f"best-response:{path}", sc)
    z = sc.sample_initial(5, np.arange(60), "demo")
    u_e = FullSpeedAhead().act(z, 0)
    assert loaded.projected is projected
    np.testing.assert_array_equal(loaded.act(z, u_e, 0),
                                  ActorOpponent(actor, sc, projected).act(z, u_e, 0))


def test_compare_replays_the_exploit_commands_adversary_to_the_same_row(tmp_path):
    """The row of `dgshield exploit` (its own evaluation of the fresh adversary) and the row of
    `dgshield compare --opponent best-response:PATH` on the same trials agree outcome for
    outcome, and the compare row records the file's hash."""
    import json

    from dgshield.cli import main
    from learned_values.isaacs.checkpoint import content_hash

    adv = tmp_path / "adv"
    assert main(["exploit", "--ego", "lane-keep", "--steps", "600", "--num-envs", "8",
                 "--trials", "12", "--out", str(adv), "--json", str(tmp_path / "e.json"),
                 "--no-progress"]) == 0
    path = adv / "best-response.safetensors"
    assert main(["compare", "--scenario", "crossing-18d", "--ego", "lane-keep", "--opponent",
                 f"best-response:{path}",
                 "--trials", "12", "--seed", "0", "--distribution", "demo", "--json",
                 str(tmp_path / "c.json"), "--no-progress"]) == 0
    (exploit_row,) = json.loads((tmp_path / "e.json").read_text())
    (compare_row,) = json.loads((tmp_path / "c.json").read_text())
    for key in ("failure_rate", "completion_rate", "timeout_rate", "completion_time_mean"):
        assert compare_row[key] == exploit_row[key], key
    assert compare_row["artifacts"][f"best-response:{path}"]["sha256"] == content_hash(path)


def test_a_file_written_before_the_header_format_still_loads(trained, tmp_path):
    """dgshield exploit wrote the format inside the metadata only until 2026-12-24 (the kept
    adversaries under docs/results); those files load and act as a fresh save does."""
    import json

    from safetensors.torch import load_file, save_file

    from learned_values.isaacs.best_response import load_best_response, read_best_response_metadata

    sc = trained[0]
    path = _saved(trained, tmp_path)
    legacy = tmp_path / "legacy.safetensors"
    save_file(load_file(str(path)), str(legacy),
              metadata={"metadata": json.dumps(read_best_response_metadata(path))})
    z = sc.sample_initial(6, np.arange(20), "demo")
    u_e = FullSpeedAhead().act(z, 0)
    np.testing.assert_array_equal(load_best_response(legacy, sc).act(z, u_e, 0),
                                  load_best_response(path, sc).act(z, u_e, 0))


def test_a_wrong_or_damaged_best_response_file_is_refused_clearly(trained, tmp_path):
    from dgshield.registry import artifacts, make_opponent
    from learned_values.isaacs.best_response import load_best_response

    path = _saved(trained, tmp_path)
    with pytest.raises(ValueError, match="'scenario' does not match"):
        load_best_response(path, games.scenario("crossing-5d"))
    truncated = tmp_path / "cut.safetensors"
    truncated.write_bytes(path.read_bytes()[:300])
    with pytest.raises(ValueError, match="truncated or corrupt"):
        load_best_response(truncated, trained[0])
    foreign = "learned_values/data/isaacs/crossing-18d-deception.safetensors"
    with pytest.raises(ValueError, match="expected format 'deception-shield/best-response-v1'"):
        load_best_response(foreign, trained[0])
    with pytest.raises(FileNotFoundError, match="no such file"):
        make_opponent(f"best-response:{tmp_path / 'none.safetensors'}", trained[0])
    with pytest.raises(FileNotFoundError, match="no such file"):
        artifacts("opponent", f"best-response:{tmp_path / 'none.safetensors'}", trained[0])
    with pytest.raises(ValueError, match="got no path"):
        make_opponent("best-response:", trained[0])
    with pytest.raises(ValueError, match="takes no options"):
        make_opponent(f"best-response:{path}", trained[0], temperature=1.0)

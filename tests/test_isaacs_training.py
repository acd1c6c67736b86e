"""A short ISAACS training run end to end (the CI smoke test): all three phases, the leaderboard,
the checkpoint round trip, determinism for a seed, and resume == uninterrupted."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

import games
from learned_values.isaacs import checkpoint, config
from learned_values.isaacs.policies import LearnedGame
from learned_values.isaacs.trainer import Trainer

UPDATES = 3


def micro_config(game: str = "deception", seed: int = 0) -> config.TrainConfig:
    phases = (
        config.PhaseConfig(kind="pretrain-ego", env_steps=192, warmup_steps=48,
                           steps_per_round=48, updates_per_round=UPDATES, min_replay=64),
        config.PhaseConfig(kind="pretrain-opponent", env_steps=192, warmup_steps=48,
                           steps_per_round=48, updates_per_round=UPDATES, min_replay=64),
        config.PhaseConfig(kind="joint", env_steps=384, steps_per_round=48,
                           updates_per_round=UPDATES, ego_round_period=2, min_replay=64),
    )
    return config.TrainConfig(
        game=config.GameConfig(scenario="crossing-18d", game=game, timeout_steps=50,
                               distributions=(("demo", 1.0), ("training", 1.0))),
        phases=phases, network=config.NetworkConfig(actor_hidden=(16, 16),
                                                    critic_hidden=(16, 16)),
        leaderboard=config.LeaderboardConfig(check_every_rounds=2, eval_states=8, eval_steps=8,
                                             keep_opponents=2, keep_egos=2),
        num_envs=4, replay_capacity=2000, seed=seed)


def _weights(path):
    from safetensors.torch import load_file

    return load_file(str(path))


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def scenario():
    return games.scenario("crossing-18d")


@pytest.fixture(scope="module")
def full_run(scenario, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = Trainer(scenario, micro_config(), out, progress=False, tensorboard=True).run()
    return out, result


def _rows(out):
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_training_runs_all_phases_and_writes_a_checked_checkpoint(full_run, scenario):
    out, result = full_run
    cfg = micro_config()
    assert result.env_steps == cfg.total_env_steps
    rounds = _rows(out)
    assert {r["phase"] for r in rounds if r["kind"] == "round"} == {0, 1, 2}
    checks = [r for r in rounds if r["kind"] == "check" and r["phase"] == 2]
    assert checks and all(0.0 <= r["safe_worst"] <= 1.0 for r in checks)
    art = checkpoint.load_artifact(result.artifact, scenario)
    assert art.metadata["steps"] == {"env_steps": result.env_steps,
                                     "critic_steps": result.critic_steps,
                                     "ego_steps": result.ego_steps,
                                     "opponent_steps": result.opponent_steps}
    assert art.config == cfg and art.metadata["seed"] == 0
    # critic steps: every round of every phase once the replay holds min_replay transitions
    assert result.critic_steps == UPDATES * sum(1 for r in rounds if r["kind"] == "round")
    assert result.opponent_steps > 0 and result.ego_steps > 0
    selection = art.metadata["extra"]["selection"]
    matrix = np.array(selection["matrix"])
    assert matrix.shape[1] == len(selection["opponent_steps"])
    lg = LearnedGame(art, scenario)
    z = scenario.sample_initial(0, range(3))
    assert np.all(np.isfinite(lg.value(z)))


def test_training_is_deterministic_for_a_seed_and_resume_matches(full_run, scenario, tmp_path):
    _, result = full_run
    resumed = tmp_path / "resumed"
    first = Trainer(scenario, micro_config(), resumed, progress=False, tensorboard=False)
    assert first.run(stop_after_rounds=9) is None
    assert (resumed / "resume.pt").exists()
    second = Trainer(scenario, micro_config(), resumed, progress=False, tensorboard=False)
    assert second.env_steps == first.env_steps > 0
    again = second.run()
    assert _same(_weights(again.artifact), _weights(result.artifact))


def test_tensorboard_scalars_are_the_logged_values(full_run):
    """Every finite scalar of the JSONL log is in the TensorBoard events under ``kind/key`` at
    its environment step (the tensorboard package is a test dependency; it stays optional)."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, _ = full_run
    events = EventAccumulator(str(out / "tensorboard"), size_guidance={"scalars": 0}).Reload()
    rows = _rows(out)
    expected = {}
    for row in rows:
        for key, value in row.items():
            if key in ("kind", "phase", "env_steps", "critic_steps", "wall_time_s"):
                continue
            if isinstance(value, (int, float)) and np.isfinite(value):
                expected.setdefault(f"{row['kind']}/{key}", []).append((row["env_steps"], value))
    assert {"round/critic_loss", "round/ego_entropy", "check/safe_worst",
            "selection/ego_worst_safe"} <= expected.keys()
    assert set(events.Tags()["scalars"]) == expected.keys()
    for tag, pairs in expected.items():
        got = [(e.step, e.value) for e in events.Scalars(tag)]
        assert [s for s, _ in got] == [s for s, _ in pairs], tag
        np.testing.assert_allclose([v for _, v in got], [v for _, v in pairs], rtol=1e-6,
                                   err_msg=tag)


def test_logged_wall_time_runs_on_through_rows_and_a_resume(scenario, tmp_path, monkeypatch):
    """``wall_time_s`` in the log is the training time at that row, not the time banked at the
    last checkpoint: with a clock that advances 1 s per reading it rises on every row, carries
    over a resume, and the checkpoint's total is not below any row."""
    from learned_values.isaacs import trainer as trainer_module

    ticks = iter(range(10**6))
    monkeypatch.setattr(trainer_module.time, "perf_counter", lambda: float(next(ticks)))
    first = Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False)
    assert first.run(stop_after_rounds=7) is None
    n_before = len(_rows(tmp_path))
    result = Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False).run()
    walls = [r["wall_time_s"] for r in _rows(tmp_path)]
    assert n_before > 2 and len(walls) > n_before
    assert all(b > a for a, b in zip(walls, walls[1:], strict=False)), walls
    assert walls[n_before] > first.wall_time_s
    assert walls[-1] <= result.wall_time_s


def test_a_resume_state_saved_before_the_optimizer_field_resumes_as_foreach(scenario, tmp_path):
    """A resume state written before ``sac.optimizer`` existed (no such key) ran the foreach
    AdamW: it resumes under an explicit foreach config and is refused under fused."""
    foreach = dataclasses.replace(micro_config(), sac=config.SACConfig(optimizer="foreach"))
    Trainer(scenario, foreach, tmp_path, progress=False, tensorboard=False).run(
        stop_after_rounds=3)
    state = torch.load(tmp_path / "resume.pt", weights_only=False)
    del state["config"]["sac"]["optimizer"]
    torch.save(state, tmp_path / "resume.pt")
    again = Trainer(scenario, foreach, tmp_path, progress=False, tensorboard=False)
    assert again.env_steps > 0 and again.learner.ego_opt.defaults["foreach"] is True
    with pytest.raises(ValueError, match="same config"):
        Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False)


def test_resume_drops_log_rows_written_after_the_resume_state(full_run, scenario, tmp_path):
    """A run killed between two checkpoints has logged rounds that its resume state does not
    hold; resuming drops them, so the log reads as the uninterrupted run's (same rows in the same
    order, wall times aside)."""
    out, _ = full_run
    first = Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False)
    first.run(stop_after_rounds=9)
    with open(tmp_path / "log.jsonl", "a") as fh:  # rounds logged after the save, then killed
        fh.write(json.dumps({"kind": "round", "phase": 9, "env_steps": 10**9}) + "\n")
        fh.write('{"kind": "round", "pha')  # a row cut off by the kill
    Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False).run()

    def key(rows):
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]

    assert key(_rows(tmp_path)) == key(_rows(out))


def test_snapshot_writes_the_current_networks_of_a_stopped_run(scenario, tmp_path):
    """``Trainer.snapshot`` (``dgshield train ... --snapshot PATH``): the learner's networks at
    the resume state, as a checkpoint that loads and checks like a finished run's."""
    first = Trainer(scenario, micro_config(), tmp_path / "run", progress=False, tensorboard=False)
    first.run(stop_after_rounds=9)
    log = tmp_path / "run" / "log.jsonl"
    with open(log, "a") as fh:  # rows of a run still training after its last checkpoint
        fh.write(json.dumps({"kind": "round", "phase": 0, "env_steps": 10**9}) + "\n")
    before = log.read_bytes()
    again = Trainer(scenario, micro_config(), tmp_path / "run", progress=False, tensorboard=False)
    path = again.snapshot(tmp_path / "snap.safetensors")
    assert log.read_bytes() == before  # reading the run's state leaves its log alone
    art = checkpoint.load_artifact(path, scenario)
    assert art.metadata["extra"]["snapshot"] is True
    assert art.metadata["steps"]["env_steps"] == first.env_steps
    assert _same({k: v for k, v in _weights(path).items() if k.startswith("ego.")},
                 {f"ego.{k}": v for k, v in first.learner.ego.state_dict().items()})


def test_snapshot_command_needs_a_run(tmp_path, capsys):
    from dgshield.cli import main

    assert main(["train", "--scenario", "crossing-18d", "--out", str(tmp_path / "none"),
                 "--snapshot", str(tmp_path / "s.safetensors")]) == 2
    assert "expected a run to snapshot" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_resume_refuses_another_config(full_run, scenario):
    out, _ = full_run
    other = dataclasses.replace(micro_config(), seed=1)
    with pytest.raises(ValueError, match="same config"):
        Trainer(scenario, other, out, progress=False, tensorboard=False)


def _longer_joint(cfg, steps):
    return dataclasses.replace(cfg, phases=(*cfg.phases[:-1], dataclasses.replace(
        cfg.phases[-1], env_steps=steps)))


def test_a_finished_run_goes_on_with_a_longer_joint_phase(full_run, scenario, tmp_path):
    """A config that differs only by a longer last phase continues a finished run: the extra
    steps are trained in that phase, an "extend" row says so, the ego is selected again and the
    checkpoint records the new schedule; a shorter last phase or any other change is refused."""
    import shutil

    out, result = full_run
    run = tmp_path / "extended"
    shutil.copytree(out, run)
    longer = _longer_joint(micro_config(), 576)
    trainer = Trainer(scenario, longer, run, progress=False, tensorboard=False)
    assert (trainer.phase, trainer.phase_steps) == (2, 384)
    again = trainer.run()
    assert again.env_steps == 192 + 192 + 576 and again.critic_steps > result.critic_steps
    rows = _rows(run)
    ends = [i for i, r in enumerate(rows) if r["kind"] == "extend"]
    assert len(ends) == 1
    assert (rows[ends[0]]["last_phase_steps_from"], rows[ends[0]]["last_phase_steps_to"]) == (
        384, 576)
    after = rows[ends[0] + 1:]
    assert any(r["kind"] == "round" and r["phase"] == 2 for r in after)
    assert [r["kind"] for r in rows].count("selection") == 1  # the old one was cut with the log
    assert after[-1]["kind"] == "selection"
    art = checkpoint.load_artifact(again.artifact, scenario)
    assert art.config == longer and art.metadata["steps"]["env_steps"] == again.env_steps
    for other in (_longer_joint(micro_config(), 288),
                  dataclasses.replace(longer, seed=1)):
        with pytest.raises(ValueError, match="same config"):
            Trainer(scenario, other, out, progress=False, tensorboard=False)


def test_resume_accepts_another_thread_count(scenario, tmp_path):
    """The torch thread count is an execution setting: a run resumes under another one."""
    Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False).run(
        stop_after_rounds=3)
    threads = torch.get_num_threads()
    try:
        two = dataclasses.replace(micro_config(), torch_threads=2)
        again = Trainer(scenario, two, tmp_path, progress=False, tensorboard=False)
        assert again.env_steps > 0 and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_robust_game_trains_on_the_physical_state(scenario, tmp_path):
    result = Trainer(scenario, micro_config("robust"), tmp_path, progress=False,
                     tensorboard=False).run()
    art = checkpoint.load_artifact(result.artifact, scenario, game="robust")
    assert art.metadata["observation_names"] == list(scenario.dynamics.state_names)
    assert art.ego_np.centre.shape == (7,)


@pytest.mark.parametrize("caller_flushes", [False, True])
def test_training_flushes_subnormals_and_restores_the_callers_setting(scenario, tmp_path,
                                                                      monkeypatch,
                                                                      caller_flushes):
    """Every gradient step runs with subnormal floats flushed to zero (Adam's decaying second
    moments made the critic's optimiser step ~3x slower after 1.3 M steps), and ``run`` hands the
    thread back with the caller's setting, whatever it was."""
    from learned_values.isaacs import trainer as trainer_module

    if not torch.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush subnormals (torch.set_flush_denormal: x86 with SSE3)")
    seen = []
    critic_step = trainer_module.Learner.critic_step

    def recording(self, *args, **kwargs):
        seen.append(trainer_module.flush_denormal_enabled())
        return critic_step(self, *args, **kwargs)

    monkeypatch.setattr(trainer_module.Learner, "critic_step", recording)
    torch.set_flush_denormal(caller_flushes)
    try:
        assert trainer_module.flush_denormal_enabled() == caller_flushes
        Trainer(scenario, micro_config(), tmp_path, progress=False, tensorboard=False).run(
            stop_after_rounds=4)
        assert seen and all(seen)
        assert trainer_module.flush_denormal_enabled() == caller_flushes
    finally:
        torch.set_flush_denormal(False)


def test_flush_probe_reads_the_thread_setting():
    """The probe against an independent answer: a subnormal float32 survives a multiplication by
    one without flushing and becomes 0 with it."""
    from learned_values.isaacs.trainer import flush_denormal_enabled

    tiny = torch.tensor([1e-39], dtype=torch.float32)
    try:
        torch.set_flush_denormal(False)
        assert float(tiny.mul(1.0)[0]) > 0.0 and not flush_denormal_enabled()
        if torch.set_flush_denormal(True):  # supported on this CPU (x86 with SSE3)
            assert float(tiny.mul(1.0)[0]) == 0.0 and flush_denormal_enabled()
    finally:
        torch.set_flush_denormal(False)


def test_the_train_command_sets_the_joint_phase_length(tmp_path, capsys):
    import argparse

    from dgshield.cli import main
    from dgshield.commands import train as train_cmd

    parser = argparse.ArgumentParser()
    train_cmd.add_arguments(parser)
    args = parser.parse_args(["--scenario", "crossing-18d", "--out", str(tmp_path),
                              "--budget", "smoke", "--joint-steps", "3000"])
    cfg = train_cmd.configuration(args)
    assert cfg.phases[-1].kind == "joint" and cfg.phases[-1].env_steps == 3000
    base = config.preset("crossing-18d", budget="smoke")
    assert cfg.phases[:-1] == base.phases[:-1]
    assert main(["train", "--scenario", "crossing-18d", "--out", str(tmp_path / "x"),
                 "--budget", "smoke", "--joint-steps", "0"]) == 2
    assert "--joint-steps: expected a positive count" in capsys.readouterr().err

"""``dgshield calibrate-shield``: the stated rule, the refused evaluation seed, the record."""

import json

import pytest

from dgshield.cli import main
from dgshield.commands.calibrate_shield import candidates, choose


def _cell(upper, completion):
    return {"failure_ci95": [0.0, upper], "completion_rate": completion}


def test_the_rule_takes_the_most_progressive_candidate_within_the_bound():
    results = [
        {"complete": True, "cells": [_cell(0.030, 0.95), _cell(0.002, 0.97)]},  # unsafe vs one
        {"complete": True, "cells": [_cell(0.008, 0.70), _cell(0.004, 0.90)]},  # worst 0.70
        {"complete": True, "cells": [_cell(0.009, 0.80), _cell(0.009, 0.75)]},  # worst 0.75
        {"complete": False, "cells": [_cell(0.001, 0.99)]},  # not run against every opponent
    ]
    assert choose(results, 0.01) == (2, True)
    # nothing within the bound: the safest worst case, flagged as not met
    assert choose(results, 0.001) == (3, False)
    # ties go to the earlier (less conservative in the list) candidate
    tie = [{"complete": True, "cells": [_cell(0.0, 0.5)]}] * 2
    assert choose(tie, 0.01) == (0, True)


def test_candidates_cover_both_source_kinds():
    learned, grid = candidates("crossing-18d"), candidates("crossing-5d")
    assert {c.monitor for c in learned} == {"rollout"}
    assert {c.adversaries for c in learned} == {"source", "source+bound"}
    assert [c.margin for c in grid] == sorted(c.margin for c in grid)
    modes = candidates("intersection-neural")
    assert [c.margin for c in modes] == sorted(c.margin for c in modes)
    assert {(c.monitor, c.latch, c.min_hold_steps) for c in modes} == {("value", True, 10)}


def test_the_evaluation_seed_is_refused(capsys):
    assert main(["calibrate-shield", "--scenario", "crossing-18d", "--seed", "0"]) == 2
    assert "evaluation seeds" in capsys.readouterr().err


def test_a_calibration_is_stored_in_the_checkpoint_and_used_by_name(tmp_path, monkeypatch):
    """End to end on a copy of the bundled checkpoint (a few trials: the mechanism, not the
    numbers): the chosen configuration lands in the file's metadata and the value source built
    from that file by name carries it."""
    import shutil

    import games
    from dgshield.registry import make_shield
    from learned_values.isaacs.checkpoint import read_metadata
    from learned_values.isaacs.policies import CHECKPOINTS_ENV, bundled_path

    copy = tmp_path / "dg.safetensors"
    shutil.copyfile(bundled_path("crossing-18d", "deception"), copy)
    monkeypatch.setenv(CHECKPOINTS_ENV, f"crossing-18d/deception-game={copy}")
    out = tmp_path / "cal.json"
    code = main(["calibrate-shield", "--scenario", "crossing-18d", "--nominal", "lane-keep",
                 "--opponents", "noisily-rational", "--trials", "6", "--candidates", "1",
                 "--alpha", "0.9", "--write", "--json", str(out), "--no-progress"])
    assert code == 0
    record = json.loads(out.read_text())
    assert record["met"] and record["chosen"] == 1 and record["seed"] == 1
    stored = read_metadata(copy)["shield"]
    assert stored["config"] == candidates("crossing-18d")[1].to_dict()
    guard = make_shield("deception-game", games.scenario("crossing-18d"))
    # the cached bundled game is keyed by path: the override's file is a new path
    assert guard.config == candidates("crossing-18d")[1]
    assert guard.describe()["calibration"]["chosen"] == 1


@pytest.mark.parametrize("flag, value, match", [("--alpha", "1.5", "alpha"),
                                                 ("--candidates", "99", "candidates")])
def test_bad_calibration_arguments_are_clear_errors(flag, value, match, capsys):
    assert main(["calibrate-shield", "--scenario", "crossing-18d", flag, value]) == 2
    assert match in capsys.readouterr().err


def test_an_interrupted_calibration_resumes_to_the_record_of_an_uninterrupted_one(tmp_path,
                                                                                 monkeypatch):
    """Ctrl-C after the first candidate's cell keeps it in the run log; --resume runs only the
    second candidate and chooses as the uninterrupted run does."""
    import functools

    from dgshield import evaluation

    run = ["calibrate-shield", "--scenario", "crossing-18d", "--nominal", "lane-keep",
           "--opponents", "noisily-rational", "--trials", "6", "--candidates", "0,1",
           "--alpha", "0.9", "--no-progress"]
    whole = tmp_path / "whole.json"
    assert main([*run, "--json", str(whole)]) == 0
    ran = []

    def on_chunk(ego, opponent, finished, trials, stop=True):
        ran.append(finished)
        if stop:
            raise KeyboardInterrupt

    real = evaluation.compare
    monkeypatch.setattr(evaluation, "compare", functools.partial(real, on_chunk=on_chunk))
    out = tmp_path / "cal.json"
    assert main([*run, "--json", str(out)]) == 130
    assert not out.exists() and (tmp_path / "cal.log.jsonl").exists()
    monkeypatch.setattr(evaluation, "compare", functools.partial(
        real, on_chunk=functools.partial(on_chunk, stop=False)))
    ran.clear()
    assert main([*run, "--json", str(out), "--resume"]) == 0
    assert ran == [6]  # one cell run again: the second candidate's
    assert json.loads(out.read_text()) == json.loads(whole.read_text())


def test_calibrate_shield_runs_on_the_named_predictor_and_refuses_a_value_of_another(tmp_path,
                                                                                    capsys):
    """--predictor builds intersection-neural on that predictor (as train, table3 and exploit
    do); the bundled value, trained on the bundled predictor's learning dynamics, refuses it with
    the field that differs instead of calibrating a shield for dynamics it never saw."""
    torch = pytest.importorskip("torch")
    from dgshield.cli import main
    from learned_values.predictor import checkpoint as ckpt
    from learned_values.predictor.generator import GeneratorConfig
    from learned_values.predictor.model import ModelConfig, PredictorNet

    cfg = ModelConfig(hidden=(16, 16), raw_modes=8, num_modes=6)
    torch.manual_seed(0)
    path = ckpt.save_checkpoint(tmp_path / "other.safetensors", PredictorNet(cfg).eval(),
                                {"model": cfg.to_dict(), "generator": GeneratorConfig().to_dict(),
                                 "seed": 0, "metrics": {}})
    assert main(["calibrate-shield", "--scenario", "intersection-neural", "--predictor",
                 str(path), "--trials", "2", "--candidates", "0", "--no-progress"]) == 2
    assert "learning_dynamics" in capsys.readouterr().err

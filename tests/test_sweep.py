"""``dgshield sweep``: the grid of a TOML configuration, its rows equal ``compare``'s, its
trainings ``dgshield train``'s, its names checked up front, and ``--resume`` runs only the cells
the results file lacks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dgshield import cli, sweep
from dgshield.evaluation import compare
from dgshield.sweep import SweepError, cells, load_config, parse_config, read_results, run_sweep
from games import scenario as make_scenario

ROOT = Path(__file__).resolve().parent.parent
TINY = {"sweep": {"scenarios": ["crossing-18d"], "egos": ["lane-keep"],
                  "opponents": ["noisily-rational", "random"], "seeds": [3, 4], "trials": 4}}
TRAIN = {"scenarios": ["crossing-18d"], "games": ["deception"], "budget": "smoke",
         "seeds": [0, 1], "out": "trained", "tensorboard": False}
# what a training summary measures about how long it ran, and where it wrote the checkpoint
SUMMARY_RUN_FIELDS = ("artifact", "wall_time_s", "env_steps_per_s", "critic_steps_per_s")


def _result(line: dict) -> dict:
    """A results-file line or a row's ``as_dict()`` without its timing and sweep key."""
    return {k: v for k, v in line.items() if k not in ("timing", "sweep_cell")}


def _tiny(**changes) -> dict:
    return {"sweep": {**TINY["sweep"], **changes}}


def test_the_grid_is_the_cross_product_and_each_row_is_compares(tmp_path):
    config = parse_config(TINY)
    grid = cells(config)
    assert [(c.scenario, c.ego, c.opponent, c.seed) for c in grid] == [
        ("crossing-18d", "lane-keep", o, s) for o in ("noisily-rational", "random") for s in (3, 4)]
    out = tmp_path / "results.jsonl"
    run_sweep(config, out)
    lines = read_results(out)
    assert [line["sweep_cell"] for line in lines] == [c.key() for c in grid]
    scenario = make_scenario("crossing-18d")
    for cell, line in zip(grid, lines, strict=True):
        (row,), _ = compare(scenario, [cell.ego], [cell.opponent], trials=4, seed=cell.seed,
                            progress=False)
        assert _result(line) == _result(row.as_dict())
    # the two seeds are different trials (the grid does not repeat one cell)
    assert _result(lines[0]) != _result(lines[1])


def test_a_shielded_cell_with_overrides_is_compares_with_those_overrides():
    config = parse_config({"sweep": {
        "scenarios": ["crossing-5d"], "egos": ["lane-keep"], "shields": ["none", "deception-game"],
        "opponents": ["random"], "seeds": [0], "trials": 2, "time_limit": 6.0,
        "overrides": [{"mode": "blend"}, {"recovery": False, "terminal_margin": -1}]}})
    grid = cells(config)
    # the unshielded ego once, the shielded one per override table
    assert [(c.ego, c.overrides) for c in grid] == [
        ("lane-keep", {}), ("lane-keep+deception-game", {"mode": "blend"}),
        ("lane-keep+deception-game", {"recovery": False, "terminal_margin": None})]
    line = sweep.run_cell(grid[1]).as_dict()
    scenario = make_scenario("crossing-5d").with_time_limit(6.0)
    (row,), _ = compare(scenario, ["lane-keep+deception-game"], ["random"], trials=2, seed=0,
                        shield_overrides={"mode": "blend"}, progress=False)
    assert _result(line) == _result(row.as_dict())
    assert line["shield_record"]["config"]["mode"] == "blend"
    assert line["time_limit_s"] == 6.0


BAD = [
    ({"sweep": {**TINY["sweep"], "egos": ["lane-kep"]}}, r"sweep\.egos: unknown ego 'lane-kep'"),
    (_tiny(egos=["mpc+nothing"]), r"sweep\.egos: unknown ego 'mpc\+nothing'"),
    (_tiny(scenarios=["crossing-7d"]), r"sweep\.scenarios: unknown name 'crossing-7d'"),
    (_tiny(opponents=["random", "rude"]), r"sweep\.opponents: unknown name 'rude'"),
    (_tiny(shields=["grid"]), r"sweep\.shields: unknown name 'grid'"),
    (_tiny(egos=["mpc+robust"], shields=["robust"]), r"'mpc\+robust' is shielded already"),
    (_tiny(seeds=[]), r"sweep\.seeds: expected a non-empty list"),
    (_tiny(seeds=[1, "2"]), r"sweep\.seeds: expected int items, got '2'"),
    (_tiny(seeds=[1, 1]), r"sweep\.seeds: expected distinct items"),
    (_tiny(trials=0), r"sweep\.trials: expected an integer >= 1, got 0"),
    (_tiny(time_limit=-1), r"sweep\.time_limit: expected seconds > 0, got -1"),
    (_tiny(distribution="wide"), r"sweep\.distribution: 'wide' is not a distribution of"),
    (_tiny(trails=5), r"sweep\.trails: unknown key"),
    ({"sweep": {k: v for k, v in TINY["sweep"].items() if k != "seeds"}},
     r"sweep\.seeds: required"),
    ({**TINY, "extra": 1}, r"unknown table or key 'extra'"),
    ({}, r"expected a \[sweep\] or a \[train\] table, got neither"),
    ({"sweep": [1]}, r"sweep: expected a \[sweep\] table, got \[1\]"),
    ({**TINY, "train": {k: v for k, v in TRAIN.items() if k != "seeds"}},
     r"train\.seeds: required"),
    ({"train": {**TRAIN, "epochs": 3}}, r"train\.epochs: unknown key"),
    ({"train": {**TRAIN, "bundle": True}}, r"train\.bundle: unknown key"),
    ({"train": {**TRAIN, "scenarios": ["crossing-7d"]}},
     r"train\.scenarios: unknown name 'crossing-7d'"),
    ({"train": {**TRAIN, "games": ["deception", "chess"]}},
     r"train\.games: expected one of \['deception', 'robust'\], got 'chess'"),
    ({"train": {**TRAIN, "budget": "tiny"}},
     r"train\.budget: expected one of \['full', 'authors', 'smoke'\], got 'tiny'"),
    ({"train": {**TRAIN, "seeds": [0, -1]}}, r"train\.seeds: expected integers >= 0, got -1"),
    ({"train": {**TRAIN, "seeds": [0, 0]}}, r"train\.seeds: expected distinct items"),
    ({"train": {**TRAIN, "out": ""}}, r"train\.out: expected a folder name, got ''"),
    ({"train": {**TRAIN, "selection": "best"}},
     r"train\.selection: expected one of \['safe', 'safe-progress'\], got 'best'"),
    ({"train": {**TRAIN, "mode": "reach"}}, r"train\.mode: expected one of"),
    ({"train": {**TRAIN, "optimizer": "sgd"}}, r"train\.optimizer: expected one of"),
    ({"train": {**TRAIN, "floor_anchor_only": 1}},
     r"train\.floor_anchor_only: expected true or false, got 1"),
    ({"train": {**TRAIN, "threads": 0}}, r"train\.threads: expected an integer >= 1, got 0"),
    ({"train": {**TRAIN, "tensorboard": "no"}},
     r"train\.tensorboard: expected true or false, got 'no'"),
    ({"train": [1]}, r"train: expected a \[train\] table"),
    (_tiny(shields=["robust"], overrides=[{"mode": "mix"}]),
     r"sweep\.overrides\[0\]\.mode: expected one of \['switch', 'blend'\], got 'mix'"),
    (_tiny(shields=["robust"], overrides=[{"mode": "blend"}, {"margins": 1.0}]),
     r"sweep\.overrides\[1\]: unknown key 'margins'"),
    (_tiny(shields=["robust"], overrides=[{"recovery": "on"}]),
     r"sweep\.overrides\[0\]\.recovery: expected true or false, got 'on'"),
    (_tiny(shields=["robust"], overrides=[{"horizon": 0}]),
     r"sweep\.overrides\[0\]\.horizon: expected an integer >= 1, got 0"),
    (_tiny(shields=["robust"], overrides=[{}]), r"sweep\.overrides\[0\]: expected at least one"),
    (_tiny(overrides=[{"mode": "blend"}]), r"sweep\.overrides: expected a shielded ego"),
]


@pytest.mark.parametrize(("data", "message"), BAD)
def test_bad_configurations_are_refused_naming_the_key(data, message):
    with pytest.raises(SweepError, match=message):
        parse_config(data)


def test_a_scenario_without_a_training_preset_is_refused(monkeypatch):
    import learned_values.isaacs as isaacs

    real = isaacs.preset

    def preset(scenario, *args, **options):
        if scenario == "crossing-5d":
            raise ValueError("scenario: expected 'crossing-18d', got 'crossing-5d'")
        return real(scenario, *args, **options)

    monkeypatch.setattr(isaacs, "preset", preset)
    with pytest.raises(SweepError, match=r"train\.scenarios: expected scenarios with a training "
                                         r"preset, got 'crossing-5d'"):
        parse_config({"train": {**TRAIN, "scenarios": ["crossing-18d", "crossing-5d"]}})


def test_a_training_table_is_a_grid_of_train_commands():
    config = parse_config({**TINY, "train": {**TRAIN, "games": ["deception", "robust"],
                                             "selection": "safe-progress", "threads": 2}})
    assert len(cells(config)) == 4
    grid = sweep.train_cells(config)
    assert [(c.scenario, c.game, c.seed, c.out) for c in grid] == [
        ("crossing-18d", g, k, f"trained/crossing-18d-{g}-seed{k}")
        for g in ("deception", "robust") for k in (0, 1)]
    assert grid[1].argv() == [
        "--scenario", "crossing-18d", "--game", "deception", "--budget", "smoke", "--seed", "1",
        "--out", "trained/crossing-18d-deception-seed1", "--threads", "2", "--no-progress",
        "--selection", "safe-progress", "--optimizer", "fused", "--no-tensorboard"]
    # the configuration: the train command's options at their defaults, not how it runs
    assert grid[1].key() == {"kind": "train", "scenario": "crossing-18d", "game": "deception",
                             "budget": "smoke", "seed": 1, "selection": "safe-progress",
                             "mode": None, "floor_anchor_only": False, "optimizer": "fused",
                             "out": "trained/crossing-18d-deception-seed1"}
    only = parse_config({"train": TRAIN})
    assert cells(only) == [] and len(sweep.train_cells(only)) == 2


@pytest.fixture
def micro_preset(monkeypatch):
    """Every preset the micro configuration of the training tests (a second or so a seed)."""
    from test_isaacs_training import micro_config

    import learned_values.isaacs as isaacs

    def preset(scenario, game="deception", budget="full", *, seed=0, **options):
        return micro_config(game, seed)

    monkeypatch.setattr(isaacs, "preset", preset)


def _summary(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in SUMMARY_RUN_FIELDS}


def _weights(path):
    from safetensors.numpy import load_file

    return load_file(str(path))


def _same_weights(a, b) -> bool:
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all((wa[k] == wb[k]).all() for k in wa)


def test_trainings_by_seed_are_the_train_commands(tmp_path, monkeypatch, micro_preset, capsys):
    """Two seeds: two lines, in the folders OUT/S-G-seedK, each the summary and networks that
    ``dgshield train`` gives for its seed, with the checkpoint's hash."""
    from learned_values.isaacs.checkpoint import content_hash

    monkeypatch.chdir(tmp_path)
    config = parse_config({"train": TRAIN})
    results = run_sweep(config, "train.jsonl")
    lines = read_results("train.jsonl")
    assert [line["sweep_cell"] for line in lines] == [c.key() for c in sweep.train_cells(config)]
    assert results == [{k: v for k, v in x.items() if k != "sweep_cell"} for x in lines]
    for seed, line in enumerate(lines):
        folder = tmp_path / "trained" / f"crossing-18d-deception-seed{seed}"
        assert sweep.is_train_line(line) and line["backend"] == "local"
        assert line["checkpoint"] == {"path": str(folder / "model.safetensors"),
                                      "sha256": content_hash(folder / "model.safetensors")}
        assert line["summary"] == json.loads((folder / "summary.json").read_text())
    assert _summary(lines[0]["summary"]) != _summary(lines[1]["summary"])
    assert not _same_weights(lines[0]["checkpoint"]["path"], lines[1]["checkpoint"]["path"])
    capsys.readouterr()
    assert cli.main(["train", "--scenario", "crossing-18d", "--budget", "smoke", "--seed", "1",
                     "--out", "alone", "--no-progress", "--no-tensorboard"]) == 0
    alone = json.loads((tmp_path / "alone" / "summary.json").read_text())
    assert json.loads(capsys.readouterr().out) == alone
    assert _summary(alone) == _summary(lines[1]["summary"])
    assert _same_weights(alone["artifact"], lines[1]["checkpoint"]["path"])


def test_resume_skips_finished_trainings_and_resumes_an_interrupted_one(tmp_path, monkeypatch,
                                                                        micro_preset):
    from learned_values.isaacs import trainer

    monkeypatch.chdir(tmp_path)
    run_sweep(parse_config({"train": TRAIN}), "whole.jsonl")
    whole = read_results("whole.jsonl")
    # an interrupted sweep: seed 0 trained (its line), seed 1 killed mid-training (the resume
    # state in its folder, no line but one cut short)
    config = parse_config({"train": {**TRAIN, "out": "partial"}})
    _, second = sweep.train_cells(config)
    run_sweep(parse_config({"train": {**TRAIN, "out": "partial", "seeds": [0]}}), "partial.jsonl")
    assert cli.main(["train", *second.argv(), "--stop-after-rounds", "3"]) == 0
    with open("partial.jsonl", "a") as fh:
        fh.write('{"kind": "train", "summ')
    ran, resumed = [], []
    real_cell, real_resume = sweep.run_train_cell, trainer.Trainer._resume

    def counted(cell, **options):
        ran.append(cell.key())
        return real_cell(cell, **options)

    def resuming(self):
        resumed.append(self.out.resolve())
        return real_resume(self)

    monkeypatch.setattr(sweep, "run_train_cell", counted)
    monkeypatch.setattr(trainer.Trainer, "_resume", resuming)
    run_sweep(config, "partial.jsonl", resume=True)
    assert ran == [second.key()]
    assert resumed == [(tmp_path / second.out).resolve()]
    lines = read_results("partial.jsonl")
    assert [line["sweep_cell"]["seed"] for line in lines] == [0, 1]
    for line, uninterrupted in zip(lines, whole, strict=True):
        assert _summary(line["summary"]) == _summary(uninterrupted["summary"])
        assert _same_weights(line["checkpoint"]["path"], uninterrupted["checkpoint"]["path"])
    # a finished sweep resumed runs nothing
    ran.clear()
    run_sweep(config, "partial.jsonl", resume=True)
    assert ran == [] and len(read_results("partial.jsonl")) == 2


def test_a_sweep_with_trainings_and_a_grid_from_the_cli(tmp_path, monkeypatch, micro_preset,
                                                        capsys):
    """The trainings run first; the command prints a table of each kind of cell."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "both.toml"
    path.write_text('[sweep]\nscenarios = ["crossing-18d"]\negos = ["lane-keep"]\n'
                    'opponents = ["random"]\nseeds = [0]\ntrials = 2\n\n'
                    '[train]\nscenarios = ["crossing-18d"]\ngames = ["robust"]\n'
                    'budget = "smoke"\nseeds = [5]\nout = "runs"\ntensorboard = false\n')
    assert cli.main(["sweep", str(path), "--out", "both.jsonl"]) == 0
    out, err = capsys.readouterr()
    lines = read_results("both.jsonl")
    assert [sweep.is_train_line(line) for line in lines] == [True, False]
    assert lines[0]["sweep_cell"]["game"] == "robust" and lines[1]["ego"] == "lane-keep"
    assert "[1/2] train crossing-18d robust seed 5: ego worst-case safe" in err
    assert "ego worst safe" in out and "runs/crossing-18d-robust-seed5/model.safetensors" in out
    assert "lane-keep" in out and "2 cell(s) in both.jsonl" in out


def test_a_bad_file_is_refused_by_the_cli_without_running(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[sweep]\nscenarios = ["crossing-18d"]\negos = ["lane-keep"]\n'
                    'opponents = ["noisily-rational"]\nseeds = [0]\ntrials = 4\nworkers = 2\n')
    out = tmp_path / "results.jsonl"
    assert cli.main(["sweep", str(path), "--out", str(out)]) == 2
    assert "sweep.workers: unknown key" in capsys.readouterr().err
    assert not out.exists()
    path.write_text("[sweep\n")
    assert cli.main(["sweep", str(path), "--out", str(out)]) == 2
    assert "expected TOML" in capsys.readouterr().err


def test_resume_runs_only_the_missing_cells(tmp_path, monkeypatch):
    config = parse_config(TINY)
    grid = cells(config)
    whole = tmp_path / "whole.jsonl"
    run_sweep(config, whole)
    full = read_results(whole)
    # an interrupted sweep: cells 0 and 2 finished, a third line cut short by a kill
    partial = tmp_path / "partial.jsonl"
    partial.write_text("".join(json.dumps(full[i]) + "\n" for i in (0, 2))
                       + json.dumps(full[1])[:80])
    ran = []
    real = sweep.run_cell

    def counted(cell, **options):
        ran.append(cell.key())
        return real(cell, **options)

    monkeypatch.setattr(sweep, "run_cell", counted)
    run_sweep(config, partial, resume=True)
    assert ran == [grid[1].key(), grid[3].key()]
    resumed = read_results(partial)
    assert len(resumed) == len(grid)
    order = {json.dumps(c.key(), sort_keys=True): i for i, c in enumerate(grid)}

    def by_cell(lines):
        return sorted(lines, key=lambda line: order[json.dumps(line["sweep_cell"],
                                                               sort_keys=True)])

    assert [_result(x) for x in by_cell(resumed)] == [_result(x) for x in full]
    assert [x["timing"] for x in resumed[:2]] == [full[0]["timing"], full[2]["timing"]]
    # a finished sweep resumed runs nothing
    ran.clear()
    run_sweep(config, partial, resume=True)
    assert ran == [] and len(read_results(partial)) == len(grid)


def test_resume_without_a_results_file_is_refused(tmp_path):
    with pytest.raises(SweepError, match="--resume: expected the results file"):
        run_sweep(parse_config(TINY), tmp_path / "none.jsonl", resume=True)


def test_the_example_configuration_runs_from_the_cli(tmp_path, capsys):
    example = ROOT / "examples" / "sweep_small.toml"
    config = load_config(example)
    assert len(cells(config)) == 8 and config.trials == 5
    out = tmp_path / "small.jsonl"
    assert cli.main(["sweep", str(example), "--out", str(out), "--no-progress"]) == 0
    lines = read_results(out)
    assert {(x["scenario"], x["opponent"], x["seed"]) for x in lines} == {
        (s, o, k) for s in ("crossing-18d", "crossing-5d") for o in ("noisily-rational", "random")
        for k in (0, 1)}
    assert "8 cell(s) in" in capsys.readouterr().out


def test_ray_cells_give_the_rows_of_the_local_backend(tmp_path, monkeypatch):
    """Each cell as a Ray task on a two-CPU instance this test starts (and stops): the rows of
    the local run, whatever order the cells finished in; a training (the smoke preset) as one
    task too, in its folder under this working directory, its line a complete one."""
    ray = pytest.importorskip("ray", reason="the Ray extra is not installed")
    if ray.is_initialized():
        pytest.skip("this process is connected to a Ray cluster already")
    from learned_values.isaacs import preset
    from learned_values.isaacs.checkpoint import content_hash

    monkeypatch.chdir(tmp_path)
    config = parse_config(TINY)
    local, remote = tmp_path / "local.jsonl", tmp_path / "ray.jsonl"
    run_sweep(config, local)
    both = parse_config({**TINY, "train": {**TRAIN, "seeds": [0]}})
    try:
        run_sweep(both, remote, backend="ray", workers=2)
    finally:
        ray.shutdown()

    def results(lines):
        return sorted((json.dumps(x["sweep_cell"], sort_keys=True),
                       {k: v for k, v in _result(x).items() if k != "backend"}) for x in lines)

    lines = read_results(remote)
    trained = [x for x in lines if sweep.is_train_line(x)]
    assert results([x for x in lines if x not in trained]) == results(read_results(local))
    assert {x["backend"] for x in lines} == {"ray"}
    (line,) = trained
    (cell,) = sweep.train_cells(both)
    path = tmp_path / cell.out / "model.safetensors"
    assert line["sweep_cell"] == cell.key()
    assert line["checkpoint"] == {"path": str(path.resolve()), "sha256": content_hash(path)}
    assert line["summary"]["env_steps"] == preset("crossing-18d", "deception", "smoke",
                                                  seed=0).total_env_steps


@pytest.mark.slow
def test_the_training_example_runs_from_the_cli_as_dgshield_train(tmp_path, monkeypatch, capsys):
    """examples/sweep_train_tiny.toml (the smoke preset, unpatched): its seed 0 is what
    ``dgshield train --budget smoke --seed 0`` trains."""
    monkeypatch.chdir(tmp_path)
    example = ROOT / "examples" / "sweep_train_tiny.toml"
    assert cli.main(["sweep", str(example), "--out", "tiny.jsonl", "--no-progress"]) == 0
    assert "2 cell(s) in tiny.jsonl" in capsys.readouterr().out
    lines = read_results("tiny.jsonl")
    assert [x["sweep_cell"]["seed"] for x in lines] == [0, 1]
    assert _summary(lines[0]["summary"]) != _summary(lines[1]["summary"])
    assert cli.main(["train", "--scenario", "crossing-18d", "--budget", "smoke", "--seed", "0",
                     "--out", "alone", "--no-progress", "--no-tensorboard"]) == 0
    alone = json.loads((tmp_path / "alone" / "summary.json").read_text())
    assert _summary(alone) == _summary(lines[0]["summary"])
    assert _same_weights(alone["artifact"], lines[0]["checkpoint"]["path"])

"""``dgshield sweep``: the grid of a TOML configuration, its rows equal ``compare``'s, its names
checked up front, and ``--resume`` runs only the cells the results file lacks."""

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
    ({**TINY, "train": {"seeds": [0, 1]}}, r"\[train\]: training seeds are not part"),
    ({}, r"expected a \[sweep\] table"),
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


def test_ray_cells_give_the_rows_of_the_local_backend(tmp_path):
    """Each cell as a Ray task on a two-CPU instance this test starts (and stops): the rows of
    the local run, whatever order the cells finished in."""
    ray = pytest.importorskip("ray", reason="the Ray extra is not installed")
    if ray.is_initialized():
        pytest.skip("this process is connected to a Ray cluster already")
    config = parse_config(TINY)
    local, remote = tmp_path / "local.jsonl", tmp_path / "ray.jsonl"
    run_sweep(config, local)
    try:
        run_sweep(config, remote, backend="ray", workers=2)
    finally:
        ray.shutdown()

    def results(path):
        lines = read_results(path)
        return sorted((json.dumps(x["sweep_cell"], sort_keys=True),
                       {k: v for k, v in _result(x).items() if k != "backend"}) for x in lines)

    assert results(remote) == results(local)
    assert {x["backend"] for x in read_results(remote)} == {"ray"}

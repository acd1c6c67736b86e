"""Incremental, resumable evaluation (dgshield.runlog) and rows a reader can trust.

A run killed after its first logged chunk and resumed gives the rows of an uninterrupted run;
Ctrl-C keeps what finished; a log written with other arguments is refused; two identical runs
write the same JSON once the timing is dropped.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dgshield import cli
from dgshield.evaluation import compare, scenario_digest, wilson_interval
from dgshield.runlog import (
    EvaluationInterrupted,
    RunLog,
    assemble,
    result_from_record,
    result_record,
)
from games.simulate import concatenate_results, simulate

ROOT = Path(__file__).resolve().parent.parent
ARGS = ["compare", "--scenario", "crossing-18d", "--ego", "lane-keep",
        "--opponent", "noisily-rational,random", "--trials", "12", "--seed", "4", "--chunk", "4",
        "--no-progress"]

# the ego of the killed run: a lane keeper that takes its time, so that the run can be killed
# between two chunks
SLOW_RUN = """
import sys, time
from dgshield import cli, registry
from planners import LaneKeeper

class SlowKeeper(LaneKeeper):
    def act(self, z, step):
        time.sleep(0.01)
        return super().act(z, step)

registry.register_ego("slow-keep", lambda scenario, **kw: SlowKeeper(), "a slow lane keeper",
                      replace=True)
sys.exit(cli.main(sys.argv[1:]))
"""


def _results_part(rows: list[dict]) -> list[dict]:
    """The rows without what says how long they took (and where the code's tree stood)."""
    out = []
    for row in rows:
        row = dict(row)
        row.pop("timing")
        row["library"] = {k: v for k, v in row["library"].items() if k != "git_commit"}
        out.append(row)
    return out


def _chunks(path: Path) -> list[dict]:
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    return [r for r in lines if r["kind"] == "chunk"]


def test_a_killed_compare_resumes_to_the_rows_of_an_uninterrupted_run(tmp_path):
    args = [a if a != "lane-keep" else "slow-keep" for a in ARGS]
    log = tmp_path / "run.log.jsonl"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", SLOW_RUN, *args, "--log", str(log)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and _chunks_so_far(log) >= 1:
                break
            time.sleep(0.005)
    finally:
        proc.kill()
        proc.wait()
    killed = _chunks(log)
    assert 1 <= len(killed) < 6, "the run was not killed between its chunks"
    resumed = tmp_path / "resumed.json"
    code = subprocess.run([sys.executable, "-c", SLOW_RUN, *args, "--log", str(log),
                           "--resume", "--json", str(resumed)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert code.returncode == 0, code.stderr
    chunks = _chunks(log)
    # the logged chunks were not run again: 2 pairs x 3 chunks of 4 trials in all
    assert len(chunks) == 6 and chunks[:len(killed)] == killed
    whole = tmp_path / "whole.json"
    code = subprocess.run([sys.executable, "-c", SLOW_RUN, *args, "--json", str(whole)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert code.returncode == 0, code.stderr
    a, b = json.loads(resumed.read_text()), json.loads(whole.read_text())
    assert [r["trials"] for r in a] == [12, 12]
    assert _results_part(a) == _results_part(b)


def _chunks_so_far(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if '"kind": "chunk"' in line)


def _interrupt_after(chunks: int):
    seen = []

    def on_chunk(ego, opponent, finished, trials):
        seen.append((ego, opponent, finished))
        if len(seen) == chunks:
            raise KeyboardInterrupt

    return on_chunk, seen


def test_ctrl_c_keeps_the_finished_chunks_and_a_resume_completes_them(crossing18d, tmp_path):
    kwargs = dict(trials=12, seed=4, progress=False, chunk=4)
    egos, opponents = ["lane-keep"], ["noisily-rational", "random"]
    whole, _ = compare(crossing18d, egos, opponents, **kwargs)
    path = tmp_path / "run.log.jsonl"
    log = RunLog.open(path, command="test", config={"n": 1})
    on_chunk, seen = _interrupt_after(4)  # the whole first pair, a chunk of the second
    with pytest.raises(EvaluationInterrupted) as info:
        compare(crossing18d, egos, opponents, log=log, on_chunk=on_chunk, **kwargs)
    rows = info.value.rows
    assert [(r.opponent, r.trials) for r in rows] == [("noisily-rational", 12), ("random", 4)]
    assert info.value.log == path
    assert rows[0].as_dict() == whole[0].as_dict() | {"timing": rows[0].as_dict()["timing"]}
    assert len(_chunks(path)) == 4
    resumed_log = RunLog.open(path, command="test", config={"n": 1}, resume=True)
    on_chunk, seen = _interrupt_after(-1)
    again, _ = compare(crossing18d, egos, opponents, log=resumed_log, on_chunk=on_chunk,
                       **kwargs)
    assert seen == [("lane-keep", "random", 8), ("lane-keep", "random", 12)]  # only the rest
    assert _results_part([r.as_dict() for r in again]) == _results_part(
        [r.as_dict() for r in whole])


def test_ctrl_c_in_the_cli_prints_the_partial_table_and_exits_130(tmp_path, monkeypatch,
                                                                  capsys):
    from dgshield.commands import compare as command

    on_chunk, _ = _interrupt_after(1)
    monkeypatch.setattr(command, "compare", functools.partial(compare, on_chunk=on_chunk))
    out = tmp_path / "rows.json"
    assert cli.main([*ARGS, "--json", str(out)]) == 130
    captured = capsys.readouterr()
    assert "noisily-rational" in captured.out and "random" not in captured.out
    assert "--resume" in captured.err and str(tmp_path / "rows.log.jsonl") in captured.err
    assert not out.exists() and len(_chunks(tmp_path / "rows.log.jsonl")) == 1


def test_resume_refuses_a_log_of_other_arguments(tmp_path, capsys):
    log = tmp_path / "run.log.jsonl"
    small = [a if a != "12" else "4" for a in ARGS]
    assert cli.main([*small, "--log", str(log)]) == 0
    capsys.readouterr()
    assert cli.main([*small, "--log", str(log), "--seed", "5", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "written with different arguments (seed: 4 in the log, 5 now)" in err
    assert cli.main(["table2", "--trials", "4", "--log", str(log), "--resume"]) == 2
    assert "was written by dgshield compare, not table2" in capsys.readouterr().err
    assert cli.main([*small, "--resume"]) == 2
    assert "--resume: expected --log PATH" in capsys.readouterr().err
    assert cli.main([*small, "--log", str(tmp_path / "none.jsonl"), "--resume"]) == 2
    assert "got no such file" in capsys.readouterr().err


def test_a_last_line_cut_short_by_a_kill_is_dropped(crossing18d, tmp_path):
    path = tmp_path / "run.log.jsonl"
    kwargs = dict(trials=8, seed=2, progress=False, chunk=4)
    first, _ = compare(crossing18d, ["lane-keep"], ["random"],
                       log=RunLog.open(path, command="t", config={}), **kwargs)
    text = path.read_text().splitlines()
    path.write_text("\n".join(text[:-1]) + "\n" + text[-1][:50])  # the last chunk half written
    on_chunk, seen = _interrupt_after(-1)
    again, _ = compare(crossing18d, ["lane-keep"], ["random"], on_chunk=on_chunk,
                       log=RunLog.open(path, command="t", config={}, resume=True), **kwargs)
    assert seen == [("lane-keep", "random", 8)]  # the cut chunk ran again
    assert len(_chunks(path)) == 2
    assert _results_part([again[0].as_dict()]) == _results_part([first[0].as_dict()])


def test_a_logged_result_reads_back_exactly_and_chunks_join_in_order(crossing18d):
    scenario = crossing18d.with_time_limit(3.0)
    from planners import LaneKeeper, NoisilyRationalHuman

    ids = np.arange(9)
    initial = scenario.sample_initial(1, ids)
    whole = simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=1, trials=ids,
                     initial=initial, record=False)
    back = result_from_record(json.loads(json.dumps(result_record(whole))))
    for name in ("trials", "outcome", "end_step", "completion_time_s", "min_failure_margin",
                 "active_steps", "intervention_steps", "violation_steps"):
        np.testing.assert_array_equal(getattr(back, name), getattr(whole, name))
        assert getattr(back, name).dtype == getattr(whole, name).dtype
    parts = [np.array([6, 7, 8]), np.array([2, 0, 1]), np.array([3, 4, 5])]
    done = [(p, simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=1, trials=ids[p],
                         initial=initial[p], record=False)) for p in parts]
    joined = assemble(done)
    reference = concatenate_results([whole])
    for name in ("trials", "outcome", "end_step", "completion_time_s", "min_failure_margin"):
        np.testing.assert_array_equal(getattr(joined, name), getattr(reference, name))


def test_two_identical_runs_write_the_same_json_but_for_the_timing(tmp_path):
    paths = [tmp_path / "a.json", tmp_path / "b.json"]
    for path in paths:
        assert cli.main([*ARGS, "--json", str(path)]) == 0
    a, b = (json.loads(p.read_text()) for p in paths)
    for row in a:
        assert set(row["timing"]) == {"wall_time_s", "ego_time_s", "planner_time_s",
                                      "shield_time_s"}
        assert not any(k.endswith("_time_s") for k in row if k != "time_limit_s")
    assert _results_part(a) == _results_part(b)
    assert a != b  # the timing differs: it is what was dropped


def test_rows_record_their_configuration_and_intervals(crossing18d):
    scenario = crossing18d.with_time_limit(6.0)
    (row,), results = compare(scenario, ["lane-keep"], ["noisily-rational"], trials=10, seed=3,
                              progress=False, keep_results=True)
    result = results[("lane-keep", "noisily-rational")]
    assert row.scenario_fingerprint == scenario_digest(scenario)
    assert row.scenario_fingerprint != scenario_digest(crossing18d)  # the time limit counts
    assert len(row.scenario_fingerprint) == 16
    assert (row.time_limit_s, row.backend, row.distribution) == (6.0, "local", "demo")
    n = result.num_trials
    assert row.completion_ci95 == wilson_interval(int(result.completed.sum()), n)
    assert row.timeout_ci95 == wilson_interval(int(result.timed_out.sum()), n)
    steps = int(result.active_steps.sum())
    assert row.intervention_ci95 == wilson_interval(int(result.intervention_steps.sum()), steps)
    assert row.violation_ci95 == wilson_interval(int((result.violation_steps > 0).sum()), n)
    d = row.as_dict()
    assert d["recovery_ci95"] == [None, None]  # no violation monitor: no recovery rate
    json.dumps(d, allow_nan=False)


def test_workers_give_the_rows_of_one_process_and_log_a_part_each(crossing18d, tmp_path):
    kwargs = dict(trials=6, seed=4, progress=False)
    local, _ = compare(crossing18d, ["lane-keep"], ["noisily-rational"], **kwargs)
    path = tmp_path / "run.log.jsonl"
    two, _ = compare(crossing18d, ["lane-keep"], ["noisily-rational"], workers=2,
                     log=RunLog.open(path, command="t", config={}), **kwargs)
    assert two[0].backend == "workers=2" and len(_chunks(path)) == 2

    def result_fields(row):
        return {k: v for k, v in _results_part([row.as_dict()])[0].items() if k != "backend"}

    assert result_fields(two[0]) == result_fields(local[0])


def test_the_tables_print_the_failure_intervals(crossing18d):
    from dgshield.commands.table2 import format_table2
    from dgshield.evaluation import format_table

    (row,), _ = compare(crossing18d.with_time_limit(3.0), ["lane-keep"], ["random"], trials=5,
                        seed=0, progress=False)
    lo, hi = row.failure_ci95
    text = f"{100 * lo:.1f}-{100 * hi:.1f}"
    assert text in format_table([row])
    assert "Wilson 95 % interval" in format_table2([row], ["lane-keep"], ["random"])
    assert text in format_table2([row], ["lane-keep"], ["random"])

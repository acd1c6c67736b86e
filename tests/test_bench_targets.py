"""dgshield bench targets: machine-checkable, judged per row, --check fails on a missed target.

Hand-made rows only: the suites themselves are slow and are not run here."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import pytest

from dgshield.bench._targets import judge, judge_rows, summary, target
from dgshield.commands import bench


def _row(name, **fields):
    return {"name": name, "unit": "us", **fields}


def test_a_row_passes_only_when_every_check_holds():
    goal = target("p50 <= 15 us, p99 <= 30 us", ("p50", "<=", 15), ("p99", "<=", 30))
    assert goal == {"target": "p50 <= 15 us, p99 <= 30 us",
                    "checks": [["p50", "<=", 15], ["p99", "<=", 30]]}
    ok = judge(_row("fast", p50=15.0, p99=29.9, **goal))
    assert ok["passed"] is True and "failed_checks" not in ok
    slow = judge(_row("slow", p50=12.0, p99=31.0, **goal))
    assert slow["passed"] is False
    assert slow["failed_checks"] == ["p99 = 31, expected <= 30"]


@pytest.mark.parametrize("op, bound, value, passed", [
    ("<", 2, 1.999, True), ("<", 2, 2.0, False),
    ("<=", 2, 2.0, True), ("<=", 2, 2.001, False),
    (">", 2, 2.001, True), (">", 2, 2.0, False),
    (">=", 2, 2.0, True), (">=", 2, 1.999, False),
    ("==", 0, 0, True), ("==", 0, 1, False),
])
def test_each_operator(op, bound, value, passed):
    assert judge(_row("r", value=value, **target("t", ("value", op, bound))))["passed"] is passed


@pytest.mark.parametrize("value", [None, math.nan, "n/a", True])
def test_a_missing_or_non_numeric_measurement_fails_its_target(value):
    row = _row("r", **target("value < 1 s", ("value", "<", 1)))
    if value is not None:
        row["value"] = value
    judged = judge(row)
    assert judged["passed"] is False and judged["failed_checks"][0].startswith("value = ")


def test_rows_without_checks_are_reported_only():
    bare = judge(_row("dense", p50=3.0))
    assert bare["passed"] is None and bare["target"] == "(reported)" and bare["checks"] == []
    said = judge(_row("monitor", p50=3.0, target="(reported: the monitor's cost)"))
    assert said["passed"] is None and said["target"] == "(reported: the monitor's cost)"
    json.dumps([bare, said])  # the rows stay JSON


@pytest.mark.parametrize("checks, error, match", [
    ((), ValueError, "at least one"),
    ((("p50", "~", 1),), ValueError, "op: expected one of"),
    ((("p50", "<="),), ValueError, r"expected \(field, op, bound\)"),
    ((("", "<=", 1),), TypeError, "field: expected a non-empty str"),
    ((("p50", "<=", "1"),), TypeError, "bound: expected a number"),
    ((("p50", "<=", math.nan),), TypeError, "bound: expected a number"),
])
def test_target_rejects_malformed_checks(checks, error, match):
    with pytest.raises(error, match=match):
        target("text", *checks)


def test_summary_and_check_exit_status(capsys):
    rows = judge_rows([
        _row("fast", p50=10.0, **target("p50 <= 15", ("p50", "<=", 15))),
        _row("slow", p50=20.0, **target("p50 <= 15", ("p50", "<=", 15))),
        _row("reported", p50=1.0),
    ])
    text, ok = summary(rows)
    assert not ok
    lines = text.splitlines()
    assert lines[0].startswith("PASS  fast") and lines[1].startswith("FAIL  slow")
    assert "p50 = 20, expected <= 15" in lines[1] and lines[2].startswith("----  reported")
    assert lines[-1] == "1 passed, 1 failed, 1 reported only (no target)"
    assert bench.check_exit(rows, check=True) == 1
    assert bench.check_exit(rows, check=False) == 0  # without --check: report only
    assert "FAIL  slow" in capsys.readouterr().err
    passing = judge_rows([rows[0], rows[2]])
    assert bench.check_exit(passing, check=True) == 0


def test_the_bench_command_judges_a_suite_and_check_fails_on_a_miss(monkeypatch, capsys):
    import types

    from dgshield import cli

    suite = types.SimpleNamespace(run=lambda quick: [
        _row("a", p50=1.0, **target("p50 <= 2", ("p50", "<=", 2))),
        _row("b", value=3.0, **target("value < 2 s", ("value", "<", 2))),
        _row("c", value=5.0)])
    monkeypatch.setattr(bench, "suites", lambda: ["fake"])
    monkeypatch.setattr(bench, "load_suite", lambda name: suite)
    assert cli.main(["bench", "fake", "--check"]) == 1
    captured = capsys.readouterr()
    rows = json.loads(captured.out)  # stdout stays JSON; the summary goes to stderr
    assert [r["passed"] for r in rows] == [True, False, None]
    assert "1 passed, 1 failed" in captured.err
    assert cli.main(["bench", "fake"]) == 0


def test_the_suites_state_targets_with_checks_not_free_text():
    """Every literal "target" key in the suites is a reported-only text; checked targets go
    through target(), whose checks name a field the row carries (read from the source)."""
    root = Path(bench.__file__).resolve().parents[1] / "bench"
    for path in sorted(root.glob("*.py")):
        if path.name.startswith("_"):
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Dict):
                for key, value in zip(node.keys, node.values, strict=True):
                    if isinstance(key, ast.Constant) and key.value == "target":
                        text = ast.literal_eval(value)
                        assert text.startswith("(reported"), (path.name, text)
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "target":
                checks = [ast.literal_eval(a) for a in node.args[1:]]
                assert checks, path.name
                target("t", *checks)  # well formed

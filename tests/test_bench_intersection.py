"""``dgshield bench intersection``: its rows are well formed, the step contains the update it
times (so its quantiles are at least the update's), every decision is a bounded control."""

from __future__ import annotations

import math

import pytest


def test_the_intersection_suite_times_a_step_that_contains_the_update():
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor")
    from dgshield.bench import intersection
    from dgshield.bench._targets import judge

    rows = {r["name"]: judge(r) for r in intersection.run(quick=True)}
    assert set(rows) == {"intersection-step", "intersection-update", "intersection-decision"}
    step, update = rows["intersection-step"], rows["intersection-update"]
    for row in rows.values():
        assert row["unit"] == "ms" and row["repeat"] > 0
        assert all(math.isfinite(row[k]) and row[k] > 0 for k in ("p50", "p99", "cpu_p50"))
        assert sum(row["reasons"].values()) == row["repeat"]
    # each step sample is its update plus the bound and the decision: elementwise larger
    assert step["p50"] >= update["p50"] and step["p99"] >= update["p99"]
    assert step["baseline"] == update["p50"]
    assert step["ratio_to_baseline"] == pytest.approx(step["p50"] / update["p50"])
    assert step["checks"] == [["p50", "<=", 5.0]] and step["passed"] in (True, False)
    assert update["passed"] is None

"""Registry names and the evaluation harness (rates recomputed here from the raw outcomes)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dgshield.evaluation import compare, format_table
from dgshield.registry import (
    ego_names,
    make_ego,
    make_opponent,
    opponent_names,
    register_ego,
    register_opponent,
)
from games.simulate import Outcome

REQUIRED_KEYS = {"failure_rate", "completion_rate", "incompletion_rate", "completion_time_mean",
                 "completion_time_std", "intervention_rate", "scenario", "ego", "opponent",
                 "trials", "seed"}
OPPONENTS = ["noisily-rational", "random", "deceptive"]


def test_the_issue_names_are_registered():
    assert "lane-keep" in ego_names()
    assert set(OPPONENTS) <= set(opponent_names())


def test_unknown_ego_lists_the_valid_names(crossing5d):
    with pytest.raises(ValueError, match=r"unknown ego 'mpc-9000': expected one of \[.*\]") as info:
        make_ego("mpc-9000", crossing5d)
    assert all(repr(name) in str(info.value) for name in ego_names())


def test_unknown_opponent_lists_the_valid_names(crossing5d):
    with pytest.raises(ValueError, match=r"unknown opponent 'ghost': expected one of") as info:
        make_opponent("ghost", crossing5d)
    assert all(repr(name) in str(info.value) for name in OPPONENTS)


def test_compare_with_an_unknown_name_raises(crossing5d):
    with pytest.raises(ValueError, match="unknown opponent 'ghost'"):
        compare(crossing5d, ["lane-keep"], ["ghost"], trials=2, seed=0, progress=False)
    with pytest.raises(ValueError, match="trials: expected >= 1, got 0"):
        compare(crossing5d, ["lane-keep"], ["random"], trials=0, seed=0, progress=False)


@pytest.mark.parametrize("name", ["", "a,b", "two words", "mpc+map"])
def test_registration_rejects_bad_names(name):
    with pytest.raises(ValueError, match="expected a non-empty name without commas, spaces or"):
        register_ego(name, lambda scenario: None, "bad")


def test_registration_rejects_taken_names():
    with pytest.raises(ValueError, match="opponent 'random' is registered already"):
        register_opponent("random", lambda scenario: None, "again")


def test_factories_pass_options(crossing5d):
    keeper = make_ego("lane-keep", crossing5d, target_speed=7.0)
    assert keeper.target_speed == 7.0
    assert make_opponent("noisily-rational", crossing5d, control_cost=3.0).control_cost == 3.0


def _check_rates(row):
    total = row.failure_rate + row.completion_rate + row.timeout_rate
    assert total == pytest.approx(1.0, abs=1e-12)
    assert row.incompletion_rate == pytest.approx(row.failure_rate + row.timeout_rate, abs=1e-12)
    for rate in (row.failure_rate, row.completion_rate, row.timeout_rate, row.intervention_rate):
        assert 0.0 <= rate <= 1.0


def test_compare_rows_against_the_raw_outcomes(crossing5d):
    rows, results = compare(crossing5d, ["lane-keep"], OPPONENTS, trials=50, seed=3,
                            progress=False, keep_results=True)
    assert [(r.ego, r.opponent) for r in rows] == [("lane-keep", o) for o in OPPONENTS]
    for row in rows:
        d = row.as_dict()
        assert REQUIRED_KEYS <= set(d)
        assert (d["scenario"], d["trials"], d["seed"]) == ("crossing-5d", 50, 3)
        _check_rates(row)
        res = results[(row.ego, row.opponent)]
        outcome = res.outcome
        assert row.failure_rate == np.mean(outcome == Outcome.FAILED)
        assert row.completion_rate == np.mean(outcome == Outcome.COMPLETED)
        assert row.timeout_rate == np.mean(outcome == Outcome.TIMEOUT)
        times = res.end_step[outcome == Outcome.COMPLETED] * crossing5d.dt
        if times.size:
            assert row.completion_time_mean == pytest.approx(times.mean(), rel=1e-12)
        if times.size > 1:
            assert row.completion_time_std == pytest.approx(np.std(times, ddof=1), rel=1e-12)
        assert row.intervention_rate == 0.0  # no shield yet
    # every pair ran on the same starts
    starts = [results[("lane-keep", o)].physical[:, 0] for o in OPPONENTS]
    np.testing.assert_array_equal(starts[0], starts[1])
    np.testing.assert_array_equal(starts[0], starts[2])
    table = format_table(rows)
    assert all(o in table for o in OPPONENTS) and "%" in table


def test_compare_is_reproducible(crossing5d):
    a, _ = compare(crossing5d, ["lane-keep"], ["noisily-rational"], trials=20, seed=8,
                   progress=False)
    b, _ = compare(crossing5d, ["lane-keep"], ["noisily-rational"], trials=20, seed=8,
                   progress=False)
    keys = REQUIRED_KEYS | {"timeout_rate"}
    assert {k: a[0].as_dict()[k] for k in keys} == {k: b[0].as_dict()[k] for k in keys}


def test_compare_on_crossing18d_small(crossing18d):
    rows, _ = compare(crossing18d.with_time_limit(3.0), ["lane-keep"], OPPONENTS, trials=10,
                      seed=0, progress=False)
    for row in rows:
        _check_rates(row)
        assert REQUIRED_KEYS <= set(row.as_dict())


def test_as_dict_has_no_nan(crossing5d):
    """With a 0.5 s limit nothing reaches x = 100 from x <= 55: mean and std are undefined and
    must be None in JSON, never NaN."""
    rows, _ = compare(crossing5d.with_time_limit(0.5), ["lane-keep"], ["random"], trials=5,
                      seed=0, progress=False)
    row = rows[0]
    assert row.completion_rate == 0.0 and math.isnan(row.completion_time_mean)
    d = row.as_dict()
    assert d["completion_time_mean"] is None and d["completion_time_std"] is None
    assert not any(isinstance(v, float) and math.isnan(v) for v in d.values())
    json.dumps(d, allow_nan=False)
    assert "-" in format_table(rows)


def test_policy_objects_can_be_passed_by_name(crossing5d):
    from planners import LaneKeeper, RandomInBound

    rows, _ = compare(crossing5d, [("slow-keeper", LaneKeeper(target_speed=5.0))],
                      [("uniform", RandomInBound())], trials=5, seed=0, progress=False)
    assert (rows[0].ego, rows[0].opponent) == ("slow-keeper", "uniform")

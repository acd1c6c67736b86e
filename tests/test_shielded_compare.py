"""Shielded egos through the registry and the evaluation harness (stub value source)."""

import numpy as np
import pytest
from stub_values import Brake, CautiousQ

import games
from dgshield.evaluation import compare
from dgshield.registry import ValueSource, make_ego, register_value_source
from shield.core import ShieldConfig

SC = games.scenario("crossing-5d")


def _source(scenario):
    if scenario.name != "crossing-5d":
        raise ValueError(f"stub-cautious: expected crossing-5d, got {scenario.name}")
    return ValueSource(CautiousQ(), Brake(), None)


register_value_source("stub-cautious", _source, "test stub", replace=True)


def test_shielded_ego_intervenes_and_is_reported():
    rows, results = compare(SC, ["lane-keep", "lane-keep+stub-cautious"], ["noisily-rational"],
                            trials=50, seed=0, progress=False, keep_results=True,
                            shield_config=ShieldConfig(mode="switch", monitor="value"))
    plain, shielded = rows
    assert plain.intervention_rate == 0.0 and shielded.intervention_rate > 0.0
    assert shielded.ego == "lane-keep+stub-cautious"
    assert shielded.planner_time_s >= 0 and shielded.shield_time_s > 0
    result = results[("lane-keep+stub-cautious", "noisily-rational")]
    # once past x = 70 the ego brakes every step: no trial completes, none moves after stopping
    assert not result.completed.any()
    assert np.all(result.physical[:, -1, 0] < 100.0)


def test_unknown_value_source_and_wrong_scenario_are_clear_errors():
    with pytest.raises(ValueError, match="unknown value source 'nope'"):
        make_ego("lane-keep+nope", SC)
    with pytest.raises(ValueError, match="stub-cautious: expected crossing-5d"):
        make_ego("lane-keep+stub-cautious", games.scenario("crossing-18d"))


def _calibrated_source(scenario):
    src = _source(scenario)
    return ValueSource(src.value_function, src.fallback, None,
                       shield_config=ShieldConfig(mode="switch", monitor="value", margin=5.0),
                       origin={"value_source": "stub", "calibration": {"seed": 1}})


register_value_source("stub-calibrated", _calibrated_source, "test stub with a config",
                      replace=True)


def test_rows_record_the_sources_shield_and_the_library():
    """The source's own configuration runs when nothing overrides it (margin 5: it intervenes
    earlier than at margin 0), every row says which configuration ran and where it came from,
    and an override is recorded as one."""
    (own,), _ = compare(SC, ["lane-keep+stub-calibrated"], ["noisily-rational"], trials=20,
                        seed=0, progress=False)
    (over,), _ = compare(SC, ["lane-keep+stub-calibrated"], ["noisily-rational"], trials=20,
                         seed=0, progress=False, shield_overrides={"margin": 0.0})
    assert own.shield_record["config"]["margin"] == 5.0
    assert own.shield_record["config_from"] == "value source"
    assert own.shield_record["calibration"] == {"seed": 1}
    assert over.shield_record["config"]["margin"] == 0.0
    assert over.shield_record["overrides"] == {"margin": 0.0}
    assert own.intervention_rate > over.intervention_rate
    assert own.library["version"] and "git_commit" in own.library
    plain, _ = compare(SC, ["lane-keep"], ["noisily-rational"], trials=5, seed=0, progress=False)
    assert plain[0].shield_record is None


def test_wilson_interval_against_known_values_and_the_exact_binomial_tail():
    """Closed-form values (k = 0: upper bound z^2 / (n + z^2)) and the coverage of the interval,
    summed exactly over the binomial distribution."""
    from math import comb

    from dgshield.evaluation import wilson_interval

    lo, hi = wilson_interval(0, 1000)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.003827, abs=2e-6)
    lo, hi = wilson_interval(10, 1000)
    # by hand: centre 0.011875, half-width 0.006434
    assert (lo, hi) == (pytest.approx(0.005441, abs=2e-6), pytest.approx(0.018309, abs=2e-6))
    n, p = 200, 0.03
    pmf = [comb(n, k) * p ** k * (1 - p) ** (n - k) for k in range(n + 1)]
    covered = sum(pmf[k] for k in range(n + 1)
                  if wilson_interval(k, n)[0] <= p <= wilson_interval(k, n)[1])
    assert covered > 0.90  # Wilson's actual coverage near 95 %, never far below
    with pytest.raises(ValueError):
        wilson_interval(3, 2)

"""Shielded egos through the registry and the evaluation harness (stub value source)."""

import numpy as np
import pytest

import games
from shield.core import ShieldConfig
from shield.evaluation import compare
from shield.registry import ValueSource, make_ego, register_value_source

SC = games.scenario("crossing-5d")


class CautiousQ:
    """Certifies only while the ego is far from the crossing line (a stub with a clear answer)."""

    def value(self, z):
        return 70.0 - z.physical[:, 0]

    def q_value(self, z, u):
        return 70.0 - z.physical[:, 0] - 0.0 * u[:, 0]


class Brake:
    def control(self, z):
        return np.tile([-6.0, 0.0], (z.physical.shape[0], 1))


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

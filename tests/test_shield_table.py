"""The split of the intervention rate in ``dgshield shield-table``, against hand-computed counts."""

from types import SimpleNamespace

import numpy as np
import pytest

from dgshield.commands.shield_table import interventions_by_nominal_outcome


def _result(failed=None, steps=None, hits=None):
    return SimpleNamespace(failed=np.asarray(failed if failed is not None else [], dtype=bool),
                           active_steps=np.asarray(steps if steps is not None else []),
                           intervention_steps=np.asarray(hits if hits is not None else []))


def test_split_by_whether_the_unshielded_planner_failed():
    # unshielded: trials 1 and 3 fail; shielded run: steps and interventions per trial
    baseline = _result(failed=[False, True, False, True])
    shielded = _result(steps=[40, 50, 30, 20], hits=[0, 10, 3, 20])
    out = interventions_by_nominal_outcome(shielded, baseline)
    assert out["intervention_rate_nominal_safe"] == pytest.approx(3 / 70)
    assert out["intervention_rate_nominal_unsafe"] == pytest.approx(30 / 70)
    assert out["untouched_rate_nominal_safe"] == pytest.approx(1 / 2)


def test_no_trials_of_a_kind_gives_none_not_nan():
    out = interventions_by_nominal_outcome(_result(steps=[10, 10], hits=[1, 0]),
                                            _result(failed=[False, False]))
    assert out["intervention_rate_nominal_unsafe"] is None
    assert out["intervention_rate_nominal_safe"] == pytest.approx(0.05)
    assert out["untouched_rate_nominal_safe"] == pytest.approx(0.5)


def test_results_on_different_trials_are_refused():
    with pytest.raises(ValueError, match="same 3 trials"):
        interventions_by_nominal_outcome(_result(steps=[1, 2], hits=[0, 0]),
                                          _result(failed=[False, True, False]))

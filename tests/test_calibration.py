"""Calibrated belief thresholds (``games.calibration``, ``dgshield record`` / ``calibrate``) on
synthetic data where the answer is known, and the guarantee checked by repetition."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from games.calibration import (
    calibrate_thresholds,
    conformal_threshold,
    one_step_per_trajectory,
    out_of_bound_rates,
)
from games.hypotheses import BoxSet, HypothesisSpace, make_family


def _space():
    """Two 1-D types on [-2, 2]: A = [-2, 0], B = [0.5, 2]."""
    fam = make_family("type", [("A", BoxSet((-2.0,), (0.0,))), ("B", BoxSet((0.5,), (2.0,)))],
                      0.2, 1.0, (0,))
    return HypothesisSpace((fam,), (-2.0,), (2.0,))


def _log(rng, trajectories, steps=5):
    """Actions always in A only, with b_A ~ U(0, 1): A's score is b_A, so the out-of-bound rate
    at threshold eps is exactly P(b_A < eps) = eps (for eps <= 1/2, the cap)."""
    n = trajectories * steps
    b_a = rng.uniform(0.0, 1.0, n)
    belief = np.stack([b_a, 1.0 - b_a], axis=1)
    return (np.zeros((n, 1)), belief, np.full((n, 1), -1.0),
            np.repeat(np.arange(trajectories), steps))


def test_conformal_threshold_is_the_kth_smallest_score():
    s = np.arange(1, 100) / 100.0  # 99 scores
    assert conformal_threshold(s, 0.05) == pytest.approx(s[4])  # k = floor(0.05 * 100) = 5
    assert conformal_threshold(s, 0.005) == 0.0  # k = 0: every hypothesis plausible
    with pytest.raises(ValueError, match="alpha"):
        conformal_threshold(s, 1.5)
    with pytest.raises(ValueError, match="finite"):
        conformal_threshold([np.nan], 0.1)


def test_one_step_per_trajectory_picks_each_trajectory_once():
    ids = np.repeat([3, 1, 7], [4, 2, 5])
    picked = one_step_per_trajectory(ids, seed=0)
    assert sorted(ids[picked].tolist()) == [1, 3, 7]


def test_calibration_meets_its_guarantee_on_synthetic_data():
    """The out-of-bound rate at the calibrated threshold is eps itself here, and split conformal
    promises E[rate] = k / (n + 1) <= alpha (uniform scores have no ties): checked over 400
    repetitions within 4 standard errors; a held-out log's rate equals the threshold."""
    space, alpha, n = _space(), 0.1, 300
    rng = np.random.default_rng(0)
    rates = []
    for rep in range(400):
        cal = calibrate_thresholds(space, *_log(rng, n), alpha, seed=rep)
        # score = 2 * b_A in joint units (size 2); eps = lambda / 2 = the k-th smallest b_A
        rates.append(cal.thresholds[0])  # the true rate P(b_A < eps) = eps
    rates = np.array(rates)
    k = math.floor(alpha * (n + 1))
    expected = k / (n + 1)
    # the joint score is 2 b_A and eps = lambda / 2 = b_A's k-th smallest: rate = eps exactly
    se = rates.std(ddof=1) / math.sqrt(rates.size)
    assert abs(rates.mean() - expected) < 4 * se + 1e-12
    assert rates.mean() <= alpha
    assert np.all(np.abs(rates - alpha) < 0.08)  # 4.6 sd of Beta(k, n + 1 - k)
    held = out_of_bound_rates(space, *_log(rng, 5000), cal.thresholds)
    assert held["per_trajectory_step"] == pytest.approx(cal.thresholds[0], abs=0.01)


def test_calibration_caps_and_flags_infeasible_data():
    space = _space()
    rng = np.random.default_rng(1)
    physical, belief, action, traj = _log(rng, 200)
    high = calibrate_thresholds(space, physical, belief, action, traj, 0.9)
    assert high.capped and high.thresholds[0] == pytest.approx(0.5)
    outside = np.full_like(action, 0.25)  # in the gap between A and B: outside every set
    bad = calibrate_thresholds(space, physical, belief, outside, traj, 0.1)
    assert not bad.feasible and bad.thresholds[0] == 0.0


def test_record_and_calibrate_commands_round_trip(tmp_path, crossing18d, capsys):
    from dgshield.cli import main

    log1, log2 = tmp_path / "a.npz", tmp_path / "b.npz"
    assert main(["record", "--scenario", "crossing-18d", "--trials", "40", "--seed", "1",
                 "--out", str(log1)]) == 0
    assert main(["record", "--scenario", "crossing-18d", "--trials", "40", "--seed", "2",
                 "--out", str(log2)]) == 0
    out = tmp_path / "cal.json"
    assert main(["calibrate", "--scenario", "crossing-18d", "--data", str(log1), "--holdout",
                 str(log2), "--alpha", "0.2", "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    assert len(record["calibration"]["thresholds"]) == len(crossing18d.hypotheses.families)
    assert record["data_metadata"]["opponent"] == "noisily-rational"
    with np.load(log1, allow_pickle=False) as data:  # no pickles in the log
        assert data["true_type"].shape == (40,) and set(data["true_type"]) <= {0, 1}
    # a projected opponent's log is refused (it never leaves the bound)
    projected = tmp_path / "p.npz"
    assert main(["record", "--scenario", "crossing-18d", "--opponent", "deceptive", "--trials",
                 "5", "--out", str(projected)]) == 0
    assert main(["calibrate", "--scenario", "crossing-18d", "--data", str(projected),
                 "--alpha", "0.1"]) == 2
    assert "projected" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a file")
    assert main(["calibrate", "--scenario", "crossing-18d", "--data", str(bad), "--alpha",
                 "0.1"]) == 2
    assert "expected a dgshield record file" in capsys.readouterr().err


def test_with_thresholds_changes_the_bound_only(crossing18d):
    sc = crossing18d.with_thresholds([0.4, 0.1])
    assert [f.threshold for f in sc.hypotheses.families] == [0.4, 0.1]
    assert sc.updater.space is sc.hypotheses
    z = crossing18d.sample_initial(0, np.arange(3), None)
    u = np.zeros((3, crossing18d.hypotheses.control_dim))
    b0 = crossing18d.updater.update(z.belief, z.physical, u)
    assert np.allclose(sc.updater.update(z.belief, z.physical, u), b0)


def test_grid_values_of_other_thresholds_are_told_apart(crossing5d):
    """A scenario rebuilt with calibrated thresholds has another grid fingerprint, so values
    solved for the old thresholds are not loaded for it."""
    from learned_values.grid.io import scenario_fingerprint

    calibrated = crossing5d.with_thresholds([0.5])
    assert scenario_fingerprint(calibrated) != scenario_fingerprint(crossing5d)
    assert scenario_fingerprint(crossing5d.with_thresholds([0.2])) == scenario_fingerprint(
        crossing5d)


def test_solve_grid_threshold_builds_the_calibrated_scenario(crossing5d):
    """``dgshield solve-grid --threshold EPS`` records ``threshold`` in the scenario options, so
    the solution's scenario (rebuilt by ``table1 --solution``) is the one ``with_thresholds``
    gives; thresholds outside (0, 1) are refused."""
    import argparse

    import games
    from dgshield.commands import solve_grid
    from learned_values.grid.io import scenario_fingerprint

    parser = argparse.ArgumentParser()
    solve_grid.add_arguments(parser)
    options = solve_grid.scenario_options(parser.parse_args(["--threshold", "0.5"]))
    assert options == {"threshold": 0.5}
    rebuilt = games.scenario("crossing-5d", **options)
    assert scenario_fingerprint(rebuilt) == scenario_fingerprint(crossing5d.with_thresholds([0.5]))
    assert solve_grid.scenario_options(parser.parse_args([])) == {}
    for bad in ("0", "1", "1.5"):
        with pytest.raises(ValueError, match="--threshold"):
            solve_grid.scenario_options(parser.parse_args(["--threshold", bad]))


def test_solve_grid_log_lines_survive_no_progress(capsys):
    """``--no-progress --log-every N`` drops the bars but keeps a line every N iterations."""
    import argparse

    from dgshield.commands import solve_grid

    parser = argparse.ArgumentParser()
    solve_grid.add_arguments(parser)
    args = parser.parse_args(["--no-progress", "--log-every", "2"])
    progress, bars = solve_grid.progress_reporter(args, solve_grid.DEFAULT_SETTINGS, 0.0)
    for k in range(1, 6):
        progress("robust", k, 10.0 ** -k)
    lines = capsys.readouterr().out.splitlines()
    assert [int(line.split()[2]) for line in lines] == [1, 2, 4] and not bars

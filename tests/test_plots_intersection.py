"""Figures of an intersection-neural trial (dgshield.plots_intersection): files, the drawn modes
against an independent run of the predictor, the mask, interventions, refusals."""

from __future__ import annotations

from dataclasses import replace

import matplotlib.image
import numpy as np
import pytest

import games
from dgshield import plots
from dgshield import plots_intersection as pi
from dgshield.registry import make_ego, make_opponent
from games.simulate import simulate
from learned_values.predictor import load_updater
from shield.reasons import Reason

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIME_LIMIT_S = 2.0          # 20 steps: snapshots at 0, 7, 13, 20 (two with a full history)
HISTORY = 11
# the predictor's network runs in float32 and its rounding depends on the batch size: the
# figure's batch (one trial's steps) and the simulation's (the trials) differ by ~1e-5 m, ~1e-6
FLOAT32_M, FLOAT32_WEIGHT = 1e-4, 1e-5


@pytest.fixture(scope="module")
def run():
    scenario = games.scenario("intersection-neural", updater=load_updater()).with_time_limit(
        TIME_LIMIT_S)
    result = simulate(scenario, make_ego("lane-keep", scenario),
                      make_opponent("generator-drivers", scenario), seed=0, trials=range(2),
                      record=True)
    return scenario, result


def _by_gid(artist, gid):
    return [a for a in artist.findobj() if a.get_gid() == gid]


def _independent_prediction(scenario, result, trial, step):
    """The bundled predictor on the recorded physical states x_{t-10} .. x_t (not the belief)."""
    assert step >= HISTORY - 1
    frames = result.physical[trial, step - HISTORY + 1:step + 1][None]
    means, weights = load_updater().predictor.predict(frames)
    return means[0], weights[0]


def test_writes_two_pngs_per_trial_through_write_pair_figures(run, tmp_path):
    import matplotlib.pyplot as plt

    scenario, result = run
    open_before = plt.get_fignums()
    for trial in range(2):
        paths = plots.write_pair_figures(scenario, result, directory=tmp_path / "out",
                                         stem=f"pair{trial}", trial=trial, title="a vs b", dpi=40)
        assert [p.name for p in paths] == [f"pair{trial}_snapshot.png", f"pair{trial}_belief.png"]
        for path in paths:
            assert path.read_bytes()[:8] == PNG_SIGNATURE
            assert matplotlib.image.imread(path)[..., :3].std() > 0.05
    assert plt.get_fignums() == open_before


@pytest.mark.parametrize("trial", [0, 1])
def test_drawn_modes_are_the_predictors_and_masked_ones_are_not_drawn(run, trial):
    scenario, result = run
    fig = pi.mode_snapshot_figure(scenario, result, trial=trial, snapshots=4)
    steps = plots.snapshot_steps(int(result.end_step[trial]), 4)
    masked_seen = 0
    for ax, step in zip(fig.axes, steps, strict=True):
        if step < HISTORY - 1:
            continue
        means, weights = _independent_prediction(scenario, result, trial, int(step))
        start = result.physical[trial, step, 4:6]
        for k in range(weights.size):
            lines = _by_gid(ax, f"mode_m{k + 1}")
            if weights[k] >= scenario.hypotheses.families[0].threshold:
                (line,) = lines
                np.testing.assert_allclose(line.get_xydata(), np.vstack([start, means[k]]),
                                           atol=FLOAT32_M)
            else:
                assert lines == []
                masked_seen += 1
    assert masked_seen > 0       # the check above saw the mask at work


def test_predictions_agree_with_the_recorded_belief(run):
    scenario, result = run
    pred = pi.mode_predictions(scenario, result, trial=0)
    end = int(result.end_step[0])
    k = scenario.updater.layout.num_modes
    assert pred.paths.shape[:2] == (end + 1, k) and pred.weights.shape == (end + 1, k)
    np.testing.assert_allclose(pred.weights[:-1], result.belief[0, 1:end + 1, :k],
                               atol=FLOAT32_WEIGHT)
    assert pred.threshold == 0.05
    fig = pi.mode_weight_figure(scenario, result, trial=0)
    for m in range(k):
        (line,) = _by_gid(fig, f"weight_m{m + 1}")
        np.testing.assert_allclose(line.get_ydata(), pred.weights[:, m])
        np.testing.assert_allclose(line.get_xdata(), np.arange(end + 1) * result.dt)
    (count,) = _by_gid(fig, "plausible_count")
    np.testing.assert_array_equal(count.get_ydata(), (pred.weights >= 0.05).sum(axis=1))


def test_interventions_are_marked_as_in_the_crossing_figures(run):
    scenario, result = run
    intervened = np.zeros(result.intervened.shape, dtype=bool)
    codes = np.full(intervened.shape, int(Reason.CERTIFIED), dtype=np.int16)
    intervened[0, [3, 4, 12]] = True
    codes[0, [3, 4, 12]] = int(Reason.SWITCHED)
    marked = replace(result, intervened=intervened, intervention_code=codes)
    snap = pi.mode_snapshot_figure(scenario, marked, trial=0, snapshots=2)
    (markers,) = _by_gid(snap.axes[-1], "intervention_SWITCHED")
    np.testing.assert_allclose(markers.get_xydata(), result.physical[0, [3, 4, 12], 0:2])
    assert _by_gid(snap.axes[0], "intervention_SWITCHED") == []      # nothing yet at t = 0
    labels = [t.get_text() for legend in snap.legends for t in legend.get_texts()]
    assert "shield intervened: SWITCHED" in labels
    bands = _by_gid(pi.mode_weight_figure(scenario, marked, trial=0), "intervention_SWITCHED")
    assert len(bands) == 4                                            # two runs x two panels


def test_refusals(run):
    scenario, result = run
    crossing = games.scenario("crossing-5d")
    with pytest.raises(ValueError, match="expected one of intersection-neural"):
        pi.mode_predictions(crossing, result)
    with pytest.raises(ValueError, match="recorded with trajectories"):
        pi.mode_snapshot_figure(scenario, replace(result, physical=None, belief=None))
    kinematic = games.scenario("intersection-neural").with_time_limit(TIME_LIMIT_S)
    with pytest.raises(ValueError, match="predictor output"):     # simulated with another one
        pi.mode_weight_figure(kinematic, result)
    with pytest.raises(ValueError, match="stem"):
        pi.write_mode_figures(scenario, result, directory="/tmp", stem="a/b")

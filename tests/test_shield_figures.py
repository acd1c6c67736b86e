"""Figures that show the shield (dgshield.plots, dgshield.animation, dgshield replay): reason
markers, trial selection, file types, and the animation of a hand-made trajectory."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from PIL import Image
from stub_values import Brake, CautiousQ

import games
from dgshield import animation, cli, plots
from dgshield.evaluation import compare
from dgshield.registry import ValueSource, register_value_source
from dgshield.trajectories import load_trajectories, save_trajectories
from games.simulate import Outcome, SimulationResult
from shield.core import ShieldConfig
from shield.reasons import Reason

SC = games.scenario("crossing-5d")
STEPS = 10
MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}


def hand_made(outcomes=(Outcome.TIMEOUT,), steps: int = STEPS) -> SimulationResult:
    """Trials of ``steps`` steps on crossing-5d: the ego drives along y = 2 from x = 50 at
    10 m/s, the human waits at y = 10; trial 0 switches on steps 2-4 and blends on step 7."""
    n = len(outcomes)
    t = np.arange(steps + 1) * SC.dt
    physical = np.zeros((n, steps + 1, 4))
    physical[..., 0] = 50.0 + 10.0 * t
    physical[..., 1], physical[..., 2], physical[..., 3] = 2.0, 10.0, 10.0
    belief = np.tile([0.5, 0.5], (n, steps + 1, 1))
    intervened = np.zeros((n, steps), dtype=bool)
    codes = np.full((n, steps), int(Reason.CERTIFIED), dtype=np.int16)
    intervened[0, [2, 3, 4, 7]] = True
    codes[0, [2, 3, 4]] = int(Reason.SWITCHED)
    codes[0, 7] = int(Reason.BLENDED)
    zeros = np.zeros(n)
    return SimulationResult(
        trials=np.arange(n), outcome=np.asarray([int(o) for o in outcomes]),
        end_step=np.full(n, steps), completion_time_s=np.full(n, np.nan),
        intervention_steps=intervened.sum(axis=1), active_steps=np.full(n, steps),
        min_failure_margin=zeros, dt=SC.dt, wall_time_s=0.0, ego_time_s=0.0, physical=physical,
        belief=belief, ego_controls=np.zeros((n, steps, 2)),
        opponent_controls=np.zeros((n, steps, 1)), intervened=intervened,
        intervention_code=codes)


def _gid(fig, gid):
    return [a for a in fig.findobj() if a.get_gid() == gid]


def _legend_labels(fig):
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


def test_snapshot_marks_the_intervention_steps_by_reason():
    result = hand_made()
    fig = plots.snapshot_figure(SC, result, snapshots=2)            # panels at steps 0 and 10
    labels = _legend_labels(fig)
    assert "shield intervened: SWITCHED" in labels and "shield intervened: BLENDED" in labels
    assert not any("CERTIFIED" in label for label in labels)
    switched, blended = _gid(fig, "intervention_SWITCHED"), _gid(fig, "intervention_BLENDED")
    assert len(switched) == 1 and len(blended) == 1                 # nothing yet at step 0
    np.testing.assert_allclose(switched[0].get_xdata(), result.physical[0, [2, 3, 4], 0])
    np.testing.assert_allclose(blended[0].get_xdata(), result.physical[0, [7], 0])
    assert switched[0].get_marker() != blended[0].get_marker()
    assert switched[0].get_markerfacecolor() != blended[0].get_markerfacecolor()


def test_belief_figure_bands_cover_the_intervention_time_spans():
    result = hand_made()
    fig = plots.belief_figure(SC, result)
    (switched,), (blended,) = _gid(fig, "intervention_SWITCHED"), _gid(fig, "intervention_BLENDED")
    assert switched.get_x() == pytest.approx(2 * SC.dt)
    assert switched.get_x() + switched.get_width() == pytest.approx(5 * SC.dt)
    assert blended.get_x() == pytest.approx(7 * SC.dt)
    assert blended.get_width() == pytest.approx(SC.dt)
    assert any("SWITCHED" in label for label in _legend_labels(fig))


def test_a_result_without_reasons_is_marked_as_intervened_and_an_unshielded_one_not_at_all():
    plain = plots.snapshot_figure(SC, replace(hand_made(), intervention_code=None))
    assert "shield intervened" in _legend_labels(plain)
    assert _gid(plain, "intervention_intervened")
    quiet = hand_made()
    quiet = replace(quiet, intervened=np.zeros_like(quiet.intervened))
    fig = plots.snapshot_figure(SC, quiet)
    assert not any(label.startswith("shield") for label in _legend_labels(fig))


def test_a_tiny_shielded_run_records_and_draws_its_reasons():
    register_value_source("stub-figures", lambda sc: ValueSource(CautiousQ(), Brake(), None),
                          "test stub", replace=True)
    _, results = compare(SC, ["lane-keep+stub-figures"], ["noisily-rational"], trials=2, seed=0,
                         progress=False, keep_results=True, record=True,
                         shield_config=ShieldConfig(mode="switch", monitor="value"))
    (result,) = results.values()
    codes, intervened = result.intervention_code, result.intervened
    assert codes.shape == intervened.shape and intervened.any()
    assert set(codes[intervened].tolist()) <= {int(r) for r in Reason if r != Reason.CERTIFIED}
    assert np.all(codes[~intervened & (codes >= 0)] == int(Reason.CERTIFIED))
    names = set(plots.interventions(result, 0))
    assert names and names <= {r.name for r in Reason}
    labels = _legend_labels(plots.snapshot_figure(SC, result))
    assert {f"shield intervened: {n}" for n in names} <= set(labels)


@pytest.mark.parametrize(("spec", "expected"), [
    (None, [0]), ("", [0]), ("failed", [1, 3]), ("completed", [0]), ("timeout", [2]),
    ("intervened", [0]), ("3,0,3", [0, 3]), ("failed,completed", [0, 1, 3])])
def test_plot_trials_picks_the_named_trials(spec, expected):
    result = hand_made((Outcome.COMPLETED, Outcome.FAILED, Outcome.TIMEOUT, Outcome.FAILED))
    assert plots.select_trials(result, spec) == expected


@pytest.mark.parametrize(("spec", "match"), [("4", r"\[0, 4\)"), ("crashed", "failed")])
def test_plot_trials_rejects_what_it_cannot_pick(spec, match):
    with pytest.raises(ValueError, match=match):
        plots.select_trials(hand_made([Outcome.TIMEOUT] * 4), spec)


@pytest.mark.parametrize("fmt", plots.FIGURE_FORMATS)
def test_each_plot_format_writes_files_of_that_type(fmt, tmp_path):
    paths = plots.write_pair_figures(SC, hand_made(), directory=tmp_path, stem="pair", dpi=30,
                                     fmt=fmt)
    assert [p.name for p in paths] == [f"pair_snapshot.{fmt}", f"pair_belief.{fmt}"]
    for path in paths:
        head = path.read_bytes()[:400]
        if fmt == "svg":
            assert head.startswith(b"<?xml") and b"<svg" in head
        else:
            assert head.startswith(MAGIC[fmt])


def test_compare_plot_trials_failed_draws_the_failed_trials_in_the_format(tmp_path, monkeypatch):
    from dgshield.commands import compare as compare_command

    result = hand_made((Outcome.COMPLETED, Outcome.FAILED, Outcome.TIMEOUT))
    result = replace(result, physical=result.physical.copy())
    result.physical[1, -1, 0] = 90.0                     # trial 1 ends on the human: failed
    monkeypatch.setattr(compare_command, "compare",
                        lambda *a, **k: ([], {("ego", "opp"): result}))
    monkeypatch.setattr(compare_command, "format_table", lambda rows: "")
    _, written = compare_command.run_comparison(SC, ["ego"], ["opp"], trials=3, seed=0,
                                                plot_dir=tmp_path, plot_trials="failed",
                                                plot_format="pdf", progress=False)
    assert sorted(p.name for p in written) == [
        "crossing-5d_ego_vs_opp_trial1_belief.pdf", "crossing-5d_ego_vs_opp_trial1_snapshot.pdf"]
    saved = load_trajectories(tmp_path / "crossing-5d_trajectories.npz")
    np.testing.assert_array_equal(saved.results[("ego", "opp")].intervention_code,
                                  result.intervention_code)


def test_replay_writes_a_gif_with_a_frame_per_recorded_state(tmp_path, capsys):
    path = save_trajectories(tmp_path / "run.npz", SC, {("lane-keep", "still"): hand_made()},
                             seed=3)
    saved = load_trajectories(path)
    assert saved.metadata["scenario"] == "crossing-5d" and saved.metadata["seed"] == 3
    assert saved.metadata["pairs"][0]["trials"] == [0]
    out = tmp_path / "trial0.gif"
    assert cli.main(["replay", str(path), "--trial", "0", "--out", str(out), "--fps", "5"]) == 0
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.n_frames == STEPS + 1
    assert "11 frames" in capsys.readouterr().out


def test_replay_says_what_is_missing(tmp_path, monkeypatch, capsys):
    path = save_trajectories(tmp_path / "run.npz", SC, {("a", "b"): hand_made()}, seed=0)
    assert cli.main(["replay", str(path), "--trial", "1"]) == 2
    assert "trial: expected a number in [0, 1)" in capsys.readouterr().err
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    with pytest.raises(ValueError, match="MP4 needs ffmpeg"):
        animation.write_animation(SC, hand_made(), tmp_path / "x.mp4")
    with pytest.raises(ValueError, match=r"ending \.gif or \.mp4"):
        animation.write_animation(SC, hand_made(), tmp_path / "x.avi")

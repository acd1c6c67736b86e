"""Figures of a trial (dgshield.plots): files, their content against the recorded trajectories."""

from __future__ import annotations

from dataclasses import replace

import matplotlib
import matplotlib.image
import numpy as np
import pytest
from matplotlib.colors import to_rgba

import games
from dgshield import plots
from games.simulate import Outcome, simulate
from planners import LaneKeeper, NoisilyRationalHuman

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TRIALS = 3


@pytest.fixture(scope="module", params=["crossing-18d", "crossing-5d"])
def run(request):
    scenario = games.scenario(request.param)
    result = simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=0,
                      trials=range(TRIALS), record=True)
    return scenario, result


def _by_gid(fig_or_ax, gid):
    return [a for a in fig_or_ax.findobj() if a.get_gid() == gid]


def _end(result, trial):
    return int(result.end_step[trial])


def test_writes_two_valid_pngs(run, tmp_path):
    scenario, result = run
    import matplotlib.pyplot as plt

    backend, open_before = matplotlib.get_backend(), plt.get_fignums()
    target = tmp_path / "new" / "folder"
    paths = plots.write_pair_figures(scenario, result, directory=target, stem="pair",
                                     title="lane-keep vs noisily-rational", dpi=60)
    assert [p.name for p in paths] == ["pair_snapshot.png", "pair_belief.png"]
    figures = [plots.snapshot_figure(scenario, result), plots.belief_figure(scenario, result)]
    for path, fig in zip(paths, figures, strict=True):
        assert path.parent == target and path.is_file()
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        width, height = fig.get_size_inches() * 60                # Agg truncates to pixels
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[2] == 4
        assert abs(image.shape[0] - height) <= 1 and abs(image.shape[1] - width) <= 1
        assert image[..., :3].std() > 0.05          # not a blank canvas
    assert matplotlib.get_backend() == backend
    assert plt.get_fignums() == open_before         # nothing registered, nothing left open


@pytest.mark.parametrize("trial", [0, TRIALS - 1])
def test_paths_are_the_trials_positions_until_its_end(run, trial):
    scenario, result = run
    fig = plots.snapshot_figure(scenario, result, trial=trial)
    end = _end(result, trial)
    x = result.physical[trial, :end + 1]
    ego_expected = x[:, 0:2]                                    # both ego layouts start [x, y]
    human_expected = (x[:, 5:7] if scenario.name == "crossing-18d"
                      else np.stack([np.full(end + 1, 90.0), x[:, 3]], axis=-1))
    for gid, expected in (("ego_path", ego_expected), ("human_path", human_expected)):
        lines = _by_gid(fig, gid)
        assert len(lines) == plots.snapshot_steps(end, 4).size        # one per panel
        np.testing.assert_allclose(np.asarray(lines[0].get_xydata()), expected)


def test_snapshot_steps_spread_over_the_trial():
    for end in (1, 2, 3, 7, 69, 100):
        for count in (1, 2, 4, 6):
            steps = plots.snapshot_steps(end, count)
            if count == 1:
                np.testing.assert_array_equal(steps, [end])      # the final state
                continue
            assert steps[0] == 0 and steps[-1] == end and np.all(np.diff(steps) > 0)
            assert steps.size == min(count, end + 1)
            # evenly spread: each step within half a step of its ideal place
            if steps.size == count:
                assert np.all(np.abs(steps - np.linspace(0, end, count)) <= 0.5)
    np.testing.assert_array_equal(plots.snapshot_steps(9, 4), [0, 3, 6, 9])


def test_road_drawn_from_the_margins(run):
    scenario, result = run
    fig = plots.snapshot_figure(scenario, result)
    ax = next(ax for ax in fig.axes if _by_gid(ax, "ego_path"))
    edges = _by_gid(ax, "road_edge")
    (finish,) = _by_gid(ax, "finish")
    assert finish.get_xdata()[0] == scenario.margins.completion_x
    if scenario.name == "crossing-18d":                 # right edge y = 0, widening left edge
        x = np.asarray(edges[1].get_xdata())
        np.testing.assert_allclose(edges[0].get_ydata(), 0.0)
        np.testing.assert_allclose(edges[1].get_ydata(),
                                   np.clip(11.5 + (x - 60.0) * 11.0 / 30.0, 11.5, 22.5))
        assert not _by_gid(ax, "crossing_line")
    else:                                               # ego centre in [0.9, 10.6], line x = 90
        assert sorted(e.get_ydata()[0] for e in edges) == [0.9, 10.6]
        assert _by_gid(ax, "crossing_line")[0].get_xdata()[0] == 90.0


def test_snapshot_panels_and_times(run):
    scenario, result = run
    end = _end(result, 0)
    steps = plots.snapshot_steps(end, 4)
    assert steps[0] == 0 and steps[-1] == end and np.all(np.diff(steps) > 0)
    fig = plots.snapshot_figure(scenario, result, snapshots=4)
    panels = [ax for ax in fig.axes if _by_gid(ax, "ego_path")]
    assert len(panels) == steps.size
    for ax, step in zip(panels, steps, strict=True):
        assert f"t = {step * result.dt:.1f} s" in " ".join(t.get_text() for t in ax.texts)
        so_far = _by_gid(ax, "ego_path_so_far")[0]
        assert len(so_far.get_xdata()) == step + 1
    # the collision radius circle only on the last panel, with the margins' radius
    circles = [_by_gid(ax, "collision_radius") for ax in panels]
    assert [len(c) for c in circles] == [0] * (steps.size - 1) + [1]
    assert circles[-1][0].get_radius() == pytest.approx(scenario.margins.collision_radius)


def test_goal_circles_and_lines_follow_the_belief():
    scenario = games.scenario("crossing-18d")
    result = simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=3, trials=range(2),
                      record=True)
    goal_family = scenario.hypotheses.families[1]
    threshold = goal_family.threshold
    fig = plots.snapshot_figure(scenario, result, trial=1)
    steps = plots.snapshot_steps(_end(result, 1), 4)
    panels = [ax for ax in fig.axes if _by_gid(ax, "ego_path")]
    for ax, step in zip(panels, steps, strict=True):
        b_goal = result.belief[1, step, 2:11]                     # layout [b_P, b_S, b_g1..g9]
        plausible = b_goal >= threshold
        circles = _by_gid(ax, "goal")
        assert len(circles) == 9
        assert [c.center for c in circles] == [tuple(g) for g in games.scenarios.crossing18d.GOALS]
        assert len(_by_gid(ax, "goal_line")) == int(plausible.sum())
        grey = np.array([c.get_facecolor() == to_rgba(plots.RULED_OUT) for c in circles])
        np.testing.assert_array_equal(grey, ~plausible)
        # colour intensity grows with the belief: darker (less light) for a larger b
        order = np.argsort(b_goal[plausible])
        light = np.array([sum(c.get_facecolor()[:3]) for c in np.array(circles)[plausible]])
        assert np.all(np.diff(light[order]) <= 1e-12)


def test_type_verdict_next_to_the_human(run):
    scenario, result = run
    fig = plots.snapshot_figure(scenario, result)
    steps = plots.snapshot_steps(_end(result, 0), 4)
    panels = [ax for ax in fig.axes if _by_gid(ax, "ego_path")]
    for ax, step in zip(panels, steps, strict=True):
        b_type = result.belief[0, step, :2]                       # [b_pedestrian, b_segway]
        alive = [n for n, p in zip(("pedestrian", "segway"), b_type, strict=True) if p >= 0.2]
        expected = alive[0] if len(alive) == 1 else "?"
        assert expected in [t.get_text() for t in ax.texts]
        if scenario.name == "crossing-5d":
            assert not _by_gid(ax, "goal")                        # no goal family there


def test_belief_lines_in_seconds_until_the_end(run):
    scenario, result = run
    end = _end(result, 2)
    fig = plots.belief_figure(scenario, result, trial=2)
    for k, name in enumerate(("pedestrian", "segway")):
        (line,) = _by_gid(fig, f"belief_type_{name}")
        np.testing.assert_allclose(line.get_xdata(), np.arange(end + 1) * scenario.dt)
        np.testing.assert_allclose(line.get_ydata(), result.belief[2, :end + 1, k])
    thresholds = [ln.get_ydata()[0] for ln in fig.axes[0].lines if ln.get_linestyle() == "--"]
    assert thresholds == [pytest.approx(scenario.hypotheses.families[0].threshold)]
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, end * scenario.dt))
    heat = _by_gid(fig, "belief_goal")
    assert len(heat) == (1 if scenario.name == "crossing-18d" else 0)
    if heat:
        cells = heat[0].get_array()                               # (goals, T+1), masked < eps
        np.testing.assert_allclose(cells.data, result.belief[2, :end + 1, 2:11].T)
        eps_goal = scenario.hypotheses.families[1].threshold
        np.testing.assert_array_equal(cells.mask, result.belief[2, :end + 1, 2:11].T < eps_goal)


def test_outcome_in_the_title(run):
    scenario, result = run
    for trial in range(TRIALS):
        title = plots.snapshot_figure(scenario, result, trial=trial)._suptitle.get_text()
        t = result.end_step[trial] * scenario.dt
        word = {Outcome.COMPLETED: "completed", Outcome.FAILED: "failed",
                Outcome.TIMEOUT: "timed out"}[Outcome(result.outcome[trial])]
        assert f"{word} at {t:.1f} s" in title
    short = scenario.with_time_limit(0.5)
    timed = simulate(short, LaneKeeper(), NoisilyRationalHuman(), seed=0, trials=[0],
                     record=True)
    assert timed.outcome[0] == Outcome.TIMEOUT
    fig = plots.belief_figure(short, timed, title="short")
    assert fig._suptitle.get_text().endswith("timed out at 0.5 s")


def test_failure_names_the_violated_term():
    scenario = games.scenario("crossing-5d")
    # ego on the crossing line's left, the human standing in its lane: a collision follows
    x0 = np.array([[80.0, 3.0, 14.0, 3.0]])
    initial = games.JointState(x0, np.array([[0.5, 0.5]]))
    result = simulate(scenario, LaneKeeper(), NoisilyRationalHuman(noise_half_width=(0.0,)),
                      seed=0, initial=initial, record=True)
    assert result.outcome[0] == Outcome.FAILED
    x_end = result.physical[0, result.end_step[0]]
    assert np.hypot(x_end[0] - 90.0, x_end[1] - x_end[3]) < 3.0
    title = plots.snapshot_figure(scenario, result)._suptitle.get_text()
    assert "(collision)" in title


def test_recorded_without_trajectories_is_refused(tmp_path):
    scenario = games.scenario("crossing-5d")
    bare = simulate(scenario, LaneKeeper(), NoisilyRationalHuman(), seed=0, trials=range(2),
                    record=False)
    with pytest.raises(ValueError, match="recorded with trajectories"):
        plots.write_pair_figures(scenario, bare, directory=tmp_path, stem="x")
    assert not list(tmp_path.iterdir())


def test_bad_inputs(run, tmp_path):
    scenario, result = run
    other = games.scenario("crossing-5d" if scenario.name == "crossing-18d" else "crossing-18d")
    cases = [
        (dict(trial=TRIALS), ValueError, r"expected an index in \[0, 3\)"),
        (dict(trial=-1), ValueError, "expected an index"),
        (dict(trial=True), TypeError, "expected an integer index"),
        (dict(trial="0"), TypeError, "expected an integer index"),
        (dict(snapshots=0), ValueError, "expected an integer >= 1"),
        (dict(stem=""), ValueError, "expected a non-empty file name"),
        (dict(stem="a/b"), ValueError, "without separators"),
        (dict(dpi=0), ValueError, "expected an integer >= 10"),
    ]
    for kwargs, error, message in cases:
        args = dict(directory=tmp_path, stem="x") | kwargs
        with pytest.raises(error, match=message):
            plots.write_pair_figures(scenario, result, **args)
    with pytest.raises(ValueError, match="expected shape"):
        plots.write_pair_figures(other, result, directory=tmp_path, stem="x")
    with pytest.raises(TypeError, match="expected a games.simulate.SimulationResult"):
        plots.write_pair_figures(scenario, {"physical": result.physical}, directory=tmp_path,
                                 stem="x")
    cut = replace(result, belief=result.belief[:, :-1])
    with pytest.raises(ValueError, match="result.belief: expected shape"):
        plots.snapshot_figure(scenario, cut)

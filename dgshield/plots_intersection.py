"""Figures of one intersection-neural trial: snapshots with the predictor's modes, mode weights.

``write_mode_figures(scenario, result, directory=..., stem=...)`` writes, for one trial of a
``games.simulate.SimulationResult`` recorded with trajectories (``record=True``) on
``intersection-neural`` or ``intersection-neural-free`` (``dgshield.plots.write_pair_figures``
calls it for these scenarios, so ``dgshield compare --plot`` and ``dgshield table3 --plot`` write
the same files):

* ``<stem>_snapshot.<fmt>``: a few snapshot times side by side (``plots.snapshot_steps``). Each
  panel draws the road as the scenario defines it (the drivable area is where
  ``intersection.road_distance`` > 0, its zero level set the kerbs, the lane centre lines outside
  the intersection, the opponent's three route centrelines dotted, its stop line and the ego's
  target line ``y = 14 m``), both cars' paths (solid up to the panel's time, dotted after), their
  4.5 m x 1.8 m outlines at the panel's time (filled in the snapshot's colour; earlier snapshots
  as faded ghosts) and the predictor's plausible modes at that time: mode k's mean path of the
  opponent's rear axle over the next 8 s, one colour per mode index, line width and opacity
  growing with its weight, a dot every second; modes with weight below the scenario's mask
  threshold (0.05) are not drawn. Steps where a shield intervened are marked at the ego's
  position as in ``dgshield.plots`` (one style per ``shield.Reason``).
* ``<stem>_belief.<fmt>``: the K mode weights over time (one line per mode index, the same
  colours as the snapshot), the threshold as a dashed line with the masked band greyed, the
  number of plausible modes below, the snapshot times dotted and the shield's interventions as
  bands along the bottom (``plots.belief_figure``'s).

Where the modes come from (``mode_predictions``): the predictor itself is re-run. At step t the
belief ``b_t`` holds the ten past states x_{t-10} .. x_{t-1} (``games.modes.ModeLayout``); with
the recorded x_t they make the predictor's 11 frames, exactly as the updater does
(``TrajectoryModeUpdater.predict(b_t, x_t)``). So the panel at t shows the prediction made
having observed x_t, and the weight figure at t the same prediction's weights: these are the
weights of the recorded belief b_{t+1} (the updater writes them there), which the inferred bound
and the shield use from step t + 1 on. ``mode_predictions`` checks that agreement on the
recorded steps (to 1e-4: the network runs in float32, whose rounding depends on the batch, about
1e-6 in a weight and 1e-5 m in a position) and refuses a result simulated with another
predictor (ValueError). The mode
index is the order of the predictor's NMS (most probable raw mode first); it carries no identity
from one step to the next, so a colour is a rank of selection, not a manoeuvre.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from games.hypotheses import PLAUSIBILITY_TOL
from games.scenario import Scenario
from games.scenarios import intersection as ix
from games.simulate import SimulationResult

from . import plots

__all__ = ["ModePredictions", "mode_predictions", "mode_snapshot_figure", "mode_weight_figure",
           "write_mode_figures", "SCENARIOS"]

SCENARIOS = (ix.NAME, ix.FREE_NAME)
MODE_COLOURS = ("#e41a1c", "#377eb8", "#4daf4a", "#984ea3", "#ff7f00", "#a65628", "#f781bf",
                "#999999")
CAR_LENGTH, CAR_WIDTH = 4.5, 1.8          # the scenario's footprint (module docstring there)
REAR_OVERHANG = CAR_LENGTH - ix.FRONT_OVERHANG
ROAD_GRID_M = 0.25
PANEL_WIDTH_IN = 3.3
LEGEND_HEIGHT_IN = 2.1                    # title, x labels and the legend below the panels
AGREEMENT_TOL = 1e-4   # re-run vs recorded weights: the float32 network rounds by batch (~1e-6)


@dataclass(frozen=True)
class ModePredictions:
    """The predictor's output at every step of a trial (module docstring).

    ``paths (T+1, K, H, 2)``: mode k's predicted opponent rear-axle positions 0.1 .. H dt s after
    step t; ``weights (T+1, K)``; ``threshold``: the mask (weights below it are not plausible).
    """

    paths: np.ndarray
    weights: np.ndarray
    threshold: float

    def plausible(self) -> np.ndarray:
        """``(T+1, K)`` bool: weight >= threshold (``plots``' tolerance)."""
        return self.weights >= self.threshold - PLAUSIBILITY_TOL


def _check_scenario(scenario: Scenario):
    if not isinstance(scenario, Scenario) or scenario.name not in SCENARIOS:
        name = getattr(scenario, "name", type(scenario).__name__)
        raise ValueError(f"scenario: expected one of {', '.join(SCENARIOS)}, got {name!r}")
    updater = scenario.updater
    if not (callable(getattr(updater, "predict", None)) and hasattr(updater, "layout")):
        raise ValueError(f"scenario: expected a trajectory-mode updater (games.modes."
                         f"TrajectoryModeUpdater) as its learning dynamics, got "
                         f"{type(updater).__name__}")
    return updater


def mode_predictions(scenario: Scenario, result: SimulationResult,
                     trial: int = 0) -> ModePredictions:
    """Re-run the scenario's predictor at every step of ``trial`` (module docstring).

    ValueError for another scenario, a result without trajectories, or a result whose recorded
    weights are not this predictor's (simulated with another updater)."""
    updater = _check_scenario(scenario)
    tr = plots._trial(scenario, result, trial)
    paths, weights = updater.predict(tr.belief, tr.physical)
    weights = np.asarray(weights, np.float64)
    recorded = tr.belief[1:, updater.layout.weights]
    if recorded.size and not np.allclose(weights[:-1], recorded, rtol=0.0, atol=AGREEMENT_TOL):
        worst = float(np.max(np.abs(weights[:-1] - recorded)))
        raise ValueError(f"result: expected the weights recorded in b_(t+1) to be the scenario's "
                         f"predictor output at step t (a result simulated with this updater), "
                         f"got a difference of {worst:.3g}")
    return ModePredictions(paths=np.asarray(paths, np.float64), weights=weights,
                           threshold=float(scenario.hypotheses.families[0].threshold))


def _mode_colour(k: int) -> str:
    return MODE_COLOURS[k % len(MODE_COLOURS)]


# --- road and cars --------------------------------------------------------------------------
def _draw_road(ax, view) -> None:
    """The drivable area of ``intersection.road_distance`` and its markings (module docstring)."""
    (x_lo, x_hi), (y_lo, y_hi) = view
    xs = np.arange(x_lo, x_hi + ROAD_GRID_M, ROAD_GRID_M)
    ys = np.arange(y_lo, y_hi + ROAD_GRID_M, ROAD_GRID_M)
    gx, gy = np.meshgrid(xs, ys)
    d = ix.road_distance(np.stack([gx, gy], axis=-1))
    ax.contourf(xs, ys, d, levels=[0.0, np.inf], colors=[plots.ROAD_FILL], zorder=0)
    ax.contour(xs, ys, d, levels=[0.0], colors=[plots.ROAD_EDGE], linewidths=1.2, zorder=1)
    corner = ix.HALF_WIDTH + ix.KERB_RADIUS
    dash = dict(color="white", lw=1.2, ls=(0, (5, 4)), zorder=1)
    for sign in (-1.0, 1.0):     # centre lines outside the intersection
        ax.plot([0.0, 0.0], [sign * corner, sign * max(abs(y_lo), abs(y_hi))], **dash)
        ax.plot([sign * corner, sign * max(abs(x_lo), abs(x_hi))], [0.0, 0.0], **dash)
    for route in ix.ROUTES.values():
        s = np.linspace(route.project(np.array([-ix.CENTRE, y_hi])), ix.ROUTE_START + 60.0, 300)
        pts = route.point(s)[0]
        ax.plot(pts[:, 0], pts[:, 1], color=plots.HUMAN_COLOUR, lw=0.7, ls=":", alpha=0.5,
                zorder=1, gid="route")
    stop_y = ix.HALF_WIDTH + ix.KERB_RADIUS      # the opponent's front bumper stops here
    ax.plot([-ix.HALF_WIDTH, 0.0], [stop_y, stop_y], color="black", lw=1.6, zorder=1,
            gid="stop_line")
    ax.axhline(ix.TARGET_Y, color="black", lw=1.0, ls=(0, (1, 1.5)), zorder=1, gid="target")


def car_outline(state4: np.ndarray) -> np.ndarray:
    """Corners ``(4, 2)`` of a car's 4.5 m x 1.8 m body at ``[x, y, v, psi]`` (rear axle)."""
    x, y, _, psi = (float(v) for v in state4)
    lon = np.array([-REAR_OVERHANG, ix.FRONT_OVERHANG, ix.FRONT_OVERHANG, -REAR_OVERHANG])
    lat = 0.5 * CAR_WIDTH * np.array([-1.0, -1.0, 1.0, 1.0])
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([x + c * lon - s * lat, y + s * lon + c * lat], axis=-1)


def _draw_cars(ax, x: np.ndarray, colour, alpha: float, gid: str) -> None:
    for part, edge, name in ((x[0:4], plots.EGO_COLOUR, "ego"),
                             (x[4:8], plots.HUMAN_COLOUR, "opponent")):
        ax.add_patch(Polygon(car_outline(part), closed=True, fc=colour, ec=edge, lw=1.4,
                             alpha=alpha, zorder=5, gid=f"{name}_{gid}"))


def _draw_paths(ax, tr, step: int) -> None:
    for cols, colour, name in (((0, 1), plots.EGO_COLOUR, "ego"),
                               ((4, 5), plots.HUMAN_COLOUR, "opponent")):
        path = tr.physical[:, cols]
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.0, ls=":", alpha=0.5, zorder=4,
                gid=f"{name}_path")
        ax.plot(path[:step + 1, 0], path[:step + 1, 1], color=colour, lw=1.8, zorder=4,
                gid=f"{name}_path_so_far")


def _draw_modes(ax, tr, pred: ModePredictions, step: int) -> list[str]:
    """The plausible modes at ``step`` from the opponent's position; returns their text lines."""
    start = tr.physical[step, 4:6]
    per_second = int(round(1.0 / tr.dt))
    lines = []
    for k in np.argsort(-pred.weights[step], kind="stable"):
        w = float(pred.weights[step, k])
        if not pred.plausible()[step, k]:
            continue
        path = np.concatenate([start[None], pred.paths[step, k]], axis=0)
        colour = _mode_colour(k)
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.8 + 3.2 * w, alpha=0.35 + 0.65 * w,
                solid_capstyle="round", zorder=3, gid=f"mode_m{k + 1}")
        dots = path[per_second::per_second]
        ax.plot(dots[:, 0], dots[:, 1], ls="", marker="o", ms=2.5, color=colour,
                alpha=0.35 + 0.65 * w, zorder=3, gid=f"mode_m{k + 1}_seconds")
        lines.append((f"m{k + 1}: {w:.2f}", colour))
    return lines


def _view(tr):
    pts = np.concatenate([tr.physical[:, 0:2], tr.physical[:, 4:6]], axis=0)
    half = ix.HALF_WIDTH + ix.KERB_RADIUS + 4.0
    x_lo = min(float(pts[:, 0].min()) - 4.0, -half)
    x_hi = max(float(pts[:, 0].max()) + 4.0, half)
    y_lo = min(float(pts[:, 1].min()) - 5.0, -half)
    y_hi = max(float(pts[:, 1].max()) + 6.0, ix.TARGET_Y + 4.0)
    return (x_lo, x_hi), (y_lo, y_hi)


# --- snapshot figure ------------------------------------------------------------------------
def _snapshot_panel(ax, scenario, tr, pred, steps, k: int, view) -> None:
    step = int(steps[k])
    _draw_road(ax, view)
    _draw_paths(ax, tr, step)
    for j in range(k):
        _draw_cars(ax, tr.physical[steps[j]],
                   plots.SNAPSHOT_COLOURS[j % len(plots.SNAPSHOT_COLOURS)], 0.3, "ghost")
    _draw_cars(ax, tr.physical[step], plots.SNAPSHOT_COLOURS[k % len(plots.SNAPSHOT_COLOURS)],
               1.0, "now")
    modes = _draw_modes(ax, tr, pred, step)
    plots._draw_interventions(ax, scenario, tr, step)
    masked = int(np.sum(~pred.plausible()[step]))
    ax.text(0.03, 0.985, f"t = {step * tr.dt:.1f} s", transform=ax.transAxes, va="top",
            fontsize=9, fontweight="bold", color=plots.SNAPSHOT_COLOURS[k % 6], zorder=9,
            bbox=dict(boxstyle="round,pad=0.25", fc="white", ec="#bbbbbb", alpha=0.9))
    for i, (text, colour) in enumerate(modes + [(f"{masked} masked", "#555555")]):
        ax.text(0.97, 0.985 - 0.03 * i, text, transform=ax.transAxes, va="top", ha="right",
                fontsize=7.5, color=colour, zorder=9,
                bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8))
    ax.set_xlim(*view[0])
    ax.set_ylim(*view[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.tick_params(labelsize=8)


def _snapshot_legend(fig, modes, threshold: float, reasons) -> None:
    handles = [Line2D([], [], color=plots.EGO_COLOUR, lw=1.8, label="ego path (north-bound)"),
               Line2D([], [], color=plots.HUMAN_COLOUR, lw=1.8, label="opponent path"),
               Line2D([], [], color="grey", lw=1.0, ls=":", label="rest of the trial"),
               Patch(fc="#bbbbbb", ec=plots.EGO_COLOUR, lw=1.4, label="ego outline"),
               Patch(fc="#bbbbbb", ec=plots.HUMAN_COLOUR, lw=1.4, label="opponent outline"),
               Patch(fc="#bbbbbb", ec="black", alpha=0.3, label="earlier snapshots")]
    handles += [Line2D([], [], color=_mode_colour(k), lw=2.0, label=f"predicted mode m{k + 1}")
                for k in modes]
    handles += [Line2D([], [], color="black", lw=0, marker="o", ms=2.5,
                       label="predicted position every 1 s"),
                Line2D([], [], color="black", lw=3.0, alpha=0.8,
                       label=f"width/opacity ∝ weight (drawn: w ≥ {threshold:g})"),
                Line2D([], [], color=plots.HUMAN_COLOUR, lw=0.7, ls=":",
                       label="opponent routes (straight/left/right)"),
                Line2D([], [], color="black", lw=1.6, label="opponent stop line"),
                Line2D([], [], color="black", lw=1.0, ls=(0, (1, 1.5)),
                       label=f"ego target y = {ix.TARGET_Y:g} m"),
                Patch(fc=plots.ROAD_FILL, ec=plots.ROAD_EDGE, label="road (kerbs)")]
    handles += plots._reason_handles(reasons)
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)


def mode_snapshot_figure(scenario: Scenario, result: SimulationResult, *, trial: int = 0,
                         title: str | None = None, snapshots: int = 4,
                         predictions: ModePredictions | None = None) -> Figure:
    """The snapshot figure of one trial (module docstring); not saved, nothing opened."""
    pred = mode_predictions(scenario, result, trial) if predictions is None else predictions
    tr = plots._trial(scenario, result, trial)
    steps = plots.snapshot_steps(tr.end_step, snapshots)
    view = _view(tr)
    ratio = (view[1][1] - view[1][0]) / (view[0][1] - view[0][0])
    fig = Figure(figsize=(PANEL_WIDTH_IN * len(steps) + 0.6,
                          (PANEL_WIDTH_IN - 0.3) * ratio + LEGEND_HEIGHT_IN),
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(steps), sharey=True, squeeze=False)[0]
    for k, ax in enumerate(axes):
        _snapshot_panel(ax, scenario, tr, pred, steps, k, view)
    axes[0].set_ylabel("y (m, north)")
    drawn = np.flatnonzero(pred.plausible()[steps].any(axis=0))
    _snapshot_legend(fig, drawn, pred.threshold,
                     tuple(plots._trial_interventions(tr)))
    fig.suptitle(plots._heading(title, scenario, tr, None), fontsize=10.5)
    return fig


# --- mode-weight figure ---------------------------------------------------------------------
def mode_weight_figure(scenario: Scenario, result: SimulationResult, *, trial: int = 0,
                       title: str | None = None, snapshots: int = 4,
                       predictions: ModePredictions | None = None) -> Figure:
    """The K mode weights over time for one trial (module docstring)."""
    pred = mode_predictions(scenario, result, trial) if predictions is None else predictions
    tr = plots._trial(scenario, result, trial)
    fig = Figure(figsize=(8.5, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax, count_ax = fig.subplots(2, 1, sharex=True, height_ratios=(3.0, 1.0))
    eps = pred.threshold
    ax.axhspan(-0.02, eps, color=plots.RULED_OUT, alpha=0.8, lw=0, zorder=0)
    for k in range(pred.weights.shape[1]):
        ax.plot(tr.times, pred.weights[:, k], color=_mode_colour(k), lw=1.6,
                label=f"w(m{k + 1})", gid=f"weight_m{k + 1}")
    ax.axhline(eps, color="black", lw=0.9, ls="--", label=f"mask threshold {eps:g}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("mode weight")
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Patch(fc=plots.RULED_OUT, label=f"masked (w < {eps:g})"))
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize=8,
              frameon=False, borderaxespad=0.2)
    count_ax.step(tr.times, pred.plausible().sum(axis=1), where="post", color="black", lw=1.4,
                  gid="plausible_count")
    count_ax.set_ylim(0, pred.weights.shape[1] + 0.5)
    count_ax.set_ylabel("plausible\nmodes", fontsize=9)
    steps = plots.snapshot_steps(tr.end_step, snapshots)
    for a in (ax, count_ax):
        plots._snapshot_ticks(a, steps, tr.dt)
        plots._intervention_bands(a, tr)
        a.tick_params(labelsize=8)
    reasons = plots._trial_interventions(tr)
    if reasons:
        fig.legend(handles=[Patch(fc=plots.reason_style(n)[0],
                                  label=plots._reason_label(n) + " (band)") for n in reasons],
                   loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    ax.set_xlim(tr.times[0], max(tr.times[-1], tr.dt))
    count_ax.set_xlabel("time t (s); weights of the prediction made at t (= the belief's at "
                        "t + 0.1 s)", fontsize=9)
    fig.suptitle(plots._heading(title, scenario, tr, None), fontsize=10.5)
    return fig


# --- files ----------------------------------------------------------------------------------
def write_mode_figures(scenario: Scenario, result: SimulationResult, *, directory, stem: str,
                       title: str | None = None, trial: int = 0, snapshots: int = 4,
                       dpi: int = 150, fmt: str = "png") -> list[Path]:
    """Write ``<stem>_snapshot.<fmt>`` and ``<stem>_belief.<fmt>`` (the mode weights) of
    ``trial`` into ``directory``; returns the two paths (``plots.write_pair_figures``'s
    arguments and checks)."""
    plots.check_output(stem, dpi, fmt)
    pred = mode_predictions(scenario, result, trial)
    figs = [mode_snapshot_figure(scenario, result, trial=trial, title=title, snapshots=snapshots,
                                 predictions=pred),
            mode_weight_figure(scenario, result, trial=trial, title=title, snapshots=snapshots,
                               predictions=pred)]
    return plots.save_figures(figs, directory, stem, ("snapshot", "belief"), dpi, fmt)

"""An animation of one recorded trial: one frame per recorded state, through matplotlib's writers.

``trial_animation(scenario, result, trial=K)`` returns a ``FuncAnimation`` (on an Agg figure) whose
frame t draws what a snapshot panel of ``dgshield.plots`` draws at step t: the road, the paths
(the rest of the trial dotted), the ego and the human, the goal beliefs or the type verdicts, and
the shield's interventions so far by reason. Frames: steps 0 .. end_step, end_step + 1 of them.
``write_animation(..., path)`` saves it: ``.gif`` with ``PillowWriter``, ``.mp4`` with
``FFMpegWriter`` when ffmpeg is installed (a ValueError saying so otherwise).
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter, writers
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from games.scenario import Scenario
from games.simulate import SimulationResult

from . import plots

__all__ = ["trial_animation", "write_animation", "ANIMATION_SUFFIXES"]

ANIMATION_SUFFIXES = (".gif", ".mp4")


def trial_animation(scenario: Scenario, result: SimulationResult, *, trial: int = 0,
                    title: str | None = None, fps: int = 10) -> FuncAnimation:
    """The animation of ``trial`` (see the module docstring); nothing saved."""
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
        raise ValueError(f"fps: expected an integer >= 1, got {fps!r}")
    tr = plots._trial(scenario, result, trial)
    families = plots._split_families(scenario)
    view = plots._view(scenario, tr, plots._goal_points(families[0]))
    ratio = (view[1][1] - view[1][0]) / (view[0][1] - view[0][0])
    fig = Figure(figsize=(plots.PANEL_WIDTH_IN, plots.PANEL_WIDTH_IN * ratio + 1.2),
                 layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    heading = plots._heading(title, scenario, tr, None)
    reasons = tuple(plots._trial_interventions(tr))

    def draw(step: int):
        ax.clear()
        colour = plots.SNAPSHOT_COLOURS[0]
        x, b = tr.physical[step], tr.belief[step]
        plots._draw_road(ax, scenario.margins, view[0][0], view[0][1])
        plots._draw_paths(ax, scenario, tr, step)
        plots._draw_goals(ax, scenario, families[0], x, b, "")
        plots._draw_ego(ax, scenario, x, colour, 1.0, "ego_now")
        plots._draw_human(ax, scenario, x, colour, 1.0, "human_now")
        plots._draw_interventions(ax, scenario, tr, step)
        plots._annotate_types(ax, scenario, families[1], x, b, step * tr.dt)
        ax.set_xlim(*view[0])
        ax.set_ylim(*view[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{heading}\nt = {step * tr.dt:.1f} s", fontsize=9)
        if reasons:
            ax.legend(handles=plots._reason_handles(reasons), loc="lower right", fontsize=7)
        return []

    return FuncAnimation(fig, draw, frames=range(tr.end_step + 1), interval=1000 / fps,
                         blit=False, repeat=False)


def write_animation(scenario: Scenario, result: SimulationResult, path, *, trial: int = 0,
                    title: str | None = None, fps: int = 10, dpi: int = 80) -> Path:
    """Save the animation of ``trial`` to ``path`` (``.gif`` or ``.mp4``); returns the path."""
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise ValueError(f"out: expected a file name ending {' or '.join(ANIMATION_SUFFIXES)}, "
                         f"got {str(path)!r}")
    if suffix == ".mp4" and not writers.is_available("ffmpeg"):
        raise ValueError("out: an MP4 needs ffmpeg, which is not installed (not on PATH); "
                         "write a GIF instead (--out FILE.gif)")
    animation = trial_animation(scenario, result, trial=trial, title=title, fps=fps)
    writer = PillowWriter(fps=fps) if suffix == ".gif" else FFMpegWriter(fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    animation.save(out, writer=writer, dpi=dpi, savefig_kwargs={"facecolor": "white"})
    animation._fig.clear()
    return out

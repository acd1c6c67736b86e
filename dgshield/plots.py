"""Figures of one simulated trial: snapshots in the style of the paper's Fig. 3, belief over time.

``write_pair_figures(scenario, result, directory=..., stem=...)`` writes, for one trial of a
``games.simulate.SimulationResult`` recorded with trajectories (``record=True``):

* ``<stem>_snapshot.<fmt>``: the road, the ego and human paths, and a few snapshot times (one panel
  each, top to bottom). At each snapshot the ego footprint (or a marker) and the human are filled
  with that time's colour; earlier snapshots stay as faded ghosts in the same colours. Goal
  hypotheses (families of ``GoalBandSet`` control sets) are circles whose red intensity is the
  belief at that time; goals with ``b(g) < epsilon`` (ruled out) are hollow grey circles, and a
  line joins the human to every goal with ``b(g) >= epsilon``, as in the paper. For the other
  families (the type) each panel prints the marginal and the verdict next to the human: the name
  of the only plausible hypothesis, or an orange ``?`` while several stay plausible. The last
  panel shows the collision radius around the human. The title gives the outcome (completed /
  failed, with the failure term, / timed out, and when).
* ``<stem>_belief.<fmt>``: each family's marginal over time (seconds) until the trial's end. Small
  families are lines, with the threshold epsilon dashed, the ruled-out band ``b < epsilon``
  greyed, and the background tinted in a hypothesis's colour while it is the only plausible one.
  Large families (the nine goals) are a heat map in the same colours as the snapshot circles,
  ruled-out cells grey. Dotted lines mark the snapshot times in their colours.

What is drawn of the road depends on what the scenario's margins object has (duck typing, so a new
scenario with the same attributes is drawn without changes here): ``right_edge_y`` and
``left_edge(x)`` (a road that may widen, crossing-18d), ``centre_y`` (dashed centre line),
``road_lower_y`` / ``road_upper_y`` (the band allowed to the ego centre, crossing-5d), ``line_x``
(the human's crossing line), ``completion_x`` (finish line), ``collision_radius``. The ego is drawn
as its footprint rectangle when the margins have ``footprint = (back, front, right, left)``
relative to the ego position and the ego is a ``Bicycle5D`` (heading ``psi`` from its state), else
as a marker.

Where the shield intervened: the steps with ``SimulationResult.intervened`` set are marked, by
reason when the result carries ``intervention_code`` (a shielded ego's ``shield.Reason`` per
step): on the snapshot panels a marker at the ego's position at each such step so far, one colour
and marker per reason (``REASON_STYLES``), named in the legend; on the belief figure a short
coloured band along the bottom of each panel over the steps' time spans. Results without the
codes are marked with one style, "intervened". ``select_trials(result, spec)`` turns the
``--plot-trials`` text (trial numbers ``0,3,7`` or ``failed``, ``completed``, ``timeout``,
``intervened``) into the trials to draw; ``write_pair_figures(..., fmt=)`` writes png, pdf or svg.

On intersection-neural and intersection-neural-free, ``write_pair_figures`` writes
``dgshield.plots_intersection``'s pair instead (the predictor's modes on the road, the mode
weights over time), under the same names.

Figures are built as ``matplotlib.figure.Figure`` objects rendered by the Agg canvas: no pyplot,
no global figure registry, the user's backend choice is never touched, nothing is left open.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import ListedColormap, PowerNorm, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from games.dynamics import Bicycle5D
from games.hypotheses import PLAUSIBILITY_TOL, GoalBandSet, HypothesisFamily
from games.scenario import Scenario
from games.simulate import Outcome, SimulationResult
from shield.reasons import Reason

__all__ = ["write_pair_figures", "snapshot_figure", "belief_figure", "snapshot_steps",
           "select_trials", "interventions", "check_output", "save_figures", "FIGURE_FORMATS",
           "TRIAL_SELECTIONS"]

SNAPSHOT_COLOURS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#a6761d")
HYPOTHESIS_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#7f7f7f")
EGO_COLOUR = "#1f3b73"
HUMAN_COLOUR = "#7b2d8e"
GOAL_EDGE = "#a50f15"
RULED_OUT = "#e3e3e3"
AMBIGUOUS = "#f39c12"
ROAD_FILL = "#ebebeb"
ROAD_EDGE = "#555555"
LINE_FAMILY_MAX = 4          # families with more hypotheses are drawn as a heat map
GOAL_RADIUS_M = 1.3
PANEL_WIDTH_IN = 9.0

FIGURE_FORMATS = ("png", "pdf", "svg")
_MODE_SCENARIOS = ("intersection-neural", "intersection-neural-free")   # plots_intersection
TRIAL_SELECTIONS = ("failed", "completed", "timeout", "intervened")
INTERVENED = "intervened"    # the label of interventions without a recorded reason
REASON_STYLES = {            # reason name -> (colour, marker)
    "SWITCHED": ("#d62728", "X"),
    "LATCHED": ("#ff7f0e", "s"),
    "BLENDED": ("#17becf", "D"),
    "BLEND_INFEASIBLE": ("#8c564b", "v"),
    "BLEND_SOLVER_ERROR": ("#8c564b", "<"),
    "BLEND_RECHECK_FAILED": ("#8c564b", ">"),
    "NONFINITE_VALUE": ("#e377c2", "P"),
    "BAD_NOMINAL": ("#bcbd22", "h"),
    "BAD_STATE": ("#7f7f7f", "p"),
    "MONITOR_ERROR": ("#e377c2", "*"),
    "FALLBACK_ERROR": ("#000000", "*"),
    "OUTPUT_GUARD": ("#9467bd", "d"),
    "PLANNER_ERROR": ("#bcbd22", "^"),
    INTERVENED: ("#d62728", "X"),
}
OTHER_REASON_STYLE = ("#555555", "o")

BELIEF_CMAP = ListedColormap(colormaps["Reds"](np.linspace(0.12, 1.0, 256)),
                             name="belief").with_extremes(bad=RULED_OUT)
BELIEF_NORM = PowerNorm(0.6, 0.0, 1.0)   # spreads the small goal beliefs (1/9 at the start)


# --- the trial ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Trial:
    """One trial cut at its end: ``physical (T+1, n)``, ``belief (T+1, nb)``, ``times (T+1,)``."""

    index: int
    physical: np.ndarray
    belief: np.ndarray
    times: np.ndarray
    outcome: Outcome
    end_step: int
    dt: float
    intervened: np.ndarray | None = None     # (end_step,) bool
    codes: np.ndarray | None = None          # (end_step,) int, -1: none


def _trial(scenario: Scenario, result: SimulationResult, trial: int) -> _Trial:
    if not isinstance(result, SimulationResult):
        raise TypeError(f"result: expected a games.simulate.SimulationResult, got "
                        f"{type(result).__name__}")
    if result.physical is None or result.belief is None:
        raise ValueError("result: expected a SimulationResult recorded with trajectories "
                         "(simulate(..., record=True)), got one without (physical/belief is None)")
    if isinstance(trial, bool) or not isinstance(trial, int | np.integer):
        raise TypeError(f"trial: expected an integer index, got {trial!r}")
    n = result.num_trials
    if not 0 <= trial < n:
        raise ValueError(f"trial: expected an index in [0, {n}), got {trial}")
    state_dim, belief_dim = scenario.dynamics.state_dim, scenario.hypotheses.belief_dim
    if result.physical.ndim != 3 or result.physical.shape[::2] != (n, state_dim):
        raise ValueError(f"result.physical: expected shape ({n}, T+1, {state_dim}) for "
                         f"{scenario.name}, got {result.physical.shape}")
    expected = result.physical.shape[:2] + (belief_dim,)
    if result.belief.shape != expected:
        raise ValueError(f"result.belief: expected shape {expected}, got {result.belief.shape}")
    end = min(int(result.end_step[trial]), result.physical.shape[1] - 1)
    intervened = codes = None
    if result.intervened is not None:
        intervened = np.asarray(result.intervened[trial, :end], dtype=bool)
    if result.intervention_code is not None:
        codes = np.asarray(result.intervention_code[trial, :end], dtype=np.int64)
    return _Trial(index=int(trial), physical=result.physical[trial, :end + 1],
                  belief=result.belief[trial, :end + 1], times=np.arange(end + 1) * result.dt,
                  outcome=Outcome(int(result.outcome[trial])), end_step=end, dt=float(result.dt),
                  intervened=intervened, codes=codes)


def select_trials(result: SimulationResult, spec: str | None = None) -> list[int]:
    """The trials (indices into ``result``, as in the figure titles) that ``spec`` names:
    comma-separated trial numbers and/or ``failed``, ``completed``, ``timeout`` (by outcome) and
    ``intervened`` (a safety layer intervened at least once); None or "" is trial 0. Sorted,
    without repeats; may be empty (no trial failed)."""
    if spec is None or not spec.strip():
        return [0]
    n = result.num_trials
    chosen: set[int] = set()
    for item in (t.strip() for t in spec.split(",")):
        if not item:
            continue
        if item == "failed":
            chosen.update(np.flatnonzero(result.failed).tolist())
        elif item == "completed":
            chosen.update(np.flatnonzero(result.completed).tolist())
        elif item == "timeout":
            chosen.update(np.flatnonzero(result.timed_out).tolist())
        elif item == "intervened":
            chosen.update(np.flatnonzero(np.asarray(result.intervention_steps) > 0).tolist())
        elif item.isdigit():
            k = int(item)
            if k >= n:
                raise ValueError(f"plot trials: expected trial numbers in [0, {n}), got {k}")
            chosen.add(k)
        else:
            raise ValueError(f"plot trials: expected trial numbers or one of "
                             f"{', '.join(TRIAL_SELECTIONS)}, got {item!r}")
    return sorted(chosen)


def _reason_name(code: int) -> str:
    try:
        return Reason(int(code)).name
    except ValueError:
        return f"code {int(code)}"


def interventions(result: SimulationResult, trial: int = 0) -> dict[str, np.ndarray]:
    """``{reason name: steps}`` of the steps of ``trial`` on which a safety layer intervened,
    by ``shield.Reason`` name (``"intervened"`` when the result carries no reasons); ``{}`` when
    nothing intervened or the result has no per-step record."""
    if result.intervened is None:
        return {}
    end = min(int(result.end_step[trial]), result.intervened.shape[1])
    return _by_reason(np.asarray(result.intervened[trial, :end], dtype=bool),
                      None if result.intervention_code is None
                      else np.asarray(result.intervention_code[trial, :end]))


def _by_reason(intervened: np.ndarray | None, codes: np.ndarray | None) -> dict[str, np.ndarray]:
    if intervened is None or not intervened.any():
        return {}
    steps = np.flatnonzero(intervened)
    if codes is None:
        return {INTERVENED: steps}
    out: dict[str, list[int]] = {}
    for s in steps:
        out.setdefault(_reason_name(codes[s]) if codes[s] >= 0 else INTERVENED, []).append(s)
    return {name: np.asarray(v, dtype=np.int64) for name, v in out.items()}


def _trial_interventions(tr: _Trial) -> dict[str, np.ndarray]:
    return _by_reason(tr.intervened, tr.codes)


def reason_style(name: str) -> tuple[str, str]:
    """``(colour, marker)`` of a reason name's intervention marks."""
    return REASON_STYLES.get(name, OTHER_REASON_STYLE)


def _reason_handles(names) -> list:
    return [Line2D([], [], ls="", marker=reason_style(n)[1], ms=8, mfc=reason_style(n)[0],
                   mec="black", mew=0.6, label=_reason_label(n)) for n in names]


def _reason_label(name: str) -> str:
    return "shield intervened" if name == INTERVENED else f"shield intervened: {name}"


def snapshot_steps(end_step: int, count: int) -> np.ndarray:
    """Up to ``count`` distinct steps spread evenly over ``[0, end_step]``, both ends included
    (a single snapshot is the end)."""
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise ValueError(f"snapshots: expected an integer >= 1, got {count!r}")
    if count == 1:
        return np.array([end_step], dtype=np.int64)
    return np.unique(np.round(np.linspace(0, end_step, count)).astype(np.int64))


def _outcome_text(scenario: Scenario, tr: _Trial) -> str:
    t = tr.times[-1]
    if tr.outcome == Outcome.COMPLETED:
        return f"completed at {t:.1f} s"
    if tr.outcome == Outcome.FAILED:
        terms = scenario.margins.failure_terms(tr.physical[-1])
        cause = min(terms, key=lambda k: float(terms[k]))
        return f"failed at {t:.1f} s ({cause})"
    return f"timed out at {t:.1f} s"


def _heading(title: str | None, scenario: Scenario, tr: _Trial, true_type: str | None) -> str:
    parts = [p for p in (title, f"{scenario.name}, trial {tr.index}") if p]
    head = " — ".join(parts) + f": {_outcome_text(scenario, tr)}"
    return head + (f" (true type: {true_type})" if true_type else "")


# --- hypotheses ---------------------------------------------------------------------------------
def _split_families(scenario: Scenario):
    """``[(family, slice)]`` of goal families (all sets ``GoalBandSet``) and of the others."""
    goals, others = [], []
    for fam, sl in zip(scenario.hypotheses.families, scenario.hypotheses.slices(), strict=True):
        is_goal = all(isinstance(h.control_set, GoalBandSet) for h in fam.hypotheses)
        (goals if is_goal else others).append((fam, sl))
    return goals, others


def _plausible(fam: HypothesisFamily, b: np.ndarray) -> np.ndarray:
    return b >= fam.threshold - PLAUSIBILITY_TOL


def _belief_colour(fam: HypothesisFamily, b: float):
    return BELIEF_CMAP(BELIEF_NORM(b)) if _plausible(fam, np.asarray(b)) else to_rgba(RULED_OUT)


def _verdict(fam: HypothesisFamily, b: np.ndarray) -> tuple[str, str]:
    """Text and colour of the family's verdict: the only plausible name, or an orange '?'."""
    idx = np.flatnonzero(_plausible(fam, b))
    if idx.size == 1:
        return fam.names[idx[0]], HYPOTHESIS_COLOURS[idx[0] % len(HYPOTHESIS_COLOURS)]
    return "?", AMBIGUOUS


# --- road and agents ----------------------------------------------------------------------------
def _draw_road(ax, margins, x_lo: float, x_hi: float) -> None:
    """Draw what the margins describe (see the module docstring)."""
    xs = np.linspace(x_lo, x_hi, 200)
    if hasattr(margins, "right_edge_y") and callable(getattr(margins, "left_edge", None)):
        right = np.full_like(xs, float(margins.right_edge_y))
        left = np.asarray(margins.left_edge(xs), dtype=float)
        ax.fill_between(xs, right, left, color=ROAD_FILL, zorder=0, lw=0)
        ax.plot(xs, right, color=ROAD_EDGE, lw=1.4, zorder=1, gid="road_edge")
        ax.plot(xs, left, color=ROAD_EDGE, lw=1.4, zorder=1, gid="road_edge")
        if hasattr(margins, "centre_y"):
            ax.axhline(float(margins.centre_y), color="white", lw=1.2, ls=(0, (6, 5)), zorder=1)
    if hasattr(margins, "road_lower_y") and hasattr(margins, "road_upper_y"):
        lo, hi = float(margins.road_lower_y), float(margins.road_upper_y)
        ax.axhspan(lo, hi, color=ROAD_FILL, zorder=0, lw=0)
        for y in (lo, hi):
            ax.axhline(y, color=ROAD_EDGE, lw=1.0, ls="--", zorder=1, gid="road_edge")
    if hasattr(margins, "line_x"):
        ax.axvline(float(margins.line_x), color=HUMAN_COLOUR, lw=0.8, ls=":", alpha=0.6, zorder=1,
                   gid="crossing_line")
    if hasattr(margins, "completion_x"):
        ax.axvline(float(margins.completion_x), color="black", lw=1.0, ls=(0, (1, 1.5)), zorder=1,
                   gid="finish")


def _ego_outline(scenario: Scenario, x: np.ndarray) -> np.ndarray | None:
    """Footprint corners ``(4, 2)`` of the ego at physical state ``x``, or None (marker)."""
    footprint = getattr(scenario.margins, "footprint", None)
    if footprint is None or not isinstance(scenario.dynamics.ego, Bicycle5D):
        return None
    back, front, right, left = (float(v) for v in footprint)
    psi = float(x[3])                      # Bicycle5D state [x, y, v, psi, delta]
    lon = np.array([back, front, front, back])
    lat = np.array([right, right, left, left])
    c, s = np.cos(psi), np.sin(psi)
    p = scenario.ego_position(x)
    return np.stack([p[0] + c * lon - s * lat, p[1] + s * lon + c * lat], axis=-1)


def _draw_ego(ax, scenario: Scenario, x: np.ndarray, colour, alpha: float, gid: str) -> None:
    outline = _ego_outline(scenario, x)
    if outline is None:
        p = scenario.ego_position(x)
        ax.plot(p[0], p[1], marker="s", ms=9, mfc=colour, mec="black", mew=0.8, alpha=alpha,
                zorder=5, gid=gid)
    else:
        ax.add_patch(Polygon(outline, closed=True, fc=colour, ec="black", lw=0.8, alpha=alpha,
                             zorder=5, gid=gid))


def _draw_human(ax, scenario: Scenario, x: np.ndarray, colour, alpha: float, gid: str) -> None:
    p = scenario.opponent_position(x)
    ax.plot(p[0], p[1], marker="o", ms=8, mfc=colour, mec="black", mew=0.8, alpha=alpha,
            zorder=6, gid=gid)


def _road_ys(margins, x_lo: float, x_hi: float) -> list[float]:
    """The y values of the road edges between ``x_lo`` and ``x_hi`` (for the view)."""
    ys: list[float] = []
    if hasattr(margins, "right_edge_y") and callable(getattr(margins, "left_edge", None)):
        left = np.asarray(margins.left_edge(np.linspace(x_lo, x_hi, 200)), dtype=float)
        ys += [float(margins.right_edge_y), float(left.min()), float(left.max())]
    if hasattr(margins, "road_lower_y") and hasattr(margins, "road_upper_y"):
        ys += [float(margins.road_lower_y), float(margins.road_upper_y)]
    return ys


def _view(scenario: Scenario, tr: _Trial, goal_points: np.ndarray):
    """``((x_lo, x_hi), (y_lo, y_hi))`` holding the paths, the goals, the finish and the road."""
    ego = scenario.ego_position(tr.physical)
    hum = scenario.opponent_position(tr.physical)
    xs = [ego[:, 0], hum[:, 0], goal_points[:, 0]]
    if hasattr(scenario.margins, "completion_x"):
        xs.append(np.array([float(scenario.margins.completion_x)]))
    x_all = np.concatenate(xs)
    pad_x, pad_y = 6.0, 2.5
    x_view = (float(x_all.min()) - pad_x, float(x_all.max()) + pad_x)
    road = np.asarray(_road_ys(scenario.margins, *x_view), dtype=float)
    y_all = np.concatenate([ego[:, 1], hum[:, 1], goal_points[:, 1], road])
    return x_view, (float(y_all.min()) - pad_y, float(y_all.max()) + pad_y)


# --- snapshot figure ----------------------------------------------------------------------------
def _goal_points(goal_families) -> np.ndarray:
    pts = [h.control_set.goal for fam, _ in goal_families for h in fam.hypotheses]
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def _draw_goals(ax, scenario, goal_families, x: np.ndarray, b: np.ndarray, gid: str) -> None:
    human = scenario.opponent_position(x)
    for fam, sl in goal_families:
        marginal = b[sl]
        for h, p in zip(fam.hypotheses, marginal, strict=True):
            g = h.control_set.goal
            plausible = bool(_plausible(fam, np.asarray(p)))
            ax.add_patch(Circle(g, GOAL_RADIUS_M, fc=_belief_colour(fam, p),
                                ec=GOAL_EDGE if plausible else "#9a9a9a", lw=1.0,
                                ls="-" if plausible else "--", zorder=3, gid=f"{gid}goal"))
            if plausible:
                ax.plot([human[0], g[0]], [human[1], g[1]], color=GOAL_EDGE, lw=0.9, alpha=0.75,
                        zorder=2, gid=f"{gid}goal_line")


def _annotate_types(ax, scenario, other_families, x: np.ndarray, b: np.ndarray, t: float) -> None:
    lines = [f"t = {t:.1f} s"]
    human = scenario.opponent_position(x)
    for k, (fam, sl) in enumerate(other_families):
        marginal = b[sl]
        lines.append("  ".join(f"b({n}) = {p:.2f}" for n, p in zip(fam.names, marginal,
                                                                   strict=True)))
        text, colour = _verdict(fam, marginal)
        big = text == "?"
        ax.annotate(text, xy=human, xytext=(9, 7 - 16 * k), textcoords="offset points",
                    color=colour, fontsize=14 if big else 9, fontweight="bold", zorder=8,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    ax.text(0.006, 0.96, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
            fontsize=8.5, zorder=9,
            bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="#bbbbbb", alpha=0.9))


def _draw_paths(ax, scenario: Scenario, tr: _Trial, step: int) -> None:
    ego = scenario.ego_position(tr.physical)
    hum = scenario.opponent_position(tr.physical)
    for path, colour, name in ((ego, EGO_COLOUR, "ego"), (hum, HUMAN_COLOUR, "human")):
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=1.0, ls=":", alpha=0.45, zorder=4,
                gid=f"{name}_path")
        ax.plot(path[:step + 1, 0], path[:step + 1, 1], color=colour, lw=1.8, zorder=4,
                gid=f"{name}_path_so_far")


def _draw_interventions(ax, scenario, tr: _Trial, step: int) -> None:
    """A marker at the ego position of each intervention step up to ``step``, per reason."""
    ego = scenario.ego_position(tr.physical)
    for name, steps in _trial_interventions(tr).items():
        steps = steps[steps <= step]
        if steps.size:
            colour, marker = reason_style(name)
            ax.plot(ego[steps, 0], ego[steps, 1], ls="", marker=marker, ms=6, mfc=colour,
                    mec="black", mew=0.5, zorder=7, gid=f"intervention_{name}",
                    label=_reason_label(name))


def _snapshot_panel(ax, scenario, tr: _Trial, steps, k: int, families, view) -> None:
    goal_families, other_families = families
    step = int(steps[k])
    x, b = tr.physical[step], tr.belief[step]
    _draw_road(ax, scenario.margins, view[0][0], view[0][1])
    _draw_paths(ax, scenario, tr, step)
    for j in range(k):                      # faded earlier snapshots, same colours
        colour = SNAPSHOT_COLOURS[j % len(SNAPSHOT_COLOURS)]
        _draw_ego(ax, scenario, tr.physical[steps[j]], colour, 0.35, "ghost")
        _draw_human(ax, scenario, tr.physical[steps[j]], colour, 0.35, "ghost")
    colour = SNAPSHOT_COLOURS[k % len(SNAPSHOT_COLOURS)]
    _draw_goals(ax, scenario, goal_families, x, b, "")
    _draw_ego(ax, scenario, x, colour, 1.0, "ego_now")
    _draw_human(ax, scenario, x, colour, 1.0, "human_now")
    _draw_interventions(ax, scenario, tr, step)
    _annotate_types(ax, scenario, other_families, x, b, step * tr.dt)
    radius = getattr(scenario.margins, "collision_radius", None)
    if radius is not None and k == len(steps) - 1:
        ax.add_patch(Circle(scenario.opponent_position(x), float(radius), fc="none",
                            ec="#c0392b", lw=1.1, ls="--", zorder=7, gid="collision_radius"))
    ax.set_xlim(*view[0])
    ax.set_ylim(*view[1])
    ax.set_aspect("equal")
    ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8)


def _snapshot_legend(fig, scenario: Scenario, has_goals: bool, other_names: tuple[str, ...],
                     panels: int, reasons=()) -> None:
    margins = scenario.margins
    if _ego_outline(scenario, np.zeros(scenario.dynamics.state_dim)) is None:
        ego_now = Line2D([], [], ls="", marker="s", ms=9, mfc="#bbbbbb", mec="black",
                         label="ego at the panel's time")
    else:
        ego_now = Patch(fc="#bbbbbb", ec="black", label="ego footprint at the panel's time")
    handles = [Line2D([], [], color=EGO_COLOUR, lw=1.8, label="ego path"),
               Line2D([], [], color=HUMAN_COLOUR, lw=1.8, label="human path"),
               Line2D([], [], color="grey", lw=1.0, ls=":", label="rest of the trial"),
               ego_now,
               Line2D([], [], ls="", marker="o", ms=8, mfc="#bbbbbb", mec="black",
                      label="human at the panel's time")]
    if panels > 1:
        handles.append(Line2D([], [], ls="", marker="o", ms=8, mfc="#bbbbbb", mec="black",
                              alpha=0.35, label="earlier snapshots (same colours)"))
    if has_goals:
        handles += [Patch(fc=BELIEF_CMAP(0.5), ec=GOAL_EDGE, label="goal hypothesis, b ≥ ε"),
                    Patch(fc=RULED_OUT, ec="#9a9a9a", ls="--", label="goal ruled out, b < ε"),
                    Line2D([], [], color=GOAL_EDGE, lw=0.9, label="human → plausible goal")]
    if hasattr(margins, "road_lower_y") and hasattr(margins, "road_upper_y"):
        handles.append(Patch(fc=ROAD_FILL, ec=ROAD_EDGE, ls="--", label="road (ego centre limits)"))
    if hasattr(margins, "line_x"):
        handles.append(Line2D([], [], color=HUMAN_COLOUR, lw=0.8, ls=":", label="crossing line"))
    if hasattr(margins, "collision_radius"):
        handles.append(Line2D([], [], color="#c0392b", lw=1.1, ls="--", label="collision radius"))
    if hasattr(margins, "completion_x"):
        handles.append(Line2D([], [], color="black", lw=1.0, ls=(0, (1, 1.5)), label="finish"))
    if other_names:
        handles.append(Line2D([], [], ls="", marker="$?$", ms=9, color=AMBIGUOUS,
                              label=f"several {'/'.join(other_names)} hypotheses plausible"))
    handles += _reason_handles(reasons)
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)


def snapshot_figure(scenario: Scenario, result: SimulationResult, *, trial: int = 0,
                    title: str | None = None, snapshots: int = 4,
                    true_type: str | None = None) -> Figure:
    """The snapshot figure of one trial (see the module docstring); not saved, nothing opened."""
    tr = _trial(scenario, result, trial)
    steps = snapshot_steps(tr.end_step, snapshots)
    families = _split_families(scenario)
    goal_pts = _goal_points(families[0])
    view = _view(scenario, tr, goal_pts)
    ratio = (view[1][1] - view[1][0]) / (view[0][1] - view[0][0])
    panel_h = PANEL_WIDTH_IN * ratio + 0.35
    fig = Figure(figsize=(PANEL_WIDTH_IN + (1.0 if goal_pts.size else 0.3),
                          panel_h * len(steps) + 1.3), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(steps), 1, sharex=True, squeeze=False)[:, 0]
    for k, ax in enumerate(axes):
        _snapshot_panel(ax, scenario, tr, steps, k, families, view)
    axes[-1].set_xlabel("x (m)")
    if goal_pts.size:
        fig.colorbar(ScalarMappable(BELIEF_NORM, BELIEF_CMAP), ax=list(axes), shrink=0.6,
                     aspect=30, pad=0.01, label="b(goal)")
    _snapshot_legend(fig, scenario, bool(goal_pts.size), tuple(f.name for f, _ in families[1]),
                     len(steps), tuple(_trial_interventions(tr)))
    fig.suptitle(_heading(title, scenario, tr, true_type), fontsize=10.5)
    return fig


# --- belief figure ------------------------------------------------------------------------------
def _identified_spans(fam: HypothesisFamily, marginal: np.ndarray, times: np.ndarray,
                      ax) -> set[int]:
    """Tint the time intervals in which exactly one hypothesis is plausible, in its colour;
    returns the hypotheses so identified at some time."""
    plausible = _plausible(fam, marginal)                     # (T+1, K)
    only = np.where(plausible.sum(axis=-1) == 1, np.argmax(plausible, axis=-1), -1)
    half = 0.5 * (times[1] - times[0]) if times.size > 1 else 0.0
    start, seen = 0, set()
    for i in range(1, only.size + 1):
        if i == only.size or only[i] != only[start]:
            if only[start] >= 0:
                seen.add(int(only[start]))
                ax.axvspan(max(times[start] - half, times[0]), min(times[i - 1] + half, times[-1]),
                           color=HYPOTHESIS_COLOURS[only[start] % len(HYPOTHESIS_COLOURS)],
                           alpha=0.10, lw=0, zorder=0)
            start = i
    return seen


def _line_panel(ax, fam: HypothesisFamily, marginal: np.ndarray, times: np.ndarray) -> None:
    eps = fam.threshold
    ax.axhspan(-0.02, eps, color=RULED_OUT, alpha=0.8, lw=0, zorder=0)
    identified = _identified_spans(fam, marginal, times, ax)
    for k, name in enumerate(fam.names):
        ax.plot(times, marginal[:, k], color=HYPOTHESIS_COLOURS[k % len(HYPOTHESIS_COLOURS)],
                lw=1.8, label=f"b({name})", gid=f"belief_{fam.name}_{name}")
    ax.axhline(eps, color="black", lw=0.9, ls="--", label=f"threshold ε = {eps:g}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel(f"b({fam.name})")
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Patch(fc=RULED_OUT, label="ruled out (b < ε)"))
    for k in sorted(identified):
        colour = HYPOTHESIS_COLOURS[k % len(HYPOTHESIS_COLOURS)]
        handles.append(Patch(fc=colour, alpha=0.25, label=f"only {fam.names[k]} plausible"))
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3,
              fontsize=8, frameon=False, borderaxespad=0.2)


def _snapshot_ticks(ax, steps: np.ndarray, dt: float) -> None:
    """Dotted lines at the snapshot times, with a coloured triangle on the axis top."""
    for k, s in enumerate(steps):
        colour = SNAPSHOT_COLOURS[k % len(SNAPSHOT_COLOURS)]
        ax.axvline(s * dt, color=colour, lw=1.2, ls=":", zorder=5, gid="snapshot_time")
        ax.plot(s * dt, 1.0, marker="v", ms=7, color=colour, mec="black", mew=0.5,
                transform=ax.get_xaxis_transform(), clip_on=False, zorder=10)


def _intervention_bands(ax, tr: _Trial) -> None:
    """A coloured band along the bottom of ``ax`` over each run of intervention steps with one
    reason (step t covers [t dt, (t + 1) dt])."""
    for name, steps in _trial_interventions(tr).items():
        colour = reason_style(name)[0]
        breaks = np.flatnonzero(np.diff(steps) > 1)
        for lo, hi in zip(np.r_[steps[0], steps[breaks + 1]], np.r_[steps[breaks], steps[-1]],
                          strict=True):
            ax.axvspan(lo * tr.dt, (hi + 1) * tr.dt, ymin=0.0, ymax=0.07, color=colour,
                       alpha=0.85, lw=0, zorder=6, gid=f"intervention_{name}")


def _heatmap_panel(ax, fig, fam: HypothesisFamily, marginal: np.ndarray, times: np.ndarray):
    dt = times[1] - times[0] if times.size > 1 else 1.0
    edges = np.concatenate([times - 0.5 * dt, [times[-1] + 0.5 * dt]])
    edges = np.clip(edges, times[0], times[-1]) if times.size > 1 else edges
    masked = np.ma.masked_where(~_plausible(fam, marginal), marginal)
    mesh = ax.pcolormesh(edges, np.arange(fam.size + 1) - 0.5, masked.T, cmap=BELIEF_CMAP,
                         norm=BELIEF_NORM, shading="flat", gid=f"belief_{fam.name}")
    ax.set_yticks(np.arange(fam.size), fam.names, fontsize=8)
    ax.set_ylim(fam.size - 0.5, -0.5)
    ax.set_ylabel(fam.name)
    bar = fig.colorbar(mesh, ax=ax, pad=0.01, aspect=15)
    bar.set_label(f"b({fam.name}); grey: b < ε = {fam.threshold:g}", fontsize=8)


def belief_figure(scenario: Scenario, result: SimulationResult, *, trial: int = 0,
                  title: str | None = None, snapshots: int = 4) -> Figure:
    """Each family's marginal over time for one trial (see the module docstring)."""
    tr = _trial(scenario, result, trial)
    fams = list(zip(scenario.hypotheses.families, scenario.hypotheses.slices(), strict=True))
    heights = [2.2 if f.size <= LINE_FAMILY_MAX else 0.6 + 0.26 * f.size for f, _ in fams]
    fig = Figure(figsize=(8.5, sum(heights) + 0.9), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(fams), 1, sharex=True, squeeze=False, height_ratios=heights)[:, 0]
    steps = snapshot_steps(tr.end_step, snapshots)
    for ax, (fam, sl) in zip(axes, fams, strict=True):
        marginal = tr.belief[:, sl]
        if fam.size <= LINE_FAMILY_MAX:
            _line_panel(ax, fam, marginal, tr.times)
        else:
            _heatmap_panel(ax, fig, fam, marginal, tr.times)
        _snapshot_ticks(ax, steps, tr.dt)
        _intervention_bands(ax, tr)
        ax.tick_params(labelsize=8)
    reasons = _trial_interventions(tr)
    if reasons:
        fig.legend(handles=[Patch(fc=reason_style(n)[0], label=_reason_label(n) + " (band)")
                            for n in reasons], loc="outside lower center", ncol=4, fontsize=8,
                   frameon=False)
    axes[0].set_xlim(tr.times[0], max(tr.times[-1], tr.dt))
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(_heading(title, scenario, tr, None), fontsize=10.5)
    return fig


# --- files --------------------------------------------------------------------------------------
def write_pair_figures(scenario: Scenario, result: SimulationResult, *, directory, stem: str,
                       title: str | None = None, trial: int = 0, snapshots: int = 4,
                       true_type: str | None = None, dpi: int = 150,
                       fmt: str = "png") -> list[Path]:
    """Write ``<stem>_snapshot.<fmt>`` and ``<stem>_belief.<fmt>`` of ``trial`` into
    ``directory`` (created if needed; ``fmt`` one of ``FIGURE_FORMATS``); returns the two paths.

    ``result`` must be recorded with trajectories (``simulate(..., record=True)``; ValueError
    otherwise). ``true_type``, if known (the opponent's hidden type), is shown in the title.
    On intersection-neural(-free) the pair is ``dgshield.plots_intersection``'s (the predictor's
    modes and their weights; ``true_type`` unused).
    """
    if getattr(scenario, "name", None) in _MODE_SCENARIOS:   # the predictor's modes instead
        from .plots_intersection import write_mode_figures

        return write_mode_figures(scenario, result, directory=directory, stem=stem, title=title,
                                  trial=trial, snapshots=snapshots, dpi=dpi, fmt=fmt)
    check_output(stem, dpi, fmt)
    snap = snapshot_figure(scenario, result, trial=trial, title=title, snapshots=snapshots,
                           true_type=true_type)
    belief = belief_figure(scenario, result, trial=trial, title=title, snapshots=snapshots)
    return save_figures((snap, belief), directory, stem, ("snapshot", "belief"), dpi, fmt)


def check_output(stem: str, dpi: int, fmt: str) -> None:
    """ValueError unless ``stem`` is a file name, ``dpi`` an integer >= 10 and ``fmt`` one of
    ``FIGURE_FORMATS``."""
    if not stem or "/" in stem or "\\" in stem:
        raise ValueError(f"stem: expected a non-empty file name without separators, got {stem!r}")
    if not isinstance(dpi, int | np.integer) or dpi < 10:
        raise ValueError(f"dpi: expected an integer >= 10, got {dpi!r}")
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"fmt: expected one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")


def save_figures(figures, directory, stem: str, suffixes, dpi: int, fmt: str) -> list[Path]:
    """Save ``figures`` as ``directory/<stem>_<suffix>.<fmt>`` (directory created if needed),
    clear them, return the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}_{suffix}.{fmt}" for suffix in suffixes]
    for fig, path in zip(figures, paths, strict=True):
        fig.savefig(path, dpi=dpi, facecolor="white", format=fmt)
        fig.clear()
    return paths


def value_slice_figure(value, physical0: np.ndarray, belief0: np.ndarray,
                       trajectories: dict[str, np.ndarray], *, title: str | None = None,
                       resolution: tuple[int, int] = (240, 120)) -> Figure:
    """A crossing-5d value over the ego's (p_x, p_y) at the start's speed, human position and
    belief, with the ego paths ``trajectories`` (``{label: (T, 2) positions}``) drawn on it.

    ``value`` is anything with ``value_of(physical (..., 4), belief (..., 2))`` (a
    ``learned_values.GridValue``). The slice is the value at t = 0 (the speed, the human and the
    belief move later): green where the start's situation is recoverable (V >= 0), red where not,
    the zero level set in black.
    """
    x0 = np.asarray(physical0, float)
    b0 = np.asarray(belief0, float)
    if x0.shape != (4,) or b0.shape != (2,):
        raise ValueError(f"expected a crossing-5d state (4,) and belief (2,), got {x0.shape}, "
                         f"{b0.shape}")
    margins = value.scenario.margins
    px = np.linspace(max(40.0, float(value.grid.axis("ego_x")[0])),
                     min(102.0, float(value.grid.axis("ego_x")[-1])), resolution[0])
    py = np.linspace(margins.road_lower_y, margins.road_upper_y, resolution[1])
    gx, gy = np.meshgrid(px, py)
    phys = np.stack([gx, gy, np.full_like(gx, x0[2]), np.full_like(gx, x0[3])], axis=-1)
    v = value.value_of(phys, np.broadcast_to(b0, phys.shape[:-1] + (2,)))
    fig = Figure(figsize=(9.0, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    lim = float(np.nanmax(np.abs(np.clip(v, -3.0, 3.0)))) or 1.0
    mesh = ax.pcolormesh(px, py, np.clip(v, -lim, lim), cmap="RdYlGn", vmin=-lim, vmax=lim,
                         shading="auto")
    ax.contour(px, py, v, levels=[0.0], colors="black", linewidths=1.2)
    fig.colorbar(mesh, ax=ax, label="value (m of margin)")
    ax.axvline(margins.line_x, color="grey", ls=":", lw=1)
    ax.plot([margins.line_x], [x0[3]], "o", color="black", ms=6, label="human at t = 0")
    colours = ("#1f4e9c", "#e07b00", "#7a3d9c", "#2a7f62")
    for k, (label, path) in enumerate(trajectories.items()):
        path = np.asarray(path, float)
        ax.plot(path[:, 0], path[:, 1], color=colours[k % len(colours)], lw=2, label=label)
    ax.set_xlim(px[0], px[-1])
    ax.set_ylim(min(margins.road_lower_y, x0[3]) - 0.5, max(margins.road_upper_y, x0[3]) + 0.5)
    ax.set_xlabel("p_x (m)")
    ax.set_ylabel("p_y (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"{value.variant} value at v = {x0[2]:.1f} m/s, y_h = {x0[3]:.1f} m, "
                 f"b_pedestrian = {b0[0]:.2f} (t = 0)", fontsize=10)
    fig.tight_layout()
    return fig

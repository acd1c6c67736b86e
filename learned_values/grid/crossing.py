"""crossing-5d as a ``LineGame``: the grid, the control lattices and the four value variants.

Grid (axis order of ``game.AXES``)
---------------------------------------
* ``belief``: log-odds ``s = log(b_pedestrian / b_segway)``. When the scenario's likelihood moves
  the log-odds by whole multiples of one step ``delta`` for every opponent speed of the lattice,
  and the thresholds and the clamp are whole multiples too (the default crossing-5d: delta =
  ln(4)/4, thresholds at -+4 delta, clamp at -+10 delta), the axis is that lattice and every
  belief transition from a node lands on a node (exact). Otherwise the axis is ``belief_nodes``
  uniform nodes over the clamp range with the threshold log-odds inserted as nodes, and
  transitions interpolate. The plausibility test at a node uses the library's tolerance
  (``games.hypotheses.PLAUSIBILITY_TOL``), so 1 - 0.8 counts as 0.2.
* ``opponent_y`` and ``ego_y``: uniform with spacing ``speed step * dt``: the opponent's speeds
  are the lattice ``lower, lower + opponent_speed_step, ..., upper`` of its box (2 m/s: -8..2,
  spacing 0.2 m), the ego's lateral speeds ``{-w_max, 0, w_max}`` refined ``lateral_refine``
  times (spacing ``w_max dt / lateral_refine``). Every box corner is a lattice point.
* ``speed`` ``[0, 20]`` uniform and ``ego_x`` (``ego_x_nodes``, ending at or beyond the target
  line plus one step, 100 + v_max dt), interpolated. The default ``ego_x`` nodes are 0.5 m apart
  around the crossing line (84-96 m) and 2 m apart before it: at a lateral gap just under the
  collision radius the collision zone along p_x is only 1-2 m long, and a coarser p_x axis lets
  the value "jump over" it (a 4 m axis gave the value-optimal policy 12 % failures); and p_x
  interpolation between far nodes makes the value drift down along the value's own optimal
  play (with 5 m nodes before the line: 5 % of states lost more than 0.05 per step, which the
  least-restrictive switch turned into 10.7 % failures).
* Ego accelerations ``accelerations`` (default {-6, -3, 0, 2, 4}: both corners of [-6, 4]).

Variants (``VARIANTS``)
-----------------------
* ``deception-game``: the belief-space game; the opponent's admissible speeds at a belief node
  are the lattice points in the inferred bound of that belief (paper eq. 5).
* ``pedestrian`` / ``segway``: belief-less (one belief node), the opponent confined to one
  type's box for ever (the MAP baseline uses the value of the most likely type).
* ``robust``: belief-less, the opponent may use the union of all types' boxes (the optimal CBF of
  the paper). The contingency baseline switches between these three by the current belief.
* ``deception-game-avoid``, ``pedestrian-avoid``, ``segway-avoid``, ``robust-avoid``
  (``AVOID_VARIANTS``): the same games with the avoid-only objective (``game``: stay out
  of the failure set for ever, no target); past the last p_x node the value is the road margin
  there (the human, on the line x = 90 m, can no longer reach the ego). The policies fall back
  to these outside their reach-avoid set.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from games.hypotheses import BoxSet
from games.scenario import Scenario

from .game import AXES, LineGame
from .lattice import Grid

__all__ = ["VARIANTS", "AVOID_VARIANTS", "ALL_VARIANTS", "CrossingGridConfig", "build_game",
           "belief_axis", "type_sets", "log_odds", "opponent_set_name", "objective_of"]

VARIANTS = ("deception-game", "pedestrian", "segway", "robust")
AVOID_VARIANTS = ("deception-game-avoid", "pedestrian-avoid", "segway-avoid", "robust-avoid")
ALL_VARIANTS = VARIANTS + AVOID_VARIANTS


def objective_of(variant: str) -> str:
    """``"avoid"`` for the ``*-avoid`` variants, else ``"reach-avoid"``."""
    return "avoid" if variant.endswith("-avoid") else "reach-avoid"


def opponent_set_name(variant: str) -> str:
    """The opponent set of a variant: ``deception-game`` or a belief-less set name."""
    return variant.removesuffix("-avoid")
DEFAULT_EGO_X = tuple(float(x) for x in np.unique(np.concatenate([
    np.arange(40.0, 84.1, 2.0), np.arange(84.5, 96.01, 0.5), [97.0, 98.0, 100.0, 102.0, 104.0]])))


@dataclass(frozen=True, kw_only=True)
class CrossingGridConfig:
    """Resolution of the crossing-5d grid game (see the module docstring).

    opponent_y: range of the human's y covered by the grid (m).
    ego_y: range of the ego's lateral position (m); the road band [0.9, 10.6] must lie inside.
    speed_nodes: nodes on [0, v_max].
    ego_x_nodes: the nodes of the longitudinal axis (m), increasing.
    accelerations: the ego's longitudinal lattice (m/s^2), must contain both box corners.
    lateral_refine: ego lateral speeds ``k w_max / lateral_refine`` for |k| <= lateral_refine.
    opponent_speed_step: spacing of the opponent's speed lattice (m/s).
    belief_nodes: nodes of the belief axis when the lattice is not exact (else ignored).
    clip_next_failure: clip interpolated next values to the exact failure margin there.
    opponent_low_edge: the human moving below the first opponent_y node: ``"exclude"`` (that
        speed is not admissible there; every node must keep one, e.g. u = 0) or ``"clamp"`` (it
        stays on the first node: for a human who only moves down, put the first node where it can
        no longer reach the ego, y <= road_lower_y - collision_radius; the value object then
        reads a y_h below the axis at the first node).
    """

    opponent_y: tuple[float, float] = (-3.0, 17.0)
    ego_y: tuple[float, float] = (0.9, 10.7)
    speed_nodes: int = 11
    ego_x_nodes: tuple[float, ...] = DEFAULT_EGO_X
    accelerations: tuple[float, ...] = (-6.0, -3.0, 0.0, 2.0, 4.0)
    lateral_refine: int = 1
    opponent_speed_step: float = 2.0
    belief_nodes: int = 21
    clip_next_failure: bool = True
    opponent_low_edge: str = "exclude"

    def __post_init__(self):
        if self.opponent_low_edge not in ("exclude", "clamp"):
            raise ValueError(f"opponent_low_edge: expected 'exclude' or 'clamp', got "
                             f"{self.opponent_low_edge!r}")
        if not self.opponent_y[0] < self.opponent_y[1]:
            raise ValueError(f"opponent_y: expected lower < upper, got {self.opponent_y}")
        if not self.ego_y[0] < self.ego_y[1]:
            raise ValueError(f"ego_y: expected lower < upper, got {self.ego_y}")
        if int(self.speed_nodes) < 2:
            raise ValueError(f"speed_nodes: expected >= 2, got {self.speed_nodes}")
        x = np.asarray(self.ego_x_nodes, dtype=float)
        if x.ndim != 1 or x.size < 2 or not np.all(np.diff(x) > 0):
            raise ValueError(f"ego_x_nodes: expected at least two increasing nodes, got "
                             f"{self.ego_x_nodes}")
        if int(self.lateral_refine) < 1:
            raise ValueError(f"lateral_refine: expected >= 1, got {self.lateral_refine}")
        if not self.opponent_speed_step > 0:
            raise ValueError(f"opponent_speed_step: expected > 0, got "
                             f"{self.opponent_speed_step}")
        if int(self.belief_nodes) < 3:
            raise ValueError(f"belief_nodes: expected >= 3, got {self.belief_nodes}")
        if len(self.accelerations) < 2:
            raise ValueError(f"accelerations: expected at least the two box corners, got "
                             f"{self.accelerations}")

    def as_dict(self) -> dict:
        """JSON-ready fields; ``opponent_low_edge`` only when not ``"exclude"`` (so the cache and
        bundle keys of the configs that existed before it are unchanged)."""
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}
        if out["opponent_low_edge"] == "exclude":
            del out["opponent_low_edge"]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> CrossingGridConfig:
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


def log_odds(belief_first: np.ndarray) -> np.ndarray:
    """``log(b / (1 - b))`` of the first hypothesis's probability."""
    b = np.asarray(belief_first, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.log(b) - np.log1p(-b)


def _check_scenario(scenario: Scenario) -> None:
    if scenario.name != "crossing-5d":
        raise ValueError(f"expected the crossing-5d scenario, got {scenario.name!r}")


def type_sets(scenario: Scenario) -> dict[str, tuple[float, float]]:
    """``{type name: (lower, upper)}`` of the opponent's speed for every type."""
    _check_scenario(scenario)
    (family,) = scenario.hypotheses.families
    out = {}
    for hyp in family.hypotheses:
        if not isinstance(hyp.control_set, BoxSet):
            raise ValueError(f"type {hyp.name!r}: expected a constant box")
        out[hyp.name] = (float(hyp.control_set.lower[0]), float(hyp.control_set.upper[0]))
    return out


def opponent_lattice(scenario: Scenario, step: float) -> np.ndarray:
    lo, hi = scenario.hypotheses.full_lower[0], scenario.hypotheses.full_upper[0]
    count = (hi - lo) / step
    if abs(count - round(count)) > 1e-9:
        raise ValueError(f"opponent_speed_step: expected a divisor of the box width {hi - lo}, "
                         f"got {step}")
    speeds = lo + step * np.arange(int(round(count)) + 1)
    for name, (a, b) in type_sets(scenario).items():
        for corner in (a, b):
            if np.min(np.abs(speeds - corner)) > 1e-9:
                raise ValueError(f"opponent_speed_step: expected a lattice containing the corner "
                                 f"{corner} of type {name!r}")
    return speeds


def _max_log_odds(scenario: Scenario) -> float:
    updater = scenario.updater
    if hasattr(updater, "max_log_odds"):
        return float(updater.max_log_odds)
    floor = float(getattr(updater, "floor", 0.0))
    if floor <= 0:
        raise ValueError("belief updater: expected a floor or a clamp that bounds the belief")
    return math.log((1.0 - floor) / floor)


def _next_log_odds(scenario: Scenario, s: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Log-odds after each lattice speed from each log-odds node, by the scenario's updater."""
    b = 1.0 / (1.0 + np.exp(-s))
    belief = np.stack([b, 1.0 - b], axis=-1)[:, None, :]
    belief = np.broadcast_to(belief, (s.size, speeds.size, 2))
    x = np.zeros((s.size, speeds.size, scenario.dynamics.state_dim))
    nxt = scenario.updater.update(belief, x, speeds[None, :, None] * np.ones((s.size, 1, 1)))
    return log_odds(nxt[..., 0])


def belief_axis(scenario: Scenario, speeds: np.ndarray, nodes: int) -> tuple[np.ndarray, bool]:
    """The log-odds axis and whether it is lattice-exact (see the module docstring)."""
    s_max = _max_log_odds(scenario)
    (family,) = scenario.hypotheses.families
    eps = family.threshold
    thresholds = [math.log(eps / (1 - eps)), -math.log(eps / (1 - eps))] if 0 < eps < 1 else []
    steps = _next_log_odds(scenario, np.zeros(1), speeds)[0]
    nonzero = np.abs(steps[np.abs(steps) > 1e-12])
    if nonzero.size:
        delta = float(np.min(nonzero))
        multiples = [*steps, s_max, *thresholds]
        exact = all(abs(m / delta - round(m / delta)) < 1e-6 for m in multiples)
        if exact:
            count = int(round(s_max / delta))
            return delta * np.arange(-count, count + 1), True
    axis = np.linspace(-s_max, s_max, int(nodes))
    axis = np.unique(np.concatenate([axis, [t for t in thresholds if abs(t) < s_max]]))
    return axis, False


def _margin_nodes(scenario: Scenario, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    y_o, y_e, v, x = (grid.axis(n) for n in AXES[1:])
    yy, pp, vv, xx = np.meshgrid(y_o, y_e, v, x, indexing="ij")
    state = np.stack([xx, pp, vv, yy], axis=-1)
    return scenario.margins.failure(state), scenario.margins.target(state)


def build_game(scenario: Scenario, variant: str = "deception-game",
               config: CrossingGridConfig | None = None,
               thresholds: float | None = None) -> tuple[LineGame, dict]:
    """The ``LineGame`` of one variant and a dict describing the discretisation.

    ``thresholds`` overrides epsilon of the type family (deception-game only; monotonicity
    checks). The dict records the lattices and whether belief transitions are exact.
    """
    _check_scenario(scenario)
    if variant not in ALL_VARIANTS:
        raise ValueError(f"variant: expected one of {ALL_VARIANTS}, got {variant!r}")
    objective = objective_of(variant)
    set_name = opponent_set_name(variant)
    config = CrossingGridConfig() if config is None else config
    ego = scenario.dynamics.ego
    dt = scenario.dt
    speeds = opponent_lattice(scenario, config.opponent_speed_step)
    w_max = float(ego.lateral_speed_bounds[1])
    if abs(ego.lateral_speed_bounds[0] + w_max) > 1e-12:
        raise ValueError("expected symmetric lateral speed bounds")
    r = int(config.lateral_refine)
    lateral = w_max * np.arange(-r, r + 1) / r
    accel = np.array(sorted(set(config.accelerations)), dtype=np.float64)
    a_lo, a_hi = ego.accel_bounds
    if abs(accel[0] - a_lo) > 1e-12 or abs(accel[-1] - a_hi) > 1e-12:
        raise ValueError(f"accelerations: expected both corners {ego.accel_bounds}, got "
                         f"{config.accelerations}")
    h_opp = config.opponent_speed_step * dt
    h_ego = w_max * dt / r

    def uniform(lo, hi, h, name):
        n = (hi - lo) / h
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"{name}: expected a range that is a whole number of {h:g} m cells, "
                             f"got {(lo, hi)}")
        return lo + h * np.arange(int(round(n)) + 1)

    y_o = uniform(*config.opponent_y, h_opp, "opponent_y")
    y_e = uniform(*config.ego_y, h_ego, "ego_y")
    margins = scenario.margins
    if y_e[0] > margins.road_lower_y + 1e-9 or y_e[-1] < margins.road_upper_y - 1e-9:
        raise ValueError(f"ego_y: expected the road band [{margins.road_lower_y}, "
                         f"{margins.road_upper_y}] inside the range, got {config.ego_y}")
    v_lo, v_hi = ego.speed_bounds
    v = np.linspace(v_lo, v_hi, int(config.speed_nodes))
    x = np.asarray(config.ego_x_nodes, dtype=float)
    if x[-1] < margins.completion_x + v_hi * dt - 1e-9:
        raise ValueError(f"ego_x_nodes: expected the last node at or beyond the target line plus "
                         f"one step ({margins.completion_x + v_hi * dt}), got {x[-1]}")

    space = scenario.hypotheses
    if thresholds is not None:
        space = space.with_thresholds([float(thresholds)])
    info = {"variant": variant, "objective": objective, "opponent_speeds": speeds.tolist(),
            "lateral_speeds": lateral.tolist(), "accelerations": accel.tolist(),
            "belief_exact": True}
    if set_name == "deception-game":
        s_axis, exact = belief_axis(scenario, speeds, config.belief_nodes)
        belief_next = np.clip(_next_log_odds(scenario, s_axis, speeds), s_axis[0], s_axis[-1])
        b = 1.0 / (1.0 + np.exp(-s_axis))
        belief = np.stack([b, 1.0 - b], axis=-1)
        bound = space.inferred_bound(np.zeros((s_axis.size, scenario.dynamics.state_dim)),
                                     belief)
        allowed = np.stack([bound.contains(np.full((s_axis.size, 1), u)) for u in speeds],
                           axis=-1)
        info["belief_exact"] = bool(exact)
        info["threshold"] = float(space.families[0].threshold)
    else:
        s_axis = np.zeros(1)
        belief_next = np.zeros((1, speeds.size))
        sets = type_sets(scenario)
        boxes = list(sets.values()) if set_name == "robust" else [sets[set_name]]
        allowed = np.array([[any(lo - 1e-9 <= u <= hi + 1e-9 for lo, hi in boxes)
                             for u in speeds]])
    grid = Grid((s_axis, y_o, y_e, v, x), AXES)
    failure, target = _margin_nodes(scenario, grid)
    road = margins.failure_terms
    # Value of next states past the last ego_x node: min(g, l) at the last node (a lower bound
    # of the value of a completed trial, see game.py); avoid: g there (the road margin: the
    # human on the crossing line cannot reach the ego any more).
    beyond = failure[:, :, 0, -1] if objective == "avoid" else \
        np.minimum(failure[:, :, 0, -1], target[:, :, 0, -1])
    below = road(np.array([[x[0], y_e[0] - h_ego, 0.0, 0.0]]))["road"][0]
    above = road(np.array([[x[0], y_e[-1] + h_ego, 0.0, 0.0]]))["road"][0]
    if not (below < 0 and above < 0):
        raise ValueError("ego_y: expected the first cell beyond either end to be off the road")
    def next_failure(y_o, y_e, speed, x_e):
        state = np.stack(np.broadcast_arrays(x_e, y_e, speed, y_o), axis=-1)
        return margins.failure(state)

    game = LineGame(grid=grid, dt=dt, accelerations=accel, lateral_speeds=lateral,
                    opponent_speeds=speeds, belief_next=belief_next, opponent_allowed=allowed,
                    failure=failure, target=target, beyond_x_value=beyond,
                    off_grid_y_value=(float(below), float(above)),
                    speed_bounds=(float(v_lo), float(v_hi)),
                    next_failure=next_failure if config.clip_next_failure else None,
                    objective=objective,
                    opponent_clamp_low=config.opponent_low_edge == "clamp")
    return game, info

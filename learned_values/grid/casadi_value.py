"""A crossing-5d grid value as a CasADi expression (``casadi.interpolant``), with exact
derivatives.

``grid_interpolant(grid, values, method)`` is a CasADi function of the grid coordinates
``(ndim,)`` over the same lattice as ``Grid.interpolate``; ``grid_value_function(value,
method)`` is the value ``V(x, b)`` of a ``GridValue`` read the same way as ``GridValue.value_of``
inside the lattice::

    s   = log(b_0) - log(1 - b_0)                 (belief-space variants; 0 for the others)
    raw = I(s, y_h, p_y, v, p_x)                  (I: the interpolant)
    V   = min(g(x), max(l(x), raw))               (avoid variants: min(g(x), raw))

with the exact margins of crossing-5d (``games.scenarios.crossing5d.CrossingLineMargins``:
``g = min(p_y - 0.9, 10.6 - p_y, |(p_x, p_y) - (90, y_h)| - 3)``, ``l = p_x - 100``).

Error against the grid's own (multilinear) interpolation: none beyond rounding. CasADi's
``"linear"`` interpolant is the same multilinear function as ``Grid.interpolate`` inside the
lattice: measured max |difference| 0.0 at 2000 random off-grid points of a solved crossing-5d
deception-game grid (``tests/test_casadi_values.py`` checks <= 1e-12). Its derivative, exact
from CasADi, is the cell's slope: piecewise constant, with a jump on cell faces (CasADi takes
one side), so an NLP solver meets kinks there, as it does at the ``min`` / ``max`` of the
margins.

Why not CasADi's ``"bspline"`` interpolant (measured, CasADi 3.8.2): its build took 17.6 s for a
4 x 4 x 4 x 3 x 4 lattice of random values (768 nodes) and did not reproduce the node values
(-0.028 against 0.035 at an interior node), so it is neither an interpolation of the grid nor
buildable for the windows an MPC needs; a smooth value is left for later.

What is not reproduced: ``GridValue``'s edge rules outside the lattice (NaN off the grid, the
target rule beyond the last p_x node, the road margin off the p_y axis). Outside the lattice
CasADi extrapolates (from the boundary cell for ``"linear"``); use the expression only where the
lattice covers the states (the MPC's one-step states from a state inside it, away from its
edges). An axis of one node (the belief axis of the belief-less variants) is dropped: its
coordinate is ignored.

Building the interpolant copies the values into the function (the bundled crossing-5d grid has
60 million nodes, 480 MB in float64: build a window, ``window_of``).

Importing this module imports casadi; ``learned_values.grid`` does not import it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from games.scenarios.crossing5d import CrossingLineMargins

from .lattice import Grid
from .value import GridValue

__all__ = ["grid_interpolant", "grid_value_function", "window_of", "OneStepGridQ",
           "HorizonGridValue", "METHODS"]

METHODS = ("linear",)


def grid_interpolant(grid: Grid, values: np.ndarray, method: str = "linear",
                     name: str = "grid_value") -> ca.Function:
    """``f(point (ndim,)) -> scalar``: ``values (*grid.shape)`` interpolated over ``grid``."""
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    values = np.asarray(values, dtype=np.float64)
    if values.shape != grid.shape:
        raise ValueError(f"values: expected shape {grid.shape}, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("values: expected finite values, got NaN or infinity")
    active = [k for k in range(grid.ndim) if grid.shape[k] > 1]
    if not active:
        raise ValueError(f"grid: expected an axis of two or more nodes, got shape {grid.shape}")
    reduced = values.reshape(tuple(grid.shape[k] for k in active))
    axes = [list(grid.axes[k]) for k in active]
    inner = ca.interpolant(name + "_" + method, method, axes, reduced.ravel(order="F"))
    point = ca.MX.sym("point", grid.ndim)
    out = inner(ca.vertcat(*[point[k] for k in active]))
    return ca.Function(name, [point], [out], ["point"], ["value"])


def window_of(grid: Grid, values: np.ndarray, lower, upper) -> tuple[Grid, np.ndarray]:
    """The sub-lattice (and its values) of the nodes that cover the box ``[lower, upper]``
    (``(ndim,)`` each): per axis the nodes from the last one at or below ``lower`` to the
    first one at or above ``upper``, clipped to the axis."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if lower.shape != (grid.ndim,) or upper.shape != (grid.ndim,) or np.any(lower > upper):
        raise ValueError(f"lower, upper: expected ({grid.ndim},) with lower <= upper, got "
                         f"{lower.shape} and {upper.shape}")
    slices = []
    for axis, lo, hi in zip(grid.axes, lower, upper, strict=True):
        i = int(np.clip(np.searchsorted(axis, lo, side="right") - 1, 0, axis.size - 1))
        j = int(np.clip(np.searchsorted(axis, hi, side="left"), 0, axis.size - 1))
        slices.append(slice(i, max(j, i) + 1))
    sub = Grid(tuple(a[s] for a, s in zip(grid.axes, slices, strict=True)), grid.names)
    return sub, np.asarray(values)[tuple(slices)]


def grid_value_function(value: GridValue, method: str = "linear", *, grid: Grid | None = None,
                        values: np.ndarray | None = None) -> ca.Function:
    """``V(x (4), b (2)) -> scalar`` of the module docstring for ``value``; ``grid`` /
    ``values``: a window of its lattice (``window_of``) in place of the whole lattice."""
    margins = value.scenario.margins
    if not isinstance(margins, CrossingLineMargins):
        raise ValueError(f"value: expected a crossing-5d value (CrossingLineMargins), got "
                         f"{type(margins).__name__}")
    if (grid is None) != (values is None):
        raise ValueError("grid, values: expected both or neither")
    grid = value.grid if grid is None else grid
    values = value.values if values is None else values
    label = value.variant.replace("-", "_")
    interp = grid_interpolant(grid, values, method, name=f"{label}_raw")
    x = ca.MX.sym("x", 4)
    b = ca.MX.sym("b", 2)
    px, py, v, yh = x[0], x[1], x[2], x[3]
    s = ca.log(b[0]) - ca.log(1 - b[0]) if value._cache["belief_space"] else ca.MX(0)
    raw = interp(ca.vertcat(s, yh, py, v, px))
    road = ca.fmin(py - margins.road_lower_y, margins.road_upper_y - py)
    collision = ca.sqrt((px - margins.line_x) ** 2 + (py - yh) ** 2) - margins.collision_radius
    g = ca.fmin(road, collision)
    if value.objective == "avoid":
        out = ca.fmin(g, raw)
    else:
        out = ca.fmin(g, ca.fmax(px - margins.completion_x, raw))
    return ca.Function(f"{label}_value", [x, b], [out], ["x", "b"], ["v"])


# --- the one-step game value Q(z, u_0) as constraint rows of an MPC -------------------------------
_WINDOW = (4, 3, 3)  # nodes of the (p_y, v, p_x) window: covers every one-step successor
_INACTIVE = 1e3  # added to the rows of an opponent action the game does not admit


class OneStepGridQ:
    """``Q(z, u) = offset + min_j V(F(z, u, u_j))`` of a crossing-5d grid value as CasADi rows
    whose minimum is Q, for the first control of an MPC (``planners.FirstStepConstraint``).

    Construction (why it needs no 60 M-node interpolant). Over one step the belief and the
    opponent move independently of the ego's control (the Bayesian update reads the opponent's
    action only), so for each opponent lattice speed ``u_j`` the successor's ``(log-odds, y_h)``
    are numbers fixed by z. ``parameters`` interpolates the grid there exactly (multilinear
    interpolation is separable) at the nodes of a small ``(p_y, v, p_x)`` window (4 x 3 x 3
    nodes) that holds every successor ego state of any control in the box (p_y moves by at most
    ``dt * 2`` = 0.2 m, one cell; v by 0.6 m/s, under a 2 m/s cell; p_x by ``dt v`` plus 0.05 m
    of spread); the rows interpolate that table multilinearly (hat functions of the window's
    axes, which are parameters too) at the successor of ``(x_0, u_0)``. So the CasADi graph is
    built once, pure SX (fatrop's ``expand`` and the C code generation take it as it is), and
    every solve re-parameterises the window around its own state; the result equals
    ``GridValue.q_value`` to rounding inside the lattice (``tests/test_value_constrained.py``).

    Rows (each >= margin required; their minimum is Q)::

        road:       p_y' - road_lower + offset,  road_upper - p_y' + offset
        collision:  |(p_x', p_y') - (line_x, y_h'_j)| - radius + offset          (each j)
        value:      max(l(x') + l_shift, I_j(p_y', v', p_x')) + offset              (each j)

    with ``l_shift = 0`` for a reach-avoid value and ``-1e6`` for an avoid-only value (whose
    value is ``min(g, I)``), and inactive actions (outside the game's admissible set, or taking
    the opponent off the grid) shifted up by 1e3 so that they never bind.

    Parameter layout (``theta``): the window axes (4 + 3 + 3), per opponent speed its table
    (36, C order over (p_y, v, p_x)), ``y_h'`` and ``active``; then ``l_shift``, ``offset``.
    """

    def __init__(self, value: GridValue):
        margins = value.scenario.margins
        if not isinstance(margins, CrossingLineMargins):
            raise ValueError(f"value: expected a crossing-5d value (CrossingLineMargins), got "
                             f"{type(margins).__name__}")
        ego = value.scenario.dynamics.ego
        self.scenario, self.margins = value.scenario, margins
        self.dt = float(ego.dt)
        self.control_lower, self.control_upper = ego.control_lower, ego.control_upper
        self.speeds = value.opponent_speeds
        k, (ny, nv, nx) = self.speeds.size, _WINDOW
        self.table_size = ny * nv * nx
        self.parameter_dim = ny + nv + nx + k * (self.table_size + 2) + 2
        x0, u0 = ca.SX.sym("x0", 3), ca.SX.sym("u0", 2)
        theta = ca.SX.sym("theta", self.parameter_dim)
        shared = ca.SX.sym("shared", 0)
        self.rows = ca.Function("grid_q_rows", [x0, u0, theta, shared],
                                [self._rows(x0, u0, theta)], ["x0", "u0", "theta", "shared"],
                                ["rows"])

    def _rows(self, x0, u0, theta):
        h, mg = self.dt, self.margins
        ny, nv, nx = _WINDOW
        px = x0[0] + h * x0[2] + 0.5 * h * h * u0[0]
        py = x0[1] + h * u0[1]
        v = x0[2] + h * u0[0]
        ay, av, ax = theta[0:ny], theta[ny:ny + nv], theta[ny + nv:ny + nv + nx]
        wy, wv, wx = _hats(ay, py), _hats(av, v), _hats(ax, px)
        weights = [wy[i] * wv[j] * wx[k] for i in range(ny) for j in range(nv)
                   for k in range(nx)]
        tail = theta.numel() - 2
        l_shift, offset = theta[tail], theta[tail + 1]
        rows = [py - mg.road_lower_y + offset, mg.road_upper_y - py + offset]
        start = ny + nv + nx
        for _ in range(self.speeds.size):
            table = theta[start:start + self.table_size]
            yh, active = theta[start + self.table_size], theta[start + self.table_size + 1]
            start += self.table_size + 2
            raw = sum(table[i] * weights[i] for i in range(self.table_size))
            idle = (1 - active) * _INACTIVE
            distance = ca.sqrt((px - mg.line_x) ** 2 + (py - yh) ** 2 + 1e-12)
            rows.append(distance - mg.collision_radius + offset + idle)
            rows.append(ca.fmax(px - mg.completion_x + l_shift, raw) + offset + idle)
        return ca.vertcat(*rows)

    def parameters(self, value: GridValue, z, offset) -> np.ndarray:
        """``theta (B, parameter_dim)`` at the joint states ``z`` (batch ``(B,)``) for the
        variant ``value`` (reach-avoid or avoid-only, any lattice of crossing-5d) and the shift
        ``offset`` (scalar or ``(B,)``) added to its Q."""
        from games.joint import JointState

        from .crossing import log_odds

        phys = np.atleast_2d(np.asarray(z.physical, dtype=np.float64))
        bel = np.atleast_2d(np.asarray(z.belief, dtype=np.float64))
        n, k, h = phys.shape[0], self.speeds.size, self.dt
        grid = value.grid
        lo, hi = self.control_lower, self.control_upper
        px, py, v = phys[:, 0], phys[:, 1], phys[:, 2]
        ranges = (  # successor ranges of (p_y, v, p_x) over the control box
            (py + h * lo[1], py + h * hi[1]),
            (np.clip(v + h * lo[0], 0, None), v + h * hi[0]),
            (px + h * v + 0.5 * h * h * lo[0], px + h * v + 0.5 * h * h * hi[0]))
        windows = []
        for axis_name, size, (low, _) in zip(("ego_y", "speed", "ego_x"), _WINDOW, ranges,
                                             strict=True):
            axis = grid.axis(axis_name)
            first = np.clip(np.searchsorted(axis, low, side="right") - 1, 0, axis.size - size)
            windows.append(axis[first[:, None] + np.arange(size)])  # (B, size)
        # successors of the opponent and the belief for every lattice speed (ego-independent)
        rep = JointState(np.repeat(phys, k, axis=0), np.repeat(bel, k, axis=0))
        u_o = np.tile(self.speeds, n)[:, None]
        u_e = np.zeros((n * k, 2))
        nxt, _ = self.scenario.game.step_unchecked(rep, u_e, u_o, project=False)
        yh_next = nxt.physical[:, 3].reshape(n, k)
        s_next = (log_odds(nxt.belief[:, 0]) if value._cache["belief_space"]
                  else np.zeros(n * k)).reshape(n, k)
        wy, wv, wx = windows
        nodes = np.stack(np.broadcast_arrays(wy[:, :, None, None], wv[:, None, :, None],
                                             wx[:, None, None, :]), axis=-1).reshape(n, -1, 3)
        points = np.concatenate([
            np.broadcast_to(s_next[:, :, None, None], (n, k, self.table_size, 1)),
            np.broadcast_to(yh_next[:, :, None, None], (n, k, self.table_size, 1)),
            np.broadcast_to(nodes[:, None], (n, k, self.table_size, 3))], axis=-1)
        tables = grid.interpolate(value.values, points)  # (B, K, 36)
        mask = value.opponent_mask(JointState(phys, bel)) & np.all(np.isfinite(tables), axis=-1)
        tables = np.where(mask[:, :, None], tables, 0.0)
        per_speed = np.concatenate([tables, yh_next[:, :, None], mask[:, :, None]], axis=-1)
        l_shift = np.full((n, 1), -1e6 if value.objective == "avoid" else 0.0)
        offset = np.broadcast_to(np.asarray(offset, dtype=np.float64), (n,))[:, None]
        return np.concatenate([wy, wv, wx, per_speed.reshape(n, -1), l_shift, offset], axis=1)


# nodes of a horizon stage's (p_y, v, p_x) window around the guess: 1.4 m, 6 m/s, and 2.5-10 m
# of p_x (the bundled lattice's p_x cells are 0.5 m near the crossing line, 2 m elsewhere)
_HORIZON_WINDOW = (8, 4, 6)


class HorizonGridValue:
    """``V(x, b)`` of a crossing-5d grid value at a planned state ``x = (p_x, p_y, v)`` with the
    belief frozen and the opponent at a given ``y_h``, as CasADi rows whose minimum is V, for the
    horizon stages of an MPC (``planners.HorizonValueConstraint``).

    As in ``OneStepGridQ``, the (log-odds, y_h) coordinates of a stage are numbers (the frozen
    belief, the predicted opponent), so ``stage_parameters`` interpolates the grid there exactly
    at the nodes of a ``(p_y, v, p_x)`` window (``window`` nodes, default 8 x 4 x 6: 1.4 m,
    6 m/s and 2.5 m (0.5 m cells near the line) to 10 m of p_x) placed around an initial guess
    of the stage's state, and the rows interpolate that table multilinearly. Unlike the
    one-step window, this one cannot hold every state the solver may visit: outside it the
    hat functions clamp to the window's faces (the value of the nearest face point: an
    approximation there, which the plan record's values and ``GridValue.value_of`` at the
    plan's states let a caller measure).

    Rows (each >= margin required; their minimum is V, the ``GridValue.value_of`` rule inside
    the lattice)::

        road:       p_y - road_lower + offset,  road_upper - p_y + offset
        collision:  |(p_x, p_y) - (line_x, y_h)| - radius + offset    (+1e3 without opponent)
        value:      max(l(x) + l_shift, I(p_y, v, p_x)) + offset

    every row + 1e3 on a stage whose table is not finite (the opponent off the grid: no value
    there). ``l_shift``: 0 (reach-avoid) or -1e6 (avoid-only value ``min(g, I)``).

    Parameter layout per stage (``theta``): the window axes (ny + nv + nx), the table (C order
    over (p_y, v, p_x)), ``y_h``, ``present``, ``active``, ``l_shift``, ``offset``.
    """

    def __init__(self, value: GridValue, window: tuple[int, int, int] = _HORIZON_WINDOW):
        margins = value.scenario.margins
        if not isinstance(margins, CrossingLineMargins):
            raise ValueError(f"value: expected a crossing-5d value (CrossingLineMargins), got "
                             f"{type(margins).__name__}")
        window = tuple(int(w) for w in window)
        if len(window) != 3 or min(window) < 2:
            raise ValueError(f"window: expected three node counts >= 2, got {window}")
        for name, size in zip(("ego_y", "speed", "ego_x"), window, strict=True):
            if size > value.grid.axis(name).size:
                raise ValueError(f"window: expected at most {value.grid.axis(name).size} nodes "
                                 f"on {name}, got {size}")
        self.scenario, self.margins, self.window = value.scenario, margins, window
        ny, nv, nx = window
        self.table_size = ny * nv * nx
        self.parameter_dim = ny + nv + nx + self.table_size + 5
        x, theta = ca.SX.sym("x", 3), ca.SX.sym("theta", self.parameter_dim)
        self.rows = ca.Function("grid_horizon_rows", [x, theta], [self._rows(x, theta)],
                                ["x", "theta"], ["rows"])

    def _rows(self, x, theta):
        mg = self.margins
        ny, nv, nx = self.window
        px, py, v = x[0], x[1], x[2]
        ay, av, ax = theta[0:ny], theta[ny:ny + nv], theta[ny + nv:ny + nv + nx]
        wy, wv, wx = _hats(ay, py), _hats(av, v), _hats(ax, px)
        start = ny + nv + nx
        table = theta[start:start + self.table_size]
        yh, present, active, l_shift, offset = (theta[start + self.table_size + i]
                                                for i in range(5))
        raw = sum(table[(i * nv + j) * nx + k] * wy[i] * wv[j] * wx[k]
                  for i in range(ny) for j in range(nv) for k in range(nx))
        idle = (1 - active) * _INACTIVE
        distance = ca.sqrt((px - mg.line_x) ** 2 + (py - yh) ** 2 + 1e-12)
        rows = [py - mg.road_lower_y, mg.road_upper_y - py,
                distance - mg.collision_radius + (1 - present) * _INACTIVE,
                ca.fmax(px - mg.completion_x + l_shift, raw)]
        return ca.vertcat(*rows) + offset + idle

    def stage_parameters(self, value: GridValue, belief, opponent_y, present, guess,
                         offset: float = 0.0) -> np.ndarray:
        """``theta (S, parameter_dim)`` for S stages of ``value`` (reach-avoid or avoid-only)
        with the belief ``belief (nb,)`` frozen, the opponent at ``opponent_y (S,)`` (present
        where ``present (S,)`` is nonzero) and the windows around ``guess (S, 3)`` (each
        stage's guessed ``(p_x, p_y, v)``); ``offset`` is added to every row (the avoid
        branch's shift)."""
        guess = np.atleast_2d(np.asarray(guess, dtype=np.float64))
        yh = np.asarray(opponent_y, dtype=np.float64).reshape(-1)
        present = np.asarray(present, dtype=np.float64).reshape(-1)
        belief = np.asarray(belief, dtype=np.float64).reshape(-1)
        stages = guess.shape[0]
        if guess.shape != (stages, 3) or yh.shape != (stages,) or present.shape != (stages,):
            raise ValueError(f"expected guess (S, 3), opponent_y (S,), present (S,), got "
                             f"{guess.shape}, {yh.shape}, {present.shape}")
        if not (np.all(np.isfinite(guess)) and np.all(np.isfinite(yh))):
            raise ValueError("guess, opponent_y: expected finite values, got NaN or infinity")
        grid = value.grid
        windows = []
        for column, name, size in zip((1, 2, 0), ("ego_y", "speed", "ego_x"), self.window,
                                      strict=True):
            axis = grid.axis(name)
            cell = np.searchsorted(axis, guess[:, column], side="right") - 1
            first = np.clip(cell - (size - 2) // 2, 0, axis.size - size)
            windows.append(axis[first[:, None] + np.arange(size)])  # (S, size)
        wy, wv, wx = windows
        nodes = np.stack(np.broadcast_arrays(wy[:, :, None, None], wv[:, None, :, None],
                                             wx[:, None, None, :]), axis=-1)
        nodes = nodes.reshape(stages, self.table_size, 3)  # (p_y, v, p_x)
        physical = np.stack([nodes[..., 2], nodes[..., 0], nodes[..., 1],
                             np.broadcast_to(yh[:, None], nodes.shape[:2])], axis=-1)
        coordinates = value._coordinates(physical, np.broadcast_to(
            belief, physical.shape[:2] + belief.shape))
        tables = grid.interpolate(value.values, coordinates)  # (S, table)
        active = np.all(np.isfinite(tables), axis=1)
        tables = np.where(active[:, None], tables, 0.0)
        l_shift = -1e6 if value.objective == "avoid" else 0.0
        tail = np.stack([yh, (present != 0).astype(float), active.astype(float),
                         np.full(stages, l_shift), np.full(stages, float(offset))], axis=1)
        return np.concatenate([wy, wv, wx, tables, tail], axis=1)


def _hats(axis, x):
    """The hat-function weights of ``x`` (clamped to the axis ends) on the nodes ``axis``:
    multilinear interpolation weights, summing to one."""
    n = axis.numel()
    x = ca.fmin(ca.fmax(x, axis[0]), axis[n - 1])
    out = []
    for i in range(n):
        rise = (x - axis[i - 1]) / (axis[i] - axis[i - 1]) if i > 0 else 1.0
        fall = (axis[i + 1] - x) / (axis[i + 1] - axis[i]) if i < n - 1 else 1.0
        out.append(ca.fmax(0, ca.fmin(rise, fall)))
    return out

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

__all__ = ["grid_interpolant", "grid_value_function", "window_of", "METHODS"]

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

"""Rectilinear grids and multilinear interpolation (NaN outside, never extrapolation).

A ``Grid`` is the tensor product of strictly increasing 1-D axes ``axes[k]`` of lengths
``shape[k]``; values on it are arrays of shape ``grid.shape``. Points are batch-first
``(..., n)`` with ``n = grid.ndim``. ``Grid.points()`` lays the nodes out as ``(*shape, n)``.

Multilinear interpolation at a point p: along every axis k find the cell
``axes[k][i_k] <= p_k <= axes[k][i_k + 1]`` and the fraction ``t_k`` in it; the value is the sum
over the 2^n cell corners c of ``prod_k (t_k if c_k else 1 - t_k) * V[i + c]``. A point outside
the grid along any axis (beyond a 1e-9 relative tolerance) gets NaN. An axis of length one
accepts only its node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Grid", "cell_weights"]

_EDGE_TOL = 1e-9


def cell_weights(axis: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower node index, fraction in the cell and inside-flag of ``x`` on one axis.

    ``index`` is clipped to ``[0, len(axis) - 2]`` so that ``index + 1`` is valid; points on the
    last node get fraction 1. ``inside`` is False for points beyond the ends (tolerance
    ``1e-9 * max(1, span)``) and for NaN.
    """
    axis = np.asarray(axis, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if axis.size == 1:
        tol = _EDGE_TOL * max(1.0, abs(float(axis[0])))
        inside = np.abs(x - axis[0]) <= tol
        return np.zeros(x.shape, np.int64), np.zeros(x.shape), inside
    tol = _EDGE_TOL * max(1.0, float(axis[-1] - axis[0]))
    inside = (x >= axis[0] - tol) & (x <= axis[-1] + tol)
    xc = np.clip(np.where(np.isnan(x), axis[0], x), axis[0], axis[-1])
    index = np.clip(np.searchsorted(axis, xc, side="right") - 1, 0, axis.size - 2)
    frac = (xc - axis[index]) / (axis[index + 1] - axis[index])
    return index, np.clip(frac, 0.0, 1.0), inside


@dataclass(frozen=True)
class Grid:
    """Tensor grid of named, strictly increasing axes."""

    axes: tuple[np.ndarray, ...]
    names: tuple[str, ...]

    def __post_init__(self):
        if len(self.axes) != len(self.names):
            raise ValueError(f"expected one name per axis, got {len(self.axes)} axes and "
                             f"{len(self.names)} names")
        if not self.axes:
            raise ValueError("expected at least one axis")
        axes = []
        for name, axis in zip(self.names, self.axes, strict=True):
            a = np.array(axis, dtype=np.float64).reshape(-1)
            if a.size < 1 or not np.all(np.isfinite(a)):
                raise ValueError(f"axis {name!r}: expected finite nodes, got {a}")
            if a.size > 1 and not np.all(np.diff(a) > 0):
                raise ValueError(f"axis {name!r}: expected strictly increasing nodes")
            a.setflags(write=False)
            axes.append(a)
        object.__setattr__(self, "axes", tuple(axes))
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))

    @classmethod
    def uniform(cls, specs: dict[str, tuple[float, float, int]]) -> Grid:
        """``{name: (first, last, count)}`` -> uniform axes in that order."""
        names = tuple(specs)
        axes = tuple(np.linspace(lo, hi, int(n)) for lo, hi, n in specs.values())
        return cls(axes, names)

    @property
    def ndim(self) -> int:
        return len(self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def axis(self, name: str) -> np.ndarray:
        if name not in self.names:
            raise ValueError(f"unknown axis {name!r}: expected one of {self.names}")
        return self.axes[self.names.index(name)]

    def points(self) -> np.ndarray:
        """All nodes, ``(*shape, ndim)``."""
        return np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=-1)

    def spacing(self, name: str) -> float:
        """The spacing of a uniform axis (ValueError if the axis is not uniform)."""
        a = self.axis(name)
        if a.size < 2:
            raise ValueError(f"axis {name!r}: expected at least two nodes for a spacing")
        d = np.diff(a)
        if np.max(np.abs(d - d[0])) > 1e-9 * max(1.0, abs(d[0])):
            raise ValueError(f"axis {name!r}: expected a uniform axis")
        return float(d[0])

    def same_as(self, other: Grid) -> bool:
        return (self.names == other.names and self.shape == other.shape
                and all(np.array_equal(a, b) for a, b in zip(self.axes, other.axes, strict=True)))

    def interpolate(self, values: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Multilinear interpolation of ``values (*shape)`` at ``points (..., ndim)``; NaN
        outside. Computed in float64."""
        values = np.asarray(values)
        if values.shape != self.shape:
            raise ValueError(f"values: expected shape {self.shape}, got {values.shape}")
        points = np.asarray(points, dtype=np.float64)
        if points.ndim == 0 or points.shape[-1] != self.ndim:
            raise ValueError(f"points: expected shape (..., {self.ndim}), got {points.shape}")
        batch = points.shape[:-1]
        flat = points.reshape(-1, self.ndim)
        index, frac, inside = [], [], np.ones(flat.shape[0], dtype=bool)
        for k, axis in enumerate(self.axes):
            i, t, ok = cell_weights(axis, flat[:, k])
            index.append(i)
            frac.append(t)
            inside &= ok
        strides = np.array([int(np.prod(self.shape[k + 1:])) for k in range(self.ndim)])
        base = sum(index[k] * strides[k] for k in range(self.ndim))
        table = values.reshape(-1)
        out = np.zeros(flat.shape[0])
        active = [k for k in range(self.ndim) if self.shape[k] > 1]
        for corner in range(1 << len(active)):
            weight = np.ones(flat.shape[0])
            offset = 0
            for bit, k in enumerate(active):
                if corner >> bit & 1:
                    weight = weight * frac[k]
                    offset += strides[k]
                else:
                    weight = weight * (1.0 - frac[k])
            out += weight * table[base + offset]
        out[~inside] = np.nan
        return out.reshape(batch)

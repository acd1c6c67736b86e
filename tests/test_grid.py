"""Rectilinear grid and multilinear interpolation against closed forms and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from learned_values.grid.lattice import Grid, cell_weights

GRID = Grid((np.array([0.0, 1.0, 3.0]), np.array([-1.0, 0.0, 0.5, 2.0]), np.array([5.0, 6.0])),
            ("a", "b", "c"))


def multilinear(p):
    """A function that multilinear interpolation must reproduce exactly (affine plus the
    products of distinct coordinates)."""
    a, b, c = p[..., 0], p[..., 1], p[..., 2]
    return 1.5 - 2.0 * a + 0.25 * b + 3.0 * c + 0.5 * a * b - 0.2 * b * c + 0.1 * a * b * c


@given(st.floats(0.0, 3.0), st.floats(-1.0, 2.0), st.floats(5.0, 6.0))
def test_multilinear_functions_are_reproduced_exactly(a, b, c):
    values = multilinear(GRID.points())
    p = np.array([a, b, c])
    assert GRID.interpolate(values, p) == pytest.approx(multilinear(p), abs=1e-9)


def test_interpolation_matches_a_brute_force_corner_sum():
    rng = np.random.default_rng(3)
    values = rng.normal(size=GRID.shape)
    p = np.array([2.2, 0.3, 5.75])
    # by hand: cell a in [1, 3] (t = 0.6), b in [0, 0.5] (t = 0.6), c in [5, 6] (t = 0.75)
    ia, ib, ic = 1, 1, 0
    ta, tb, tc = 0.6, 0.6, 0.75
    want = 0.0
    for ca, cb, cc in itertools.product((0, 1), repeat=3):
        w = (ta if ca else 1 - ta) * (tb if cb else 1 - tb) * (tc if cc else 1 - tc)
        want += w * values[ia + ca, ib + cb, ic + cc]
    assert GRID.interpolate(values, p) == pytest.approx(want, rel=1e-12)


def test_nodes_return_their_values_and_batches_equal_loops():
    rng = np.random.default_rng(4)
    values = rng.normal(size=GRID.shape)
    pts = GRID.points()
    np.testing.assert_allclose(GRID.interpolate(values, pts), values, rtol=0, atol=1e-12)
    queries = rng.uniform([0, -1, 5], [3, 2, 6], size=(7, 3))
    batch = GRID.interpolate(values, queries)
    loop = [GRID.interpolate(values, q) for q in queries]
    np.testing.assert_array_equal(batch, loop)


@pytest.mark.parametrize("point", [(-0.01, 0.0, 5.5), (3.01, 0.0, 5.5), (1.0, 2.5, 5.5),
                                   (1.0, 0.0, 4.0), (np.nan, 0.0, 5.5)])
def test_outside_is_nan_never_extrapolated(point):
    values = np.ones(GRID.shape)
    assert np.isnan(GRID.interpolate(values, np.array(point)))


def test_one_node_axis_accepts_only_its_node():
    g = Grid((np.array([0.0]), np.array([0.0, 1.0])), ("s", "x"))
    values = np.array([[2.0, 4.0]])
    assert g.interpolate(values, np.array([0.0, 0.5])) == pytest.approx(3.0)
    assert np.isnan(g.interpolate(values, np.array([0.1, 0.5])))


def test_cell_weights_last_node_and_tolerance():
    axis = np.array([0.0, 1.0, 2.0])
    i, t, ok = cell_weights(axis, np.array([2.0, 2.0 + 1e-12, 0.0, 1.0]))
    assert i.tolist() == [1, 1, 0, 1] and t.tolist() == [1.0, 1.0, 0.0, 0.0] and ok.all()


@pytest.mark.parametrize("axes, names, match", [
    ((np.array([0.0, 0.0]),), ("a",), "strictly increasing"),
    ((np.array([0.0, np.inf]),), ("a",), "finite"),
    ((np.array([0.0, 1.0]),), ("a", "b"), "one name per axis"),
    ((), (), "at least one axis"),
])
def test_grid_validation(axes, names, match):
    with pytest.raises(ValueError, match=match):
        Grid(axes, names)


def test_interpolate_validation():
    with pytest.raises(ValueError, match="values: expected shape"):
        GRID.interpolate(np.ones((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="points: expected shape"):
        GRID.interpolate(np.ones(GRID.shape), np.zeros(2))
    with pytest.raises(ValueError, match="uniform"):
        GRID.spacing("b")
    assert Grid.uniform({"x": (0.0, 1.0, 5)}).spacing("x") == pytest.approx(0.25)

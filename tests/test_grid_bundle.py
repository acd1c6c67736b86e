"""The bundled exact values: conservative quantisation (never above the solved value, at most
one quantum below), a bundle for the current crossing-5d scenario, and the solve cache falling
back to it."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import games
from learned_values.grid.bundle import (
    QUANTUM,
    bundled_path,
    decode,
    encode,
    load_bundle,
    read_bundle_metadata,
    write_bundle,
)
from learned_values.grid.crossing import ALL_VARIANTS

SC = games.scenario("crossing-5d")
values32 = arrays(np.float32, st.tuples(st.integers(1, 4), st.integers(1, 9)),
                  elements=st.floats(-5, 5, width=32))


@settings(max_examples=200, deadline=None)
@given(values32, st.sampled_from([1e-3, 1e-2, 0.37]))
def test_stored_values_never_exceed_the_solved_ones_and_lose_at_most_a_quantum(v, q):
    codes, lo = encode(v, q)
    stored = decode(codes, lo, q)
    assert stored.dtype == np.float32 and stored.shape == v.shape
    assert np.all(stored <= v)
    ulp = np.spacing(np.abs(v).max() + abs(lo) + 1.0)
    assert np.all(v.astype(np.float64) - stored < q + 4 * ulp)


def test_non_finite_values_are_refused():
    with pytest.raises(ValueError, match="finite"):
        encode(np.array([0.0, np.nan], dtype=np.float32))


def test_the_package_bundles_every_variant_of_the_current_scenario():
    """A bundle for this scenario's fingerprint and the default grid: a parameter change without
    re-bundling (``dgshield solve-grid --bundle``) fails here."""
    path = bundled_path(SC)
    assert path.exists(), f"no bundled values at {path}: run dgshield solve-grid --bundle"
    assert path.stat().st_size < 25e6
    meta = read_bundle_metadata(path)
    assert set(ALL_VARIANTS) <= set(meta["variants"]) and meta["quantum"] == QUANTUM
    for rec in meta["variants"].values():
        assert rec["max_excess"] <= 0.0 and rec["max_error"] <= QUANTUM * (1 + 1e-3)
        assert rec["report"]["status"] == "converged"


def test_a_bundle_round_trip_and_its_checks(tmp_path):
    small = load_bundle(bundled_path(SC), SC, variants=("pedestrian",))
    meta = write_bundle(tmp_path / "b.safetensors", small, settings={"tolerance": 1e-4})
    again = load_bundle(tmp_path / "b.safetensors", SC)
    a, b = small["pedestrian"].values, again["pedestrian"].values
    assert np.all(b <= a) and np.all(a.astype(np.float64) - b <= QUANTUM * (1 + 1e-3))
    assert meta["variants"]["pedestrian"]["max_excess"] <= 0.0
    assert again["pedestrian"].grid.shape == small["pedestrian"].grid.shape
    other = games.scenario("crossing-5d", sigma=0.9)
    with pytest.raises(ValueError, match="different model parameters"):
        load_bundle(tmp_path / "b.safetensors", other)
    (tmp_path / "bad.safetensors").write_bytes(b"not a bundle")
    with pytest.raises(ValueError, match="grid bundle"):
        load_bundle(tmp_path / "bad.safetensors", SC)


def test_without_a_cache_the_values_come_from_the_bundle(tmp_path, monkeypatch):
    from learned_values.grid.solve import load_or_solve, solution_file

    monkeypatch.setenv("DGSHIELD_CACHE", str(tmp_path))
    assert solution_file(SC) == bundled_path(SC)
    values = load_or_solve(SC, solve_if_missing=False)
    assert set(ALL_VARIANTS) <= set(values)
    assert not any(tmp_path.rglob("*.npz"))  # nothing was solved

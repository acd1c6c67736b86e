"""dgshield.threads: evaluations run BLAS with one thread (or DGSHIELD_BLAS_THREADS)."""

import pytest
from threadpoolctl import threadpool_info

from dgshield.threads import blas_limit


def _blas_threads():
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]


def test_the_limit_applies_inside_and_is_restored_after(monkeypatch):
    before = _blas_threads()
    if not before:
        pytest.skip("no BLAS thread pool found")
    monkeypatch.delenv("DGSHIELD_BLAS_THREADS", raising=False)
    with blas_limit():
        assert set(_blas_threads()) == {1}
    assert _blas_threads() == before


def test_zero_leaves_blas_alone_and_a_bad_value_is_refused(monkeypatch):
    before = _blas_threads()
    monkeypatch.setenv("DGSHIELD_BLAS_THREADS", "0")
    with blas_limit():
        assert _blas_threads() == before
    monkeypatch.setenv("DGSHIELD_BLAS_THREADS", "many")
    with pytest.raises(ValueError, match="whole number"):
        blas_limit()

"""One BLAS thread for the library's small matrix products.

The networks, value queries and rollouts of the shield multiply small matrices (at most a few
hundred rows by 256 units). Multi-threaded OpenBLAS gains nothing at these sizes and loses a lot
when another process holds a core: its worker threads spin and wait for a descheduled sibling
(docs/benchmarks.md, "One BLAS thread for evaluations", has the measurement). The CLI therefore
limits BLAS to one thread for the whole process, and ``dgshield.compare`` does so for the
duration of an evaluation (``threadpoolctl``);
``DGSHIELD_BLAS_THREADS=N`` chooses another limit (``0``: leave BLAS alone).
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["blas_limit", "limit_blas_threads"]


def _limit() -> int | None:
    raw = os.environ.get("DGSHIELD_BLAS_THREADS", "1")
    try:
        n = int(raw)
    except ValueError as exc:
        raise ValueError(f"DGSHIELD_BLAS_THREADS: expected a whole number, got {raw!r}") from exc
    return None if n <= 0 else n


def limit_blas_threads() -> None:
    """Limit BLAS to ``DGSHIELD_BLAS_THREADS`` (default 1) threads for the rest of the process."""
    n = _limit()
    if n is not None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=n, user_api="blas")


def blas_limit():
    """A context manager with BLAS limited as ``limit_blas_threads`` does, restored after."""
    n = _limit()
    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n, user_api="blas")

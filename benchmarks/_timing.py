"""Timing helpers shared by the benchmark suites."""

from __future__ import annotations

import os
import platform
import time

import numpy as np

__all__ = ["latency", "environment"]


def latency(fn, *, repeat: int, warmup: int = 20) -> dict:
    """p50 / p99 / mean of single calls of ``fn()`` in microseconds (perf_counter_ns)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    samples *= 1e-3
    return {"p50": float(np.percentile(samples, 50)), "p99": float(np.percentile(samples, 99)),
            "mean": float(samples.mean()), "repeat": int(repeat)}


def environment() -> dict:
    """Machine facts recorded with every suite (load average: the machine may be shared)."""
    return {"python": platform.python_version(), "numpy": np.__version__,
            "cpus": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2)}

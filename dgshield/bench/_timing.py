"""Timing helpers shared by the benchmark suites."""

from __future__ import annotations

import gc
import os
import platform
import time

import numpy as np

__all__ = ["latency", "environment", "cpu_times", "steal_fraction"]

PROC_STAT = "/proc/stat"


def cpu_times(path: str = PROC_STAT) -> tuple[int, int] | None:
    """(total, steal) CPU time of the whole machine in clock ticks from the first line of
    ``/proc/stat`` (``cpu user nice system idle iowait irq softirq steal ...``), or None where
    the file does not exist (not Linux). Steal is time the hypervisor gave this VM's virtual
    CPUs to someone else: a latency tail that no code change can remove."""
    try:
        with open(path) as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return None
    ticks = [int(x) for x in fields[1:]]
    # guest and guest_nice (fields 9, 10) are already counted in user and nice
    return sum(ticks[:8]), ticks[7]


def steal_fraction(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Share of the machine's CPU time stolen between two ``cpu_times`` readings (None if
    either is missing or no tick passed)."""
    if before is None or after is None or after[0] <= before[0]:
        return None
    return (after[1] - before[1]) / (after[0] - before[0])


def latency(fn, *, repeat: int, warmup: int = 20) -> dict:
    """p50 / p99 / mean of single calls of ``fn()`` in microseconds (perf_counter_ns), with the
    facts that explain a tail: ``steal_fraction`` of the machine's CPU time during the loop and
    ``gc_collections`` (collections of any generation that ran inside the loop)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat)
    gc_before = sum(s["collections"] for s in gc.get_stats())
    cpu_before = cpu_times()
    for i in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples[i] = time.perf_counter_ns() - t0
    stolen = steal_fraction(cpu_before, cpu_times())
    gc_count = sum(s["collections"] for s in gc.get_stats()) - gc_before
    samples *= 1e-3
    return {"p50": float(np.percentile(samples, 50)), "p99": float(np.percentile(samples, 99)),
            "mean": float(samples.mean()), "repeat": int(repeat), "steal_fraction": stolen,
            "gc_collections": int(gc_count)}


def usable_cpus() -> int:
    """How many CPUs this process may run on (its affinity where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def environment() -> dict:
    """Machine facts recorded with every suite (load average: the machine may be shared; the
    CPUs this process may run on: ``dgshield bench --cpu`` pins it)."""
    return {"python": platform.python_version(), "numpy": np.__version__,
            "cpus": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2),
            "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else None}

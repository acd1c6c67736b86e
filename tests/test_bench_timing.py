"""The benchmark timing helpers: /proc/stat parsing and steal share by hand, the latency
record's fields, and ``dgshield bench --cpu`` refusing a CPU the process may not use."""

from __future__ import annotations

import argparse
import os

import numpy as np
import pytest

from dgshield.bench._timing import cpu_times, latency, steal_fraction
from dgshield.commands import bench


def test_cpu_times_reads_total_and_steal_from_a_proc_stat_line(tmp_path):
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 5 20 800 10 1 4 60 30 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    assert cpu_times(str(stat)) == (100 + 5 + 20 + 800 + 10 + 1 + 4 + 60, 60)


def test_cpu_times_is_none_without_the_file_or_with_a_foreign_format(tmp_path):
    assert cpu_times(str(tmp_path / "missing")) is None
    bad = tmp_path / "bad"
    bad.write_text("intr 1 2 3\n")
    assert cpu_times(str(bad)) is None


def test_steal_fraction_by_hand():
    assert steal_fraction((1000, 10), (1400, 110)) == pytest.approx(0.25)
    assert steal_fraction(None, (1, 1)) is None
    assert steal_fraction((5, 1), (5, 1)) is None  # no tick passed


def test_latency_record_has_ordered_percentiles_and_tail_facts():
    calls = []
    res = latency(lambda: calls.append(1), repeat=200, warmup=5)
    assert len(calls) == 205
    assert 0 <= res["p50"] <= res["p99"]
    assert res["repeat"] == 200 and res["gc_collections"] >= 0
    assert res["steal_fraction"] is None or 0.0 <= res["steal_fraction"] <= 1.0


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="Linux affinity API")
def test_bench_cpu_rejects_a_cpu_outside_the_affinity_set():
    bad = max(os.sched_getaffinity(0)) + 1000
    args = argparse.Namespace(suite="sim", json=None, quick=True, cpu=bad)
    with pytest.raises(ValueError, match="expected one of the CPUs"):
        bench.run(args)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux affinity API")
def test_pin_cpu_restricts_the_calling_thread_only():
    import threading

    target = min(os.sched_getaffinity(0))
    seen = {}

    def pinned():
        bench.pin_cpu(target)
        seen["inside"] = os.sched_getaffinity(0)

    before = os.sched_getaffinity(0)
    thread = threading.Thread(target=pinned)
    thread.start()
    thread.join()
    assert seen["inside"] == {target}
    assert os.sched_getaffinity(0) == before  # the test's own thread is untouched


def test_adamw_row_times_the_configured_kernel_against_foreach():
    """The trainer bench's ``adamw-actor-step`` row: both kernels timed in the same run, and the
    row names which kernel each number is (no timing assertion: the ratio is for the reader)."""
    from dgshield.bench.trainer import adamw_row
    from learned_values.isaacs.config import SACConfig

    row = adamw_row(5, SACConfig())
    assert row["kernel"] == "fused" and row["baseline_kernel"] == "foreach"
    assert row["p50"] > 0 and row["baseline"] > 0
    assert row["ratio_to_baseline"] == pytest.approx(row["p50"] / row["baseline"], rel=1e-12)


def test_subnormal_row_times_flushed_against_unflushed_and_leaves_flushing_off():
    """The ``adamw-subnormal-state`` row times the flushed and the unflushed step in the same run
    and hands the thread back without flushing (the process default)."""
    from dgshield.bench.trainer import subnormal_row
    from learned_values.isaacs.config import SACConfig
    from learned_values.isaacs.trainer import flush_denormal_enabled

    row = subnormal_row(5, SACConfig())
    assert row["p50"] > 0 and row["baseline"] > 0 and row["kernel"] == "fused"
    assert row["ratio_to_baseline"] == pytest.approx(row["p50"] / row["baseline"], rel=1e-12)
    assert not flush_denormal_enabled()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux affinity API")
def test_two_threads_row_is_skipped_on_one_cpu_and_leaves_one_thread():
    """``sac-update-2-threads`` has no number when the process may use one CPU only (two threads
    would share it); where two CPUs are usable it times both thread counts and hands back one."""
    import threading

    import torch

    from dgshield.bench.trainer import two_threads_row

    calls = []
    seen = {}

    def pinned():
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        seen["row"] = two_threads_row(lambda: calls.append(1), 3)

    thread = threading.Thread(target=pinned)
    thread.start()
    thread.join()
    assert "skipped" in seen["row"] and "p50" not in seen["row"] and not calls
    if len(os.sched_getaffinity(0)) >= 2:
        before = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            row = two_threads_row(lambda: calls.append(torch.get_num_threads()), 3)
            assert torch.get_num_threads() == 1
        finally:
            torch.set_num_threads(before)
        assert "skipped" not in row and row["p50"] > 0 and row["baseline"] > 0
        assert set(calls) == {1, 2}


def test_where_the_time_goes_splits_wall_time_into_cpu_and_waiting():
    """Hand-made calls: 99 that compute 1 ms and one that computes 1 ms but waits 9 ms."""
    from dgshield.bench.planners import where_the_time_goes

    clock = np.array([(1e-3, 1e-3)] * 99 + [(10e-3, 1e-3)])
    out = where_the_time_goes(clock)
    assert out["cpu_p50"] == pytest.approx(1.0) and out["cpu_p99"] == pytest.approx(1.0)
    assert out["off_cpu_share"] == pytest.approx(9.0 / 109.0)
    assert out["slowest_1pct_wall_mean"] == pytest.approx(10.0)
    assert out["slowest_1pct_off_cpu_mean"] == pytest.approx(9.0)
    # a CPU clock a hair above the wall clock (different clocks) never gives negative waiting
    assert where_the_time_goes(np.array([(1e-3, 1.001e-3)]))["off_cpu_share"] == 0.0

"""Benchmark suites run by ``dgshield bench SUITE``; see docs/benchmarks.md."""

"""Benchmark suites run by ``dgshield bench SUITE``; see ``benchmarks/README.md``."""

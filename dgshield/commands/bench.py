"""``dgshield bench SUITE``: run a benchmark suite of ``dgshield.bench`` and print JSON rows.

Each suite is a module ``dgshield.bench.<suite>`` with ``run(quick: bool) -> list[dict]``. A row has
``name``, ``unit`` and either ``p50``/``p99`` (latencies) or ``value``, plus ``baseline`` and
``ratio_to_baseline`` where a same-run baseline exists and ``failures`` where solves can fail.
Suites state targets with ``dgshield.bench._targets.target(text, (field, op, bound), ...)``;
the command judges every row (``passed``: True, False or None for reported-only rows), prints a
summary on stderr and, with ``--check``, exits 1 when a row missed its target.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import sys
from pathlib import Path

from ..bench._targets import judge_rows, summary

NAME = "bench"
HELP = "run a benchmark suite and print its rows as JSON (--check: fail on a missed target)"
DESCRIPTION = """Run a benchmark suite and print its rows as JSON on stdout.

A row has name, unit and either p50/p99 (latencies) or value, plus baseline and
ratio_to_baseline where a baseline is measured in the same run, and failures where solves can
fail. Every row also carries its target: target (the text), checks (field, operator, bound) and
passed (true, false, or null for a row that is only reported). A summary of the targets goes to
stderr; with --check the command exits with status 1 when any row missed its target."""


def suites() -> list[str]:
    from .. import bench

    return sorted(m.name for m in pkgutil.iter_modules(bench.__path__)
                  if not m.name.startswith("_"))


def add_arguments(parser) -> None:
    parser.add_argument("suite", help="suite name: " + ", ".join(suites()))
    parser.add_argument("--json", metavar="PATH",
                        help="write the rows to this file (default: not written)")
    parser.add_argument("--quick", action="store_true",
                        help="fewer repetitions, a smoke test")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when any row misses its target (every row "
                             "carries target, checks and passed: true, false, or null for a row "
                             "that is only reported)")
    parser.add_argument("--cpu", type=int, metavar="K",
                        help="pin the timing thread (and threads it starts later) to CPU K "
                             "first, as a real-time control loop would (Linux only); the rows "
                             "record the affinity (default: not pinned)")


def pin_cpu(cpu: int) -> None:
    """Restrict the calling thread, which runs the timed loops, and the threads it starts later
    to CPU ``cpu`` (threads that already exist, such as a BLAS pool, keep their affinity)."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("--cpu needs os.sched_setaffinity (Linux)")
    allowed = sorted(os.sched_getaffinity(0))
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu}: expected one of the CPUs this process may use, {allowed}")
    os.sched_setaffinity(0, {cpu})


def load_suite(name: str):
    """The module of the bench suite ``name`` (``dgshield.bench.NAME``)."""
    return importlib.import_module(f"dgshield.bench.{name}")


def run(args) -> int:
    if args.suite not in suites():
        raise ValueError(f"unknown suite {args.suite!r}: expected one of {suites()}")
    if args.cpu is not None:
        pin_cpu(args.cpu)
    module = load_suite(args.suite)
    rows = judge_rows(module.run(quick=args.quick))
    text = json.dumps(rows, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return check_exit(rows, args.check)


def check_exit(rows: list[dict], check: bool) -> int:
    """Print the targets' summary on stderr (stdout keeps the JSON); the exit status: 1 when
    ``check`` and a row missed its target, else 0."""
    text, ok = summary(rows)
    print(text, file=sys.stderr)
    return 1 if check and not ok else 0

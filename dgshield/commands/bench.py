"""``dgshield bench SUITE``: run a benchmark suite of ``dgshield.bench`` and print JSON rows.

Each suite is a module ``dgshield.bench.<suite>`` with ``run(quick: bool) -> list[dict]``. A row has
``name``, ``unit`` and either ``p50``/``p99`` (latencies) or ``value``, plus ``baseline`` and
``ratio_to_baseline`` where a same-run baseline exists and ``failures`` where solves can fail.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
from pathlib import Path

NAME = "bench"
HELP = "run a benchmark suite (dgshield/bench/<suite>.py) and print machine-readable rows"
DESCRIPTION = __doc__


def suites() -> list[str]:
    from .. import bench

    return sorted(m.name for m in pkgutil.iter_modules(bench.__path__)
                  if not m.name.startswith("_"))


def add_arguments(parser) -> None:
    parser.add_argument("suite", help="suite name: " + ", ".join(suites()))
    parser.add_argument("--json", metavar="PATH", help="write the rows to this file")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke test)")
    parser.add_argument("--cpu", type=int, metavar="K",
                        help="pin the timing thread (and threads it starts later) to CPU K "
                             "first, as a real-time control loop would (Linux only); the rows "
                             "record the affinity")


def pin_cpu(cpu: int) -> None:
    """Restrict the calling thread, which runs the timed loops, and the threads it starts later
    to CPU ``cpu`` (threads that already exist, such as a BLAS pool, keep their affinity)."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("--cpu needs os.sched_setaffinity (Linux)")
    allowed = sorted(os.sched_getaffinity(0))
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu}: expected one of the CPUs this process may use, {allowed}")
    os.sched_setaffinity(0, {cpu})


def run(args) -> int:
    if args.suite not in suites():
        raise ValueError(f"unknown suite {args.suite!r}: expected one of {suites()}")
    if args.cpu is not None:
        pin_cpu(args.cpu)
    module = importlib.import_module(f"dgshield.bench.{args.suite}")
    rows = module.run(quick=args.quick)
    text = json.dumps(rows, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0

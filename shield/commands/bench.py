"""``dgshield bench SUITE``: run a benchmark suite of ``benchmarks/`` and print JSON rows.

Each suite is a module ``benchmarks.<suite>`` with ``run(quick: bool) -> list[dict]``. A row has
``name``, ``unit`` and either ``p50``/``p99`` (latencies) or ``value``, plus ``baseline`` and
``ratio_to_baseline`` where a same-run baseline exists and ``failures`` where solves can fail.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
from pathlib import Path

NAME = "bench"
HELP = "run a benchmark suite (benchmarks/<suite>.py) and print machine-readable rows"
DESCRIPTION = __doc__


def suites() -> list[str]:
    import benchmarks

    return sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__)
                  if not m.name.startswith("_"))


def add_arguments(parser) -> None:
    parser.add_argument("suite", help="suite name: " + ", ".join(suites()))
    parser.add_argument("--json", metavar="PATH", help="write the rows to this file")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke test)")


def run(args) -> int:
    if args.suite not in suites():
        raise ValueError(f"unknown suite {args.suite!r}: expected one of {suites()}")
    module = importlib.import_module(f"benchmarks.{args.suite}")
    rows = module.run(quick=args.quick)
    text = json.dumps(rows, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    return 0

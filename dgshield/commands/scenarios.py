"""``dgshield scenarios``: list the scenarios."""

from __future__ import annotations

import json

from games import describe_scenarios

NAME = "scenarios"
HELP = "list the scenarios with a one-line description each"


def add_arguments(parser) -> None:
    parser.add_argument("--json", metavar="PATH",
                        help="also write the list as JSON (default: not written)")


def run(args) -> int:
    items = describe_scenarios()
    width = max(len(n) for n, _ in items)
    for name, text in items:
        print(f"{name:<{width}}  {text}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{"name": n, "description": d} for n, d in items], fh, indent=2)
    return 0

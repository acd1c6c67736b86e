"""The ``dgshield`` command line. Each subcommand lives in its own module of
``shield.commands`` (``NAME``, ``HELP``, ``add_arguments(parser)``, ``run(args) -> int``)."""

from __future__ import annotations

import argparse
import sys

from .commands import COMMANDS

DESCRIPTION = """Learning-aware robot safety: the Deception Game as a least-restrictive
safety shield.

Subcommands (each has --help):
"""


def build_parser() -> argparse.ArgumentParser:
    lines = [f"  {mod.NAME:<12} {mod.HELP}" for mod in COMMANDS]
    parser = argparse.ArgumentParser(
        prog="dgshield", description=DESCRIPTION + "\n".join(lines),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION",
                                                                         mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except (ValueError, TypeError) as exc:  # bad input: a clear message, not a traceback
        print(f"dgshield {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

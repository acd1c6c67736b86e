"""The ``dgshield`` command line. Each subcommand lives in its own module of
``dgshield.commands`` (``NAME``, ``HELP``, ``add_arguments(parser)``, ``run(args) -> int``).

``--plugin MODULE`` (repeatable, before the subcommand) loads a user's plug-in module (a module
with ``register()``, see ``dgshield.registry``) so that its egos, opponents, value sources or
scenarios run through every subcommand; plug-ins installed as entry points of the group
``dgshield.plugins`` load without it."""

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
    parser.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                        help="import MODULE and call its register() before the subcommand "
                             "(repeatable; entry points of the group dgshield.plugins load "
                             "without it)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION",
                                                                         mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _plugins_in(argv: list[str]) -> list[str]:
    """The ``--plugin`` values before the subcommand (they must load before the subcommands'
    parsers list the registered names)."""
    found, rest = [], list(argv)
    while rest and rest[0].startswith("--plugin"):
        head = rest.pop(0)
        if head.startswith("--plugin="):
            found.append(head.split("=", 1)[1])
        elif rest:
            found.append(rest.pop(0))
    return found


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        from . import registry
        from .threads import limit_blas_threads

        limit_blas_threads()
        for name in _plugins_in(argv):
            registry.load_plugin(name)
    except ValueError as exc:
        print(f"dgshield: error: {exc}", file=sys.stderr)
        return 2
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

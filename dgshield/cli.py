"""The ``dgshield`` command line. Each subcommand lives in its own module of
``dgshield.commands`` (``NAME``, ``HELP``, ``add_arguments(parser)``, ``run(args) -> int``).

``--plugin MODULE`` (repeatable, before the subcommand) loads a user's plug-in module (a module
with ``register()``, see ``dgshield.registry``) so that its egos, opponents, value sources or
scenarios run through every subcommand; plug-ins installed as entry points of the group
``dgshield.plugins`` load without it.

The commands print their tables and results on stdout; the library's log records (INFO and up,
e.g. a first build of native code) and the progress output go to stderr.
"""

from __future__ import annotations

import argparse
import copy
import logging
import re
import sys

from .commands import COMMANDS

DESCRIPTION = """Learning-aware robot safety: the Deception Game as a least-restrictive
safety shield.

Subcommands (each has --help):
"""


LIBRARY_PACKAGES = ("games", "planners", "learned_values", "shield", "dgshield")


def library_version() -> str:
    """The installed version of the package (its metadata), or "unknown" outside an install."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("deception-shield")
    except PackageNotFoundError:
        return "unknown"


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of the record (not at set-up)."""

    def __init__(self):
        super().__init__(sys.stderr)
        self.setFormatter(logging.Formatter("%(name)s: %(message)s"))

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def configure_logging(level: int = logging.INFO) -> None:
    """Show the library's log records of ``level`` and up on stderr (once per process)."""
    for name in LIBRARY_PACKAGES:
        logger = logging.getLogger(name)
        if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
            logger.addHandler(_StderrHandler())
        if logger.level == logging.NOTSET:
            logger.setLevel(level)


_SWITCHES = (argparse._StoreTrueAction, argparse._StoreFalseAction, argparse._StoreConstAction,
             argparse._CountAction)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the descriptions' line breaks and states every option's default: a help text that
    does not mention its default gets "(default: X)", "(default: off)" for a switch, "(default:
    none)" for an option that is unset unless given, "(required)" for a required option."""

    @staticmethod
    def _default_text(action) -> str:
        if action.required:
            return "(required)"
        if isinstance(action, _SWITCHES):
            return "(default: off)" if not action.default else "(default: on)"
        if action.default is None or action.default == []:
            return "(default: none)"
        return "(default: %(default)s)"

    def _states_default(self, action) -> bool:
        text = (action.help or "").lower()
        return (not action.option_strings or action.default is argparse.SUPPRESS
                or "default" in text or (action.required and "required" in text))

    def _get_help_string(self, action):
        text = action.help or ""
        if self._states_default(action):
            return text
        return f"{text} {self._default_text(action)}"

    def _format_action(self, action):
        if action.help is None and not self._states_default(action):
            action = copy.copy(action)  # no help text: say the default at least
            action.help = self._default_text(action).strip("()")
        return super()._format_action(action)


def plain_text(text: str) -> str:
    """``text`` without reST/Markdown markup, for --help: literals and emphasis lose their
    backticks and stars, bullets become dashes, heading underlines go."""
    text = re.sub(r":[a-z]+:`([^`]*)`", r"\1", text)
    text = re.sub(r"``([^`]*)``", r"\1", text)
    text = re.sub(r"`([^`]*)`", r"\1", text)
    text = re.sub(r"\*\*([^*\n]+)\*\*", r"\1", text)
    text = re.sub(r"(?<![\w*])\*(\S[^*\n]*?)\*(?![\w*])", r"\1", text)
    text = re.sub(r"(?m)^(\s*)\* ", r"\1- ", text)
    text = re.sub(r"(?m)^\s*(-{3,}|={3,}|~{3,})\s*$\n?", "", text)
    return text


def build_parser() -> argparse.ArgumentParser:
    lines = [f"  {mod.NAME:<16} {plain_text(mod.HELP)}" for mod in COMMANDS]
    parser = argparse.ArgumentParser(
        prog="dgshield", description=DESCRIPTION + "\n".join(lines),
        formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {library_version()}",
                        help="print the library's version and exit")
    parser.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                        help="import MODULE and call its register() before the subcommand "
                             "(repeatable; entry points of the group dgshield.plugins load "
                             "without it)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        description = plain_text(getattr(mod, "DESCRIPTION", mod.HELP))
        p = sub.add_parser(mod.NAME, help=plain_text(mod.HELP), description=description,
                           formatter_class=HelpFormatter)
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
    configure_logging()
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
    from .ray_runner import RayNotInstalledError

    try:
        return int(args._run(args) or 0)
    except (ValueError, TypeError, RayNotInstalledError) as exc:  # a clear message, no traceback
        print(f"dgshield {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: the command printed what finished
        print(f"dgshield {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""Subcommands of ``dgshield``; add a module here to add a subcommand."""

from . import bench, compare, demo, scenarios

COMMANDS = (scenarios, compare, demo, bench)

"""The application around the shield: named egos, opponents and value sources, the experiment
harness, the Gymnasium environments, the figures, the benchmark suites and the ``dgshield`` CLI.

* Names: ``make_ego``, ``make_opponent``, ``make_value_source``, ``make_shield`` (the calibrated
  shield of a value source, around any controller) and the ``register_*`` functions
  (``dgshield.registry``; plug-ins: ``load_plugin``, entry points ``dgshield.plugins``).
* Evaluation: ``compare`` / ``format_table`` / ``summarize`` (``dgshield.evaluation``).
* Environments ``dgshield/Crossing18D-v0`` and ``dgshield/Crossing5D-v0`` (``dgshield.envs``).
* Figures ``dgshield.plots``, benchmark suites ``dgshield.bench``, the CLI ``dgshield.cli``.

It sits on top of ``shield``, ``planners``, ``learned_values`` and ``games``; nothing of the library
imports it.
"""

from .envs import ENV_IDS, CrossingEnv, CrossingVectorEnv
from .evaluation import ComparisonRow, compare, format_table, summarize
from .registry import (
    ValueSource,
    describe,
    ego_names,
    load_plugin,
    make_ego,
    make_opponent,
    make_shield,
    make_value_source,
    opponent_names,
    plugins,
    register_ego,
    register_for_scenarios,
    register_opponent,
    register_value_source,
    value_source_names,
)

__all__ = [
    "ComparisonRow", "compare", "format_table", "summarize", "describe", "ego_names",
    "make_ego", "make_opponent", "make_shield", "opponent_names", "register_ego",
    "register_opponent", "register_for_scenarios", "load_plugin", "plugins",
    "ValueSource", "make_value_source", "register_value_source", "value_source_names",
    "ENV_IDS", "CrossingEnv", "CrossingVectorEnv",
]

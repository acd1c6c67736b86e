"""The least-restrictive shield and its tooling: evaluation harness, registry, CLI.

(The monitors, switch / QP blend and wrappers come with the shield issue.)
"""

from .envs import ENV_IDS, CrossingEnv, CrossingVectorEnv
from .evaluation import ComparisonRow, compare, format_table, summarize
from .registry import (
    describe,
    ego_names,
    make_ego,
    make_opponent,
    opponent_names,
    register_ego,
    register_opponent,
)

__all__ = [
    "ComparisonRow", "compare", "format_table", "summarize", "describe", "ego_names",
    "make_ego", "make_opponent", "opponent_names", "register_ego", "register_opponent",
    "ENV_IDS", "CrossingEnv", "CrossingVectorEnv",
]

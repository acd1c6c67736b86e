"""The least-restrictive shield and its tooling.

* ``Shield`` / ``ShieldConfig`` / ``ShieldDecision`` / ``Reason`` (``shield.core``): certify,
  blend or switch, with a reason for every decision; monitors in ``shield.monitors``, the blend QP
  in ``shield.qp``, the protocols a value function and policies implement in ``shield.protocols``.
* Drop-in use: ``ShieldedPolicy`` / ``shielded`` (``shield.wrappers``), ``ShieldWrapper``
  (Gymnasium, ``shield.gym_wrapper``), the environments ``dgshield/Crossing18D-v0`` and
  ``dgshield/Crossing5D-v0`` (``shield.envs``).
* Evaluation: ``compare`` / ``format_table`` (``shield.evaluation``), names in
  ``shield.registry``, the ``dgshield`` CLI (``shield.cli``), figures (``shield.plots``).
"""

from .core import Reason, Shield, ShieldConfig, ShieldDecision
from .envs import ENV_IDS, CrossingEnv, CrossingVectorEnv
from .evaluation import ComparisonRow, compare, format_table, summarize
from .gym_wrapper import ShieldWrapper
from .registry import (
    ValueSource,
    describe,
    ego_names,
    make_ego,
    make_opponent,
    make_shield,
    make_value_source,
    opponent_names,
    register_ego,
    register_opponent,
    register_value_source,
    value_source_names,
)
from .wrappers import ShieldedPolicy, shielded

__all__ = [
    "Reason", "Shield", "ShieldConfig", "ShieldDecision", "ShieldWrapper", "ShieldedPolicy",
    "shielded", "ComparisonRow", "compare", "format_table", "summarize", "describe", "ego_names",
    "make_ego", "make_opponent", "make_shield", "opponent_names", "register_ego",
    "register_opponent",
    "ValueSource", "make_value_source", "register_value_source", "value_source_names",
    "ENV_IDS", "CrossingEnv", "CrossingVectorEnv",
]

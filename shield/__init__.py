"""The least-restrictive shield: the filter and what a user needs to use it.

* ``Shield`` / ``ShieldConfig`` / ``ShieldDecision`` / ``Reason`` (``shield.core``): certify,
  blend or switch, with a reason for every decision; monitors in ``shield.monitors``, the blend QP
  in ``shield.qp``, the imagined adversary sets in ``shield.adversaries``, the protocols a value
  function and policies implement in ``shield.protocols``.
* Drop-in use: ``ShieldedPolicy`` / ``shielded`` (``shield.wrappers``), ``ShieldWrapper`` and
  ``ShieldVectorWrapper`` (Gymnasium, ``shield.gym_wrapper``; imported on first use).
* The compiled one-state path (``shield.fast``, ``shield.fast_networks``; numba) is imported only
  when a value function offers it.

This package imports only ``games`` (and numpy, scipy, osqp, qpsolvers): no torch, numba, casadi
or matplotlib. The named value sources, the CLI, the experiment harness and the environments are
the application package ``dgshield`` (``dgshield.make_shield("deception-game", scenario)``).
"""

from .core import Reason, Shield, ShieldConfig, ShieldDecision
from .wrappers import ShieldedPolicy, shielded

__all__ = ["Reason", "Shield", "ShieldConfig", "ShieldDecision", "ShieldedPolicy", "shielded",
           "ShieldWrapper", "ShieldVectorWrapper"]


def __getattr__(name: str):
    if name in ("ShieldWrapper", "ShieldVectorWrapper"):  # gymnasium only when asked for
        from . import gym_wrapper

        return getattr(gym_wrapper, name)
    raise AttributeError(f"module 'shield' has no attribute {name!r}")

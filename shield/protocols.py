"""What the shield needs from value functions and policies (structural protocols).

Sign convention: values are >= 0 when safe (inside the reach-avoid set). All methods are batched:
``z`` is a ``games.JointState`` with batch shape ``(N,)``, controls are ``(N, m)``.

* ``ValueFunction.value(z) -> (N,)``: V(z).
* ``ValueFunction.q_value(z, u_e) -> (N,)``: the one-step game value of applying ``u_e`` now and
  playing the fallback game afterwards, worst case against the imagined adversary (for an exact
  grid solution: the minimum over the inferred bound of V(F(z, u_e, u_o)), capped by g).
* ``DifferentiableValue.q_value_and_gradient(z, u_e) -> ((N,), (N, m_e))``: Q and dQ/du_e (the
  shield falls back to central finite differences of ``q_value`` when a value function lacks it).
* ``FallbackPolicy.control(z) -> (N, m_e)``: the safety (Deception Game) policy.
* ``Adversary.action(z, u_e) -> (N, m_o)``: the imagined opponent answering ``u_e``.

The exact grid solution (``learned_values``) and the learned networks implement these; so can a
user's own value function.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from games.joint import JointState

__all__ = ["ValueFunction", "DifferentiableValue", "FallbackPolicy", "Adversary"]


@runtime_checkable
class ValueFunction(Protocol):
    def value(self, z: JointState) -> np.ndarray: ...

    def q_value(self, z: JointState, ego_control: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class DifferentiableValue(ValueFunction, Protocol):
    def q_value_and_gradient(self, z: JointState,
                             ego_control: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class FallbackPolicy(Protocol):
    def control(self, z: JointState) -> np.ndarray: ...


@runtime_checkable
class Adversary(Protocol):
    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray: ...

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
* ``NetworkGame.network_description()``: optional, for the compiled batch-1 path
  (``shield.fast_networks``): a value function that is also the fallback and the imagined
  adversary, given by three ReLU networks (opponent actor, twin critic, ego actor), describes them
  as plain arrays (see ``NetworkGame``); the shield packs and runs them compiled.

The exact grid solution (``learned_values``) and the learned networks implement these; so can a
user's own value function.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from games.joint import JointState

__all__ = ["ValueFunction", "DifferentiableValue", "FallbackPolicy", "Adversary", "NetworkGame"]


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


@runtime_checkable
class NetworkGame(Protocol):
    """A value function, fallback and adversary given by ReLU networks.

    ``network_description()`` returns an object with: ``opponent_layers``, ``ego_layers`` (lists
    of ``(W (in, out), b (out,))`` float32 layers of the actors' mean heads, input normalisation
    folded into the first layer; the action is ``mid + half_range * tanh(output)`` clipped to
    ``[lower, upper]``), ``critic_layers`` (two such lists, weights ``(2, in, out)`` sliced per
    twin, on the input ``[observation, u_ego, u_opponent]``; Q is the twins' minimum),
    ``state_dim``, ``observation_index`` (the observation is the physical state followed by
    ``belief[observation_index]``), ``ego_mid``, ``ego_half_range``, ``ego_lower``,
    ``ego_upper`` and the same four for the opponent. ``learned_values.isaacs.LearnedGame``
    implements it.
    """

    def network_description(self): ...

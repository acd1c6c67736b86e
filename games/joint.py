"""The joint physical-belief state z = (x, b) and its dynamics F (paper eq. 4).

``JointState`` keeps the physical state ``x (..., n)`` and the belief ``b (..., nb)`` as separate
named arrays. ``JointDynamics.step`` advances both::

    u_o' = project(u_o onto inferred_bound(x, b))   if modelled (the inference hypothesis holds)
    u_o' = u_o (inside the opponent's physical box)  if unmodelled
    x'   = f(x, u_e, u_o')
    b'   = belief_updater.update(b, x, u_o')         (exactly once per step)

and returns the next joint state and the opponent action actually applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .belief import BeliefUpdater
from .dynamics import CrossingDynamics, check_control
from .errors import checked
from .hypotheses import HypothesisSpace

__all__ = ["JointState", "JointDynamics"]


def _broadcast_control(control: np.ndarray, batch: tuple[int, ...], name: str) -> np.ndarray:
    try:
        return np.broadcast_to(control, batch + control.shape[-1:])
    except ValueError:
        raise ValueError(f"{name}: expected a batch shape that broadcasts to the state's {batch}, "
                         f"got {control.shape[:-1]}") from None


@dataclass(frozen=True)
class JointState:
    """Physical state ``physical (..., n)`` and belief ``belief (..., nb)``."""

    physical: np.ndarray
    belief: np.ndarray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.physical.shape[:-1]

    def __getitem__(self, index) -> JointState:
        return JointState(self.physical[index], self.belief[index])

    def copy(self) -> JointState:
        return JointState(self.physical.copy(), self.belief.copy())


@dataclass(frozen=True)
class JointDynamics:
    """F(z, u_e, u_o) with the opponent projected onto the inferred bound (or not)."""

    physical: CrossingDynamics
    space: HypothesisSpace
    updater: BeliefUpdater

    def validate(self, z: JointState) -> JointState:
        x = checked(z.physical, self.physical.state_dim, "state.physical")
        b = self.space.validate_belief(z.belief, "state.belief")
        if x.shape[:-1] != b.shape[:-1]:
            raise ValueError(f"state: expected equal batch shapes, got {x.shape[:-1]} and "
                             f"{b.shape[:-1]}")
        return JointState(x, b)

    def step(self, z: JointState, ego_control, opponent_control, *, project: bool = True):
        """Checked step; returns ``(next_state, applied_opponent_control)``."""
        z = self.validate(z)
        u_e = checked(ego_control, self.physical.ego.control_dim, "ego_control")
        u_o = checked(opponent_control, self.physical.opponent.control_dim, "opponent_control")
        ego = self.physical.ego
        check_control(u_e, ego.control_lower, ego.control_upper, "ego_control")
        if not project:
            opp = self.physical.opponent
            check_control(u_o, opp.control_lower, opp.control_upper, "opponent_control")
        u_e = _broadcast_control(u_e, z.batch_shape, "ego_control")
        u_o = _broadcast_control(u_o, z.batch_shape, "opponent_control")
        return self.step_unchecked(z, u_e, u_o, project=project)

    def step_unchecked(self, z: JointState, ego_control: np.ndarray,
                       opponent_control: np.ndarray, *, project: bool = True):
        if project:
            bound = self.space.inferred_bound(z.physical, z.belief)
            opponent_control = bound.project(opponent_control)
        x_next = self.physical.step_unchecked(z.physical, ego_control, opponent_control)
        b_next = self.updater.update(z.belief, z.physical, opponent_control)
        return JointState(x_next, b_next), opponent_control

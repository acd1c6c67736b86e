"""Imagined adversaries beyond a value source's own: certify against what the bound allows.

A rollout certificate is only as good as the adversary it imagines. A learned adversary is one
network's guess at the worst opponent; an opponent it did not anticipate, inside the same inferred
bound, can break a certificate that the learned one granted. ``AdversarySet`` makes the rollout
monitor (``shield.monitors.RolloutMonitor``) imagine several opponents at once, in one batch, and
certify only when every one of them fails to break the imagined game.

``bound_adversaries(scenario)`` are simple strategies that live on the inferred bound: the joint
dynamics project every raw action onto the bound of the current belief, so a constant raw action
at a corner of the opponent's physical box plays the corresponding corner of whatever the bound
is at each imagined step (it moves as the imagined belief changes), and ``InterceptAdversary``
heads for the ego's lateral position at the largest speed the box allows (the bang-bang
pursuit). With the source's own adversary first, ``ShieldConfig(adversaries="source+bound")``
uses ``AdversarySet((source adversary, *bound_adversaries(scenario)))``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

__all__ = ["AdversarySet", "ConstantAdversary", "InterceptAdversary", "bound_adversaries"]


@dataclass(frozen=True)
class ConstantAdversary:
    """The same raw opponent action ``(m_o,)`` on every row (projected by the joint dynamics)."""

    control: tuple[float, ...]

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        u = np.asarray(self.control, dtype=np.float64)
        return np.tile(u, (np.shape(z.physical)[0], 1))


@dataclass(frozen=True)
class InterceptAdversary:
    """Bang-bang pursuit of the ego's lateral position: the opponent's lateral velocity (its
    control named ``vy``) at the box's bound towards the ego's y, every other control 0."""

    scenario: Scenario

    def __post_init__(self):
        names = self.scenario.dynamics.opponent.control_names
        if "vy" not in names:
            raise ValueError(f"InterceptAdversary: expected an opponent control named 'vy', got "
                             f"{names}")

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        sc = self.scenario
        opp = sc.dynamics.opponent
        k = opp.control_names.index("vy")
        up = sc.ego_position(z.physical)[..., 1] >= sc.opponent_position(z.physical)[..., 1]
        u = np.zeros((np.shape(z.physical)[0], opp.control_dim))
        u[:, k] = np.where(up, opp.control_upper[k], opp.control_lower[k])
        return u


def bound_adversaries(scenario: Scenario) -> tuple:
    """Every corner of the opponent's box as a constant raw action, and the intercept."""
    opp = scenario.dynamics.opponent
    corners = product(*zip(opp.control_lower.tolist(), opp.control_upper.tolist(), strict=True))
    members = [ConstantAdversary(tuple(c)) for c in corners]
    if "vy" in opp.control_names:
        members.append(InterceptAdversary(scenario))
    return tuple(members)


@dataclass(frozen=True)
class AdversarySet:
    """K imagined adversaries played side by side. The rollout monitor tiles its batch K times
    (block j of N rows is member j's game) and certifies a row only when all K games do."""

    members: tuple

    def __post_init__(self):
        if not self.members:
            raise ValueError("AdversarySet: expected at least one member, got none")
        for m in self.members:
            if not callable(getattr(m, "action", None)):
                raise ValueError(f"AdversarySet: expected members with an action(z, u) "
                                 f"method, got {type(m).__name__}")

    def __len__(self) -> int:
        return len(self.members)

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        """Rows in K equal blocks, block j answered by member j."""
        k = len(self.members)
        n_all = np.shape(z.physical)[0]
        if n_all % k:
            raise ValueError(f"AdversarySet.action: expected a batch of K * N rows (K = {k}), "
                             f"got {n_all}")
        n = n_all // k
        parts = [np.asarray(m.action(z[j * n:(j + 1) * n], ego_control[j * n:(j + 1) * n]),
                            dtype=np.float64) for j, m in enumerate(self.members)]
        return np.concatenate(parts, axis=0)

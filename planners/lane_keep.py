"""A simple nominal ego controller: keep a lane at a target speed (proportional control).

Bicycle (state ``[x, y, v, psi, delta]``, control ``[a, omega]``), a cascade::

    a         = clip(k_speed (v_ref - v))
    psi_ref   = clip(-k_lateral (y - y_ref), +-max_heading)
    delta_ref = clip(k_heading (psi_ref - psi), steer bounds)
    omega     = clip(k_steer (delta_ref - delta))

Point mass (state ``[x, y, v]``, control ``[a, w]``)::

    a = clip(k_speed (v_ref - v)),  w = clip(-k_lateral_pm (y - y_ref))

Clipping here is the controller's own saturation (its output must lie in the control box), not a
correction of an out-of-bounds request. The lane and the speed default to the scenario's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from games.dynamics import Bicycle5D, PointMass3D
from games.joint import JointState
from games.scenario import Scenario

__all__ = ["LaneKeeper", "FullSpeedAhead"]


@dataclass
class LaneKeeper:
    """Lane keeping at a target speed; works for the bicycle and the point-mass ego."""

    lane_y: float | None = None
    target_speed: float | None = None
    k_speed: float = 1.0
    k_lateral: float = 0.06
    k_heading: float = 0.6
    k_steer: float = 8.0
    max_heading: float = 0.3
    k_lateral_pm: float = 1.0

    def __post_init__(self):
        for name in ("k_speed", "k_lateral", "k_heading", "k_steer", "max_heading",
                     "k_lateral_pm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)}")
        self._ego = None
        self._lane = self._speed = None

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        self._ego = scenario.dynamics.ego
        self._lane = scenario.lane_y if self.lane_y is None else self.lane_y
        self._speed = scenario.target_speed if self.target_speed is None else self.target_speed

    def act(self, z: JointState, step: int) -> np.ndarray:
        if self._ego is None:
            raise RuntimeError("LaneKeeper.act called before reset")
        return self.control(z.physical)

    def control(self, physical: np.ndarray) -> np.ndarray:
        ego = self._ego
        lo, hi = ego.control_lower, ego.control_upper
        a = np.clip(self.k_speed * (self._speed - physical[..., 2]), lo[0], hi[0])
        if isinstance(ego, Bicycle5D):
            psi_ref = np.clip(-self.k_lateral * (physical[..., 1] - self._lane),
                              -self.max_heading, self.max_heading)
            delta_ref = np.clip(self.k_heading * (psi_ref - physical[..., 3]), *ego.steer_bounds)
            omega = np.clip(self.k_steer * (delta_ref - physical[..., 4]), lo[1], hi[1])
            return np.stack([a, omega], axis=-1)
        if isinstance(ego, PointMass3D):
            w = np.clip(-self.k_lateral_pm * (physical[..., 1] - self._lane), lo[1], hi[1])
            return np.stack([a, w], axis=-1)
        raise TypeError(f"LaneKeeper: expected a Bicycle5D or PointMass3D ego, got "
                        f"{type(ego).__name__}")


@dataclass
class FullSpeedAhead:
    """A deliberately careless nominal for the bicycle ego: ``a = clip(speed - v)`` and the
    wheel steered back to straight, ``omega = clip(-steer_gain delta)``, whatever the opponent
    does (the controller of ``examples/shield_my_controller.py``, batched; a test and sweep ego
    that a shield or an adversary has to deal with)."""

    speed: float = 20.0
    steer_gain: float = 2.0

    def __post_init__(self):
        default = Bicycle5D()  # the box until reset gives the scenario's
        self._lo, self._hi = default.control_lower, default.control_upper

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        ego = scenario.dynamics.ego
        if not isinstance(ego, Bicycle5D):
            raise ValueError(f"FullSpeedAhead: expected a bicycle ego, got {type(ego).__name__}")
        self._lo, self._hi = ego.control_lower, ego.control_upper

    def act(self, z: JointState, step: int) -> np.ndarray:
        x = z.physical
        u = np.stack([self.speed - x[:, 2], -self.steer_gain * x[:, 4]], axis=1)
        return np.clip(u, self._lo, self._hi)

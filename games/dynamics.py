"""Discrete-time dynamics of the ego robot and the opponent, batched over any leading axes.

Shapes: a state is ``(..., n)``, a control ``(..., m)``; every leading axis is a batch axis.

Ego kinematic bicycle at the rear axle (``Bicycle5D``), state ``[x, y, v, psi, delta]``,
control ``[a, omega]``::

    x' = v cos(psi),  y' = v sin(psi),  v' = a,  psi' = v tan(delta) / L,  delta' = omega

integrated with RK4 over ``dt``. The state bounds ``v in [v_min, v_max]`` and
``delta in [delta_min, delta_max]`` are respected *exactly within the step*: v and delta are
integrators of piecewise-constant inputs, so the time t* at which either reaches its bound is known
in closed form. The step is split at those times (at most three sub-steps), the saturated input is
zeroed for the rest of the step, and the saturated coordinate is set to its bound at t* (the value
the exact flow has there). No clipping afterwards. ``psi`` is wrapped to [-pi, pi).

Kinematic bicycle with steering-angle control (``Bicycle4D``, both cars of
``intersection-neural``), state ``[x, y, v, psi]``, control ``[a, delta]``: the same equations
with ``delta`` an input held over the step instead of a state. It reuses the same RK4 segment
(``bicycle_rk4`` with ``omega = 0``) and the same exact split at the time v reaches a bound.

Ego point mass (``PointMass3D``), state ``[x, y, v]``, control ``[a, w]`` (longitudinal
acceleration, lateral velocity)::

    x' = v,  y' = w,  v' = a

integrated exactly (RK4 is exact for it), with the same exact treatment of the v bounds.

Opponents: ``Human2D`` (velocity-controlled point, state ``[x_h, y_h]``, control ``[vx, vy]``)
and ``CrossingHuman1D`` (a point on a fixed crossing line, state ``[y_h]``, control ``[vy]``).

``CrossingDynamics`` stacks one ego model and one opponent model into the physical state
``x = [ego state, opponent state]``.

Controls are checked against their boxes by ``step`` (ValueError outside, with a 1e-9
tolerance): the dynamics never clip silently. The unchecked ``step_unchecked`` is for hot loops
whose inputs were validated already.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .errors import checked

__all__ = [
    "Bicycle5D",
    "Bicycle4D",
    "PointMass3D",
    "Human2D",
    "CrossingHuman1D",
    "CrossingDynamics",
    "check_control",
    "bicycle_rk4",
]

_BOUND_TOL = 1e-9


def check_control(control: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str) -> None:
    """Raise ValueError when a control lies outside its box (beyond a 1e-9 tolerance)."""
    if np.any(control < lower - _BOUND_TOL) or np.any(control > upper + _BOUND_TOL):
        raise ValueError(
            f"{name}: expected values inside [{lower.tolist()}, {upper.tolist()}], got "
            f"min {np.min(control, axis=tuple(range(control.ndim - 1))).tolist()}, "
            f"max {np.max(control, axis=tuple(range(control.ndim - 1))).tolist()}"
        )


def _time_to_bound(value, rate, lower, upper):
    """Time at which ``value + rate * t`` reaches the bound it moves toward (inf if none)."""
    t = np.full(np.shape(value), np.inf)
    up = rate > 0.0
    down = rate < 0.0
    with np.errstate(over="ignore"):  # a subnormal rate gives t = inf, which is right
        t = np.where(up, (upper - value) / np.where(up, rate, 1.0), t)
        t = np.where(down, (lower - value) / np.where(down, rate, 1.0), t)
    return np.maximum(t, 0.0)


def bicycle_rk4(x, y, v, psi, delta, a, omega, h, inv_l):
    """One RK4 segment of length ``h`` of the kinematic bicycle (``Bicycle5D``): v and delta are
    linear in time within a segment, x, y, psi are integrated by RK4. Elementwise on arrays or
    floats; ``games.compiled`` compiles this same function for its one-state step."""
    hh = 0.5 * h
    v2, d2 = v + a * hh, delta + omega * hh
    v4, d4 = v + a * h, delta + omega * h
    c1, s1, w1 = np.cos(psi), np.sin(psi), v * np.tan(delta) * inv_l
    p2 = psi + hh * w1
    c2, s2, w2 = np.cos(p2), np.sin(p2), v2 * np.tan(d2) * inv_l
    p3 = psi + hh * w2
    c3, s3, w3 = np.cos(p3), np.sin(p3), w2
    p4 = psi + h * w3
    c4, s4, w4 = np.cos(p4), np.sin(p4), v4 * np.tan(d4) * inv_l
    h6 = h / 6.0
    x_n = x + h6 * (v * c1 + 2.0 * v2 * (c2 + c3) + v4 * c4)
    y_n = y + h6 * (v * s1 + 2.0 * v2 * (s2 + s3) + v4 * s4)
    psi_n = psi + h6 * (w1 + 2.0 * (w2 + w3) + w4)
    return x_n, y_n, v4, psi_n, d4


class _ControlBox:
    """Mixin: control box as arrays (from the ``(lower, upper)`` fields named in ``_BOX``, one
    per control) and a checked step."""

    _BOX: tuple[str, ...] = ()
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]

    @functools.cached_property
    def control_lower(self) -> np.ndarray:
        return np.array([getattr(self, name)[0] for name in self._BOX], dtype=np.float64)

    @functools.cached_property
    def control_upper(self) -> np.ndarray:
        return np.array([getattr(self, name)[1] for name in self._BOX], dtype=np.float64)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)

    def step(self, state, control) -> np.ndarray:
        """One step of length ``dt``; validates shapes, finiteness and the control box."""
        state = checked(state, self.state_dim, "state")
        control = checked(control, self.control_dim, "control")
        check_control(control, self.control_lower, self.control_upper, "control")
        shape = np.broadcast_shapes(state.shape[:-1], control.shape[:-1])
        state = np.broadcast_to(state, shape + state.shape[-1:])
        control = np.broadcast_to(control, shape + control.shape[-1:])
        return self.step_unchecked(state, control)

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True)
class Bicycle5D(_ControlBox):
    """Kinematic bicycle at the rear axle; defaults are the authors' parameters."""

    wheelbase: float = 2.9
    dt: float = 0.1
    accel_bounds: tuple[float, float] = (-6.0, 4.0)
    steer_rate_bounds: tuple[float, float] = (-2.5, 2.5)
    speed_bounds: tuple[float, float] = (0.0, 20.0)
    steer_bounds: tuple[float, float] = (-0.35, 0.35)
    state_names: tuple[str, ...] = field(default=("x", "y", "v", "psi", "delta"), init=False)
    control_names: tuple[str, ...] = field(default=("a", "omega"), init=False)
    _BOX: ClassVar[tuple[str, ...]] = ("accel_bounds", "steer_rate_bounds")

    def __post_init__(self):
        for name in ("accel_bounds", "steer_rate_bounds", "speed_bounds", "steer_bounds"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: expected lower <= upper, got {(lo, hi)}")
        if self.wheelbase <= 0 or self.dt <= 0:
            raise ValueError(f"expected wheelbase > 0 and dt > 0, got {self.wheelbase}, {self.dt}")

    def _rk4(self, x, y, v, psi, delta, a, omega, h):
        return bicycle_rk4(x, y, v, psi, delta, a, omega, h, 1.0 / self.wheelbase)

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        x, y, v, psi, delta = (state[..., i] for i in range(5))
        a, omega = control[..., 0], control[..., 1]
        v_lo, v_hi = self.speed_bounds
        d_lo, d_hi = self.steer_bounds
        dt = self.dt
        t_v = _time_to_bound(v, a, v_lo, v_hi)
        t_d = _time_to_bound(delta, omega, d_lo, d_hi)
        t_first = np.minimum(t_v, t_d)
        if not np.any(t_first < dt):  # the common case: no bound reached within the step
            x, y, v, psi, delta = self._rk4(x, y, v, psi, delta, a, omega, dt)
        else:
            x, y, v, psi, delta = self._split_step(x, y, v, psi, delta, a, omega, t_v, t_d)
        psi = np.mod(psi + np.pi, 2.0 * np.pi) - np.pi
        return np.stack([x, y, v, psi, delta], axis=-1)

    def _split_step(self, x, y, v, psi, delta, a, omega, t_v, t_d):
        dt = self.dt
        v_lo, v_hi = self.speed_bounds
        d_lo, d_hi = self.steer_bounds
        a = np.array(a, dtype=np.float64, copy=True)
        omega = np.array(omega, dtype=np.float64, copy=True)
        v_target = np.where(a > 0, v_hi, v_lo)
        d_target = np.where(omega > 0, d_hi, d_lo)
        elapsed = np.zeros(np.shape(x))
        state = [np.array(s, dtype=np.float64, copy=True) for s in (x, y, v, psi, delta)]
        v_done = np.zeros(np.shape(x), dtype=bool)
        d_done = np.zeros(np.shape(x), dtype=bool)
        for _ in range(3):
            t_next = np.minimum(np.where(v_done, np.inf, t_v), np.where(d_done, np.inf, t_d))
            seg_end = np.minimum(t_next, dt)
            h = np.maximum(seg_end - elapsed, 0.0)
            state = list(self._rk4(*state, a, omega, h))
            elapsed = seg_end
            hit_v = (~v_done) & (t_v <= seg_end) & (t_v < dt)
            hit_d = (~d_done) & (t_d <= seg_end) & (t_d < dt)
            state[2] = np.where(hit_v, v_target, state[2])
            state[4] = np.where(hit_d, d_target, state[4])
            a = np.where(hit_v, 0.0, a)
            omega = np.where(hit_d, 0.0, omega)
            v_done |= hit_v
            d_done |= hit_d
            if np.all(elapsed >= dt):
                break
        return tuple(state)


@dataclass(frozen=True)
class Bicycle4D(_ControlBox):
    """Kinematic bicycle at the rear axle with the steering angle as control (see the module
    docstring); defaults are ``intersection-neural``'s (the paper's bounds)."""

    wheelbase: float = 2.7
    dt: float = 0.1
    accel_bounds: tuple[float, float] = (-5.0, 5.0)
    steer_bounds: tuple[float, float] = (-0.5, 0.5)
    speed_bounds: tuple[float, float] = (0.0, 10.0)
    state_names: tuple[str, ...] = field(default=("x", "y", "v", "psi"), init=False)
    control_names: tuple[str, ...] = field(default=("a", "delta"), init=False)
    _BOX: ClassVar[tuple[str, ...]] = ("accel_bounds", "steer_bounds")

    def __post_init__(self):
        for name in ("accel_bounds", "steer_bounds", "speed_bounds"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: expected lower <= upper, got {(lo, hi)}")
        if not (self.steer_bounds[0] > -np.pi / 2 and self.steer_bounds[1] < np.pi / 2):
            raise ValueError(f"steer_bounds: expected inside (-pi/2, pi/2), got "
                             f"{self.steer_bounds}")
        if self.wheelbase <= 0 or self.dt <= 0:
            raise ValueError(f"expected wheelbase > 0 and dt > 0, got {self.wheelbase}, {self.dt}")

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        x, y, v, psi = (state[..., i] for i in range(4))
        a, delta = control[..., 0], control[..., 1]
        inv_l, dt = 1.0 / self.wheelbase, self.dt
        zero = np.zeros_like(a)
        v_lo, v_hi = self.speed_bounds
        t_v = _time_to_bound(v, a, v_lo, v_hi)
        if not np.any(t_v < dt):
            x, y, v, psi, _ = bicycle_rk4(x, y, v, psi, delta, a, zero, dt, inv_l)
        else:  # accelerate until v reaches its bound at t_v, then hold it there
            h1 = np.minimum(t_v, dt)
            x, y, v, psi, _ = bicycle_rk4(x, y, v, psi, delta, a, zero, h1, inv_l)
            hit = t_v < dt
            v = np.where(hit, np.where(a > 0, v_hi, v_lo), v)
            x, y, v, psi, _ = bicycle_rk4(x, y, v, psi, delta, zero, zero, dt - h1, inv_l)
        psi = np.mod(psi + np.pi, 2.0 * np.pi) - np.pi
        return np.stack([x, y, v, psi], axis=-1)


@dataclass(frozen=True)
class PointMass3D(_ControlBox):
    """Point mass with longitudinal acceleration and lateral velocity (crossing-5d ego)."""

    dt: float = 0.1
    accel_bounds: tuple[float, float] = (-6.0, 4.0)
    lateral_speed_bounds: tuple[float, float] = (-2.0, 2.0)
    speed_bounds: tuple[float, float] = (0.0, 20.0)
    state_names: tuple[str, ...] = field(default=("x", "y", "v"), init=False)
    control_names: tuple[str, ...] = field(default=("a", "w"), init=False)
    _BOX: ClassVar[tuple[str, ...]] = ("accel_bounds", "lateral_speed_bounds")

    def __post_init__(self):
        for name in ("accel_bounds", "lateral_speed_bounds", "speed_bounds"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: expected lower <= upper, got {(lo, hi)}")
        if self.dt <= 0:
            raise ValueError(f"dt: expected > 0, got {self.dt}")

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        x, y, v = state[..., 0], state[..., 1], state[..., 2]
        a, w = control[..., 0], control[..., 1]
        dt = self.dt
        v_lo, v_hi = self.speed_bounds
        t_v = np.minimum(_time_to_bound(v, a, v_lo, v_hi), dt)
        # accelerate for t_v, then coast at the bound for the rest of the step
        v_mid = np.where(t_v < dt, np.where(a > 0, v_hi, v_lo), v + a * t_v)
        x_n = x + v * t_v + 0.5 * a * t_v * t_v + v_mid * (dt - t_v)
        return np.stack([x_n, y + w * dt, v_mid], axis=-1)


@dataclass(frozen=True)
class Human2D(_ControlBox):
    """Velocity-controlled point; the box is the union of every type's set (authors' box)."""

    dt: float = 0.1
    vx_bounds: tuple[float, float] = (-0.75, 0.75)
    vy_bounds: tuple[float, float] = (-8.0, 2.0)
    state_names: tuple[str, ...] = field(default=("x_h", "y_h"), init=False)
    control_names: tuple[str, ...] = field(default=("vx", "vy"), init=False)
    _BOX: ClassVar[tuple[str, ...]] = ("vx_bounds", "vy_bounds")

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        return state + self.dt * control


@dataclass(frozen=True)
class CrossingHuman1D(_ControlBox):
    """A point moving along a fixed crossing line ``x = line_x``; state is its y."""

    dt: float = 0.1
    line_x: float = 90.0
    vy_bounds: tuple[float, float] = (-8.0, 2.0)
    state_names: tuple[str, ...] = field(default=("y_h",), init=False)
    control_names: tuple[str, ...] = field(default=("vy",), init=False)
    _BOX: ClassVar[tuple[str, ...]] = ("vy_bounds",)

    def position(self, state: np.ndarray) -> np.ndarray:
        """Planar position ``(..., 2)`` of the human."""
        return np.stack([np.full(state.shape[:-1], self.line_x), state[..., 0]], axis=-1)

    def step_unchecked(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        return state + self.dt * control


@dataclass(frozen=True)
class CrossingDynamics:
    """Ego and opponent stacked: ``x = [ego state, opponent state]``."""

    ego: Bicycle5D | Bicycle4D | PointMass3D
    opponent: Human2D | CrossingHuman1D | Bicycle4D

    def __post_init__(self):
        if abs(self.ego.dt - self.opponent.dt) > 1e-12:
            raise ValueError(f"expected equal dt, got ego {self.ego.dt}, "
                             f"opponent {self.opponent.dt}")

    @property
    def dt(self) -> float:
        return self.ego.dt

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.ego.state_names + self.opponent.state_names

    @property
    def state_dim(self) -> int:
        return self.ego.state_dim + self.opponent.state_dim

    def split(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.ego.state_dim
        return state[..., :n], state[..., n:]

    def step(self, state, ego_control, opponent_control) -> np.ndarray:
        """Checked joint step (shapes, finiteness, both control boxes)."""
        state = checked(state, self.state_dim, "state")
        ego_control = checked(ego_control, self.ego.control_dim, "ego_control")
        opponent_control = checked(opponent_control, self.opponent.control_dim, "opponent_control")
        check_control(ego_control, self.ego.control_lower, self.ego.control_upper, "ego_control")
        check_control(opponent_control, self.opponent.control_lower, self.opponent.control_upper,
                      "opponent_control")
        shape = np.broadcast_shapes(state.shape[:-1], ego_control.shape[:-1],
                                    opponent_control.shape[:-1])
        state = np.broadcast_to(state, shape + state.shape[-1:])
        ego_control = np.broadcast_to(ego_control, shape + ego_control.shape[-1:])
        opponent_control = np.broadcast_to(opponent_control, shape + opponent_control.shape[-1:])
        return self.step_unchecked(state, ego_control, opponent_control)

    def step_unchecked(self, state, ego_control, opponent_control) -> np.ndarray:
        ego, opp = self.split(state)
        return np.concatenate(
            [self.ego.step_unchecked(ego, ego_control),
             self.opponent.step_unchecked(opp, opponent_control)], axis=-1)

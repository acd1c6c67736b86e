"""The behaviour model of ``intersection-neural``'s drivers: the data generator's ground truth.

Each driver has a *behaviour* (the opponent's manoeuvre) and randomised parameters, drawn per
driver from uniform numbers (``draw_drivers``). Both laws are batched over drivers.

Opponent behaviours (``BEHAVIOURS``, probabilities ``BEHAVIOUR_PROBABILITIES``) and their routes
(``games.scenarios.intersection.ROUTES``):

* ``straight`` (0.25): the straight route, free IDM;
* ``left`` (0.25): the left turn, across the ego's lane; within 10 m of the stop line the driver
  checks that the ego is *clear* with 0.6 x its gap time and otherwise stops at the line until it
  is (the check is latched once passed);
* ``right`` (0.15): the right turn;
* ``yield`` (0.20): the left turn, always coming to a stop at the stop line, then waiting until
  the ego is *clear* (its rear axle beyond y = 6 m, past the conflict zone, or its front more than
  the driver's gap time away from the zone's start y = -6 m), then turning (latched);
* ``stop`` (0.15): the straight route, stopping at the stop line and staying there.

Speed law (IDM, Treiber et al. 2000), with a virtual stopped obstacle at the stop line for
``stop`` and un-released ``yield`` drivers::

    a = a_max (1 - (v / v_des)^4 - (s* / gap)^2),  s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))

``v_des`` is ``v0`` on straights and ``v_curve = sqrt(a_lat r)`` on an arc of radius r, with the
braking curve ``sqrt(v_curve^2 + 2 b d)`` at distance d before it. The ego (northbound, straight)
treats the opponent as its leader while the opponent's body centre is within 3 m of the ego's
lane centre and ahead (a car turning across its lane), with dv = v - (the opponent's northward
speed), and, while the opponent has turned left by more than 0.1 rad and not yet left its lane,
as a stopped obstacle at the conflict zone's start (its front at y = -6 m) if it is still before
it.

Steering: pure pursuit of the route point at arc length ``s + l``, ``l = clip(v t_la, 3, 20)``
m: ``delta = atan(2 L sin(alpha) / |q - p|)``. Controls are clipped to the physical box.

Noise: per driver, a bounded first-order filtered noise ``n' = 0.5 n + 0.5 amp (2 u - 1)`` (|n|
<= amp) is added to the nominal action (amp_a ~ U[0, 1] m/s^2, amp_delta ~ U[0, 0.05] rad), then
clipped. The *nominal* action (without noise) is what the learned bound should contain.

Parameters (``PARAMETER_RANGES``, uniform): v0 [6, 10] m/s (urban speeds under the 10 m/s
bound), a_max [1, 2.5] m/s^2 and b [1.5, 3] m/s^2 (IDM's comfortable ranges), T [1, 2] s, s0 [1,
2.5] m, a_lat [1.5, 3] m/s^2 (comfortable lateral acceleration: turning speeds 3.4-5.9 m/s),
t_la [0.5, 0.9] s (short enough not to cut the 7.9 m right-turn arc onto the kerb), the noise
amplitudes above, gap time [5, 8] s (a standing start needs about 4 s to clear the ego's lane).

Randomness: ``DriverOpponent`` / ``DriverEgo`` (the simulator's policy protocol) draw from
``games.rng.counter_uniform(seed, trial, step, stream)``, so a trial's drivers depend only on
(seed, trial); the data generator uses the same functions with episode indices as trials.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from games.rng import counter_uniform
from games.scenarios.intersection import (
    CENTRE,
    DISC_OFFSETS,
    EGO_ROUTE,
    HALF_WIDTH,
    KERB_RADIUS,
    ROUTES,
    STOP_LINE_S,
    vehicle,
)

__all__ = ["BEHAVIOURS", "BEHAVIOUR_PROBABILITIES", "PARAMETER_RANGES", "Drivers",
           "draw_drivers", "opponent_nominal", "ego_nominal", "filtered_noise", "DriverOpponent",
           "DriverEgo", "STREAM_DRIVER", "STREAM_NOISE", "NUM_UNIFORMS", "ego_hold",
           "EGO_FRONT"]

BEHAVIOURS = ("straight", "left", "right", "yield", "stop")
BEHAVIOUR_PROBABILITIES = (0.25, 0.25, 0.15, 0.20, 0.15)
_ROUTE_OF = ("straight", "left", "right", "left", "straight")
_ROUTE_INDEX = np.array([tuple(ROUTES).index(name) for name in _ROUTE_OF])
PARAMETER_RANGES = {
    "v0": (6.0, 10.0), "a_max": (1.0, 2.5), "b": (1.5, 3.0), "headway": (1.0, 2.0),
    "s0": (1.0, 2.5), "a_lat": (1.5, 3.0), "t_la": (0.5, 0.9), "noise_a": (0.0, 1.0),
    "noise_delta": (0.0, 0.05), "gap_time": (5.0, 8.0),
}
NUM_UNIFORMS = 1 + len(PARAMETER_RANGES)
STREAM_DRIVER = 40  # per-driver draws (behaviour and parameters)
STREAM_NOISE = 41  # per-step action noise
_CAR = vehicle()
EGO_FRONT = 3.6  # the front bumper ahead of the rear axle (4.5 m long, 0.9 m rear overhang)
_ZONE = (-6.0, 6.0)  # the ego's y-range of the conflict with a left turner
_NOISE_KEEP = 0.5
MIN_LOOKAHEAD = 3.0
LEFT_GAP_FACTOR = 0.6  # a left turner accepts gaps of 0.6 x gap_time: 3 to 4.8 s
DECISION_DISTANCE = 10.0  # left turners decide within this of the stop line
_LOOKING = (BEHAVIOURS.index("left"), BEHAVIOURS.index("yield"))


@dataclass(frozen=True)
class Drivers:
    """A batch of drivers: ``behaviour (N,)`` (index into ``BEHAVIOURS``) and one array
    ``(N,)`` per parameter of ``PARAMETER_RANGES``."""

    behaviour: np.ndarray
    params: dict

    def __getitem__(self, name: str) -> np.ndarray:
        return self.params[name]

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(BEHAVIOURS[i] for i in self.behaviour)


def draw_drivers(u01: np.ndarray, behaviour: str | None = None) -> Drivers:
    """Drivers from uniform numbers ``u01 (N, NUM_UNIFORMS)``; ``behaviour`` forces one."""
    u01 = np.asarray(u01, float)
    if u01.ndim != 2 or u01.shape[1] != NUM_UNIFORMS:
        raise ValueError(f"u01: expected shape (N, {NUM_UNIFORMS}), got {u01.shape}")
    if behaviour is None:
        edges = np.cumsum(BEHAVIOUR_PROBABILITIES)[:-1]
        kind = np.searchsorted(edges, u01[:, 0], side="right")
    elif behaviour in BEHAVIOURS:
        kind = np.full(u01.shape[0], BEHAVIOURS.index(behaviour))
    else:
        raise ValueError(f"behaviour: expected one of {BEHAVIOURS}, got {behaviour!r}")
    params = {name: lo + (hi - lo) * u01[:, 1 + i]
              for i, (name, (lo, hi)) in enumerate(PARAMETER_RANGES.items())}
    return Drivers(kind.astype(np.int64), params)


def _idm(v, v_des, drv: Drivers, gap=None, dv=None):
    a = drv["a_max"] * (1.0 - (v / np.maximum(v_des, 0.1)) ** 4)
    if gap is not None:
        s_star = drv["s0"] + np.maximum(
            0.0, v * drv["headway"] + v * dv / (2.0 * np.sqrt(drv["a_max"] * drv["b"])))
        a = a - drv["a_max"] * (s_star / np.maximum(gap, 0.1)) ** 2
    return a


def _pursuit(route, s, car: np.ndarray, drv: Drivers) -> np.ndarray:
    look = np.clip(car[:, 2] * drv["t_la"], MIN_LOOKAHEAD, 20.0)
    q, _ = route.point(s + look)
    rel = q - car[:, 0:2]
    lateral = -np.sin(car[:, 3]) * rel[:, 0] + np.cos(car[:, 3]) * rel[:, 1]
    return np.arctan(2.0 * _CAR.wheelbase * lateral / np.maximum(np.sum(rel * rel, axis=1), 1e-6))


def _ego_clear(ego: np.ndarray, gap_time: np.ndarray) -> np.ndarray:
    front = ego[:, 1] + EGO_FRONT
    far = (_ZONE[0] - front) / np.maximum(ego[:, 2], 0.1) > gap_time
    return (ego[:, 1] > _ZONE[1]) | far


def opponent_nominal(drv: Drivers, released: np.ndarray, ego: np.ndarray, opp: np.ndarray):
    """Nominal opponent actions ``(N, 2)`` and the updated yield releases ``(N,)``, from the
    ego's and the opponent's ``[x, y, v, psi]`` ``(N, 4)``."""
    gap_time = np.where(drv.behaviour == BEHAVIOURS.index("left"), LEFT_GAP_FACTOR, 1.0
                        ) * drv["gap_time"]
    s_left = ROUTES["left"].project(opp[:, 0:2])
    deciding = s_left >= STOP_LINE_S - DECISION_DISTANCE
    # a yielding driver decides only once stopped at the line (it always stops)
    stopped = (opp[:, 2] < 0.5) & (s_left >= STOP_LINE_S - 4.0)
    deciding &= (drv.behaviour != BEHAVIOURS.index("yield")) | stopped
    released = released | (deciding & _ego_clear(ego, gap_time))
    accel = np.zeros(opp.shape[0])
    steer = np.zeros(opp.shape[0])
    v = opp[:, 2]
    route_of = _ROUTE_INDEX[drv.behaviour]
    for i, route in enumerate(ROUTES.values()):
        rows = route_of == i
        if not np.any(rows):
            continue
        sub = Drivers(drv.behaviour[rows], {k: p[rows] for k, p in drv.params.items()})
        s = route.project(opp[rows, 0:2])
        v_des = sub["v0"]
        if route.turn != 0.0:
            v_curve = np.sqrt(sub["a_lat"] * route.radius)
            before = np.sqrt(v_curve**2 + 2.0 * sub["b"] * np.maximum(route.entry - s, 0.0))
            v_des = np.where(s < route.entry, np.minimum(v_des, before),
                             np.where(s < route.entry + route.arc_length,
                                      np.minimum(v_des, v_curve), v_des))
        waits = (sub.behaviour == BEHAVIOURS.index("stop")) | (
            np.isin(sub.behaviour, _LOOKING) & ~released[rows])
        gap = STOP_LINE_S - s
        waits &= gap > -1.0
        a_free = _idm(v[rows], v_des, sub)
        a_stop = _idm(v[rows], v_des, sub, gap, v[rows])
        accel[rows] = np.where(waits, a_stop, a_free)
        steer[rows] = _pursuit(route, s, opp[rows], sub)
    out = np.stack([accel, steer], axis=-1)
    return np.clip(out, _CAR.control_lower, _CAR.control_upper), released


def ego_nominal(drv: Drivers, ego: np.ndarray, opp: np.ndarray) -> np.ndarray:
    """The ego's nominal driver ``(N, 2)``: IDM along its lane, braking for an opponent that
    turns across it, pure pursuit of the lane centre (module docstring)."""
    off = DISC_OFFSETS[1]
    cx = opp[:, 0] + off * np.cos(opp[:, 3])
    cy = opp[:, 1] + off * np.sin(opp[:, 3])
    front = ego[:, 1] + EGO_FRONT
    ahead = (np.abs(cx - CENTRE) < 3.0) & (cy > ego[:, 1] + off) & (cy < ego[:, 1] + 40.0)
    gap = (cy - 2.5) - front
    dv = ego[:, 2] - opp[:, 2] * np.sin(opp[:, 3])
    # a car that has begun to turn left across the lane, not yet past it: stop before the zone
    turning = (np.mod(opp[:, 3] + np.pi / 2 + np.pi, 2 * np.pi) - np.pi > 0.1) & (
        cx < CENTRE + 3.0) & (cy > _ZONE[0])
    stop_gap = np.where(front < _ZONE[0], _ZONE[0] - front, -1.0)
    turning &= stop_gap > 0
    gap = np.where(turning & (~ahead | (stop_gap < gap)), stop_gap, gap)
    dv = np.where(turning & (gap == stop_gap), ego[:, 2], dv)
    accel = np.where(ahead | turning, _idm(ego[:, 2], drv["v0"], drv, gap, dv),
                     _idm(ego[:, 2], drv["v0"], drv))
    steer = _pursuit(EGO_ROUTE, EGO_ROUTE.project(ego[:, 0:2]), ego, drv)
    out = np.stack([accel, steer], axis=-1)
    return np.clip(out, _CAR.control_lower, _CAR.control_upper)


def _opponent_pending(opp: np.ndarray) -> np.ndarray:
    """An opponent on its way through the intersection: moving, within 30 m north of the centre
    and not yet out of the crossing box (the kerb corners, |x|, |y| <= W + R)."""
    edge = HALF_WIDTH + KERB_RADIUS
    exited = (opp[:, 1] < -edge) | (np.abs(opp[:, 0]) > edge)
    return (opp[:, 2] > 0.3) & (opp[:, 1] < 30.0) & ~exited


def ego_hold(drv: Drivers, ego: np.ndarray, opp: np.ndarray, nominal: np.ndarray,
             line_y: np.ndarray, steps_left: np.ndarray, waiter: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """A *waiting* ego (the data generator's ``ego_wait``; ``waiter`` marks its rows): while
    ``steps_left > 0`` the ego stops before a standing obstacle with its front at ``line_y``
    (IDM, as the opponent's stop line) and counts the 0.1 s steps it stands (v < 0.3 m/s); once
    they are done it still holds while the opponent is on its way through the intersection
    (a driver that went because the ego was standing, e.g. a yielding one), then drives on by
    its nominal law. Returns the actions (the nominal's acceleration capped by the stop, ``(N,
    2)``) and the updated ``steps_left``; rows not held are the nominal unchanged."""
    gap = line_y - (ego[:, 1] + EGO_FRONT)
    holding = waiter & ((steps_left > 0) | _opponent_pending(opp)) & (gap > -1.0)
    a_hold = _idm(ego[:, 2], drv["v0"], drv, gap, ego[:, 2])
    out = np.array(nominal, dtype=float, copy=True)
    out[:, 0] = np.where(holding, np.minimum(out[:, 0], a_hold), out[:, 0])
    standing = holding & (ego[:, 2] < 0.3)
    left = np.where(holding, np.maximum(steps_left - standing, 0), 0)
    return np.clip(out, _CAR.control_lower, _CAR.control_upper), left


def filtered_noise(noise: np.ndarray, drv: Drivers, u01: np.ndarray) -> np.ndarray:
    """One step of the bounded filtered noise ``(N, 2)`` from ``u01 (N, 2)``."""
    amp = np.stack([drv["noise_a"], drv["noise_delta"]], axis=-1)
    return _NOISE_KEEP * noise + (1.0 - _NOISE_KEEP) * amp * (2.0 * u01 - 1.0)


class _DriverPolicy:
    stream_offset = 0

    def __init__(self, behaviour: str | None = None, *, noise: bool = True):
        self.behaviour = behaviour
        self.noise_on = noise

    def reset(self, scenario, initial, trials, seed) -> None:
        self._trials = np.asarray(trials, np.int64)
        self._seed = int(seed)
        self.drivers = draw_drivers(counter_uniform(
            seed, self._trials, 0, STREAM_DRIVER + self.stream_offset, NUM_UNIFORMS),
            self.behaviour)
        self._noise = np.zeros((self._trials.size, 2))
        self._released = np.zeros(self._trials.size, dtype=bool)

    def _noisy(self, nominal: np.ndarray, step: int) -> np.ndarray:
        if not self.noise_on:
            return nominal
        u = counter_uniform(self._seed, self._trials, step, STREAM_NOISE + self.stream_offset, 2)
        self._noise = filtered_noise(self._noise, self.drivers, u)
        return np.clip(nominal + self._noise, _CAR.control_lower, _CAR.control_upper)


class DriverOpponent(_DriverPolicy):
    """The generator's opponent drivers as a ``games.simulate.Opponent`` (one driver per trial;
    ``behaviour`` forces a manoeuvre). ``projected``: whether the simulator projects its actions
    onto the inferred bound (default False: replayed human behaviour, unmodelled)."""

    def __init__(self, behaviour: str | None = None, *, noise: bool = True,
                 projected: bool = False):
        super().__init__(behaviour, noise=noise)
        self.projected = projected

    def act(self, z, ego_control, step: int) -> np.ndarray:
        x = z.physical
        nominal, self._released = opponent_nominal(self.drivers, self._released, x[:, 0:4],
                                                   x[:, 4:8])
        self.last_nominal = nominal
        return self._noisy(nominal, step)


class DriverEgo(_DriverPolicy):
    """The generator's nominal ego driver as a ``games.simulate.EgoPolicy``."""

    stream_offset = 100

    def act(self, z, step: int) -> np.ndarray:
        x = z.physical
        return self._noisy(ego_nominal(self.drivers, x[:, 0:4], x[:, 4:8]), step)

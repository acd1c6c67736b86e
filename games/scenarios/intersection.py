"""``intersection-neural``: the paper's third case study (section 4.3), two kinematic bicycles at
an intersection, the opponent's learning dynamics given by a trajectory predictor.

Physical state ``x = [x, y, v, psi, x_o, y_o, v_o, psi_o]`` (ego, then opponent; rear-axle
positions in m, speed in m/s, heading in rad, east = +x, north = +y), both ``Bicycle4D`` with
control ``[a, delta]``: a in [-5, 5] m/s^2, steering delta in [-0.5, 0.5] rad, v in [0, 10] m/s,
dt = 0.1 s (the paper's bounds), wheelbase 2.7 m (a mid-size car; the paper gives none).

Geometry (right-hand traffic)
-----------------------------
Two roads cross at the origin, north-south along x = 0 and east-west along y = 0, each with one
lane of width ``LANE = 3.75`` m per direction (a wide urban lane, so that a 1.8 m car turns without
touching the kerb): the road half-width is W = 3.75 m and the lane centres are at +-1.875 m. The
four kerb corners are rounded with radius ``R = 6`` m (a common urban kerb radius; it is what lets
a car with |delta| <= 0.5 rad, minimum turning radius 2.7 / tan 0.5 = 4.9 m, turn right from its
lane). The drivable area is the union of the two strips ``|x| <= W`` and ``|y| <= W`` and the
fillets. Its complement is four blocks; the block of quadrant (sx, sy) is the quarter plane
``{u >= R, v >= R}`` (u = sx x - W, v = sy y - W) grown by a disc of radius R, so its signed
distance is exactly ``sd_quarter(u, v) - R`` and the road margin of a point is the minimum over
the four blocks (exact: the blocks are disjoint).

Each car's footprint (4.5 m x 1.8 m, rear overhang 0.9 m) is covered by three discs of radius
``DISC_RADIUS = 1.17`` m centred on its axis at -0.15, 1.35 and 2.85 m ahead of the rear axle
(each disc covers a 1.5 m x 1.8 m slice: sqrt(0.75^2 + 0.9^2) = 1.17).

Margins (>= 0 safe), ``failure = min(road, collision)``:
* ``road``: min over the ego's discs of (road signed distance of the disc centre - 1.17): the
  ego's footprint stays on the road. (The opponent leaving the road is not the ego's failure.)
* ``collision``: min over the 3 x 3 disc pairs of ``|c_ego - c_opp| - 2.34``: the collision
  radius between disc centres is 2 x 1.17 = 2.34 m (the two footprints' disc covers touch).
Target ``l = y - 14``: the ego's rear axle 14 m north of the centre, i.e. its whole body past the
north kerb fillets (W + R = 9.75 m) and the opponent's stop line: beyond the intersection.

Routes (lane centrelines, ``Route``): the ego drives north on x = +1.875. The opponent comes south
on x = -1.875 and either goes straight, turns left (east, across the ego's lane; arc of radius
11.625 m concentric with the north-east kerb, it crosses the ego's lane centre at y = 1.2 m),
turns right (west; arc of radius 7.875 m concentric with the north-west kerb, 1.875 m from it as
on the straight), yields (stops at the stop line, waits until the ego is clear, then turns left)
or stops at the stop line and stays. The stop line is where the opponent's front bumper reaches
y = W + R = 9.75 m (rear axle at 13.35 m), before the crossing road. The behaviours themselves
(speed law, steering, randomised drivers) are the data generator's, ``learned_values.predictor``.

Starts (``default``): ego x = 1.875 + U(-0.3, 0.3), y ~ U[-40, -20], v ~ U[5, 10], psi = pi/2 +
U(-0.05, 0.05); opponent x = -1.875 + U(-0.3, 0.3), y ~ U[20, 40], v ~ U[5, 10], psi = -pi/2 +
U(-0.05, 0.05): both 10-30 m before their stop line / the conflict, so that who reaches the
conflict first varies. Both have driven the last second at constant speed and heading (zero
controls), which makes the predictor's 1.1 s history; the initial belief is the updater's output
for that history (``games.modes.initial_belief``). Time limit 15 s (the slowest ego, 54 m at
5 m/s plus a stop for a yielding or turning opponent).

Learning dynamics: the belief is ``games.modes``' mode belief (K modes x (weight, nominal action)
plus the 1 s of past physical states), the inferred bound the union of the plausible modes' boxes
``nominal +- (2 m/s^2, 0.1 rad)`` (the paper's) inside the physical box, threshold 0.05 (the
paper's mode-weight mask). ``make(updater=...)`` takes any ``BeliefUpdater`` whose ``space`` is
this scenario's mode space (``mode_space(K)``), e.g. ``learned_values.predictor.load_updater()``
(the trained neural predictor); without one the scenario uses the kinematic constant turn-rate
and velocity predictor (``games.modes.ConstantTurnRatePredictor``), which needs no training.

Lane discipline (``intersection-neural``; ``intersection-neural-free`` is the game without it)
------------------------------------------------------------------------------------------------
The inferred bound is also intersected with the steering that keeps the opponent inside the
corridor of one of its routes (``lane_discipline()``, ``games.scenarios.lane_discipline``; the
space's ``admissible`` set): its discs' centres within ``LANE / 2 - 0.9 = 0.975`` m of a route's
centreline, i.e. its lane outside the intersection and the band of its straight, left or right
path inside it, with a return manoeuvre still available. A human may still deviate from every
mode by +-2 m/s^2 and +-0.1 rad, brake, stop or turn across the ego's path inside the
intersection, but not cross the centre line outside it. Why: with the mode boxes alone the
greedy in-bound adversary drifts ~1.4 m into the ego's lane within about a second on the
head-on approach and the predictor, trained on drivers that never leave their lane, follows the
drift: it hits an ego braked to a standstill before the intersection in 100 % of trials, so no
policy is safe from almost any start and the Deception Game value there is negative; the game
would be about an opponent who ignores the lanes, not the paper's interaction at the conflict
point. Measured (seed 0; docs/intersection.md, "The decision: lane discipline"): against the
greedy in-bound adversary some ego sequence of a 26-sequence search survives from 6 of 100
starts without lane discipline and from 100 of 100 with it (full braking alone from all 100;
a safe sequence that also reaches the target from 30 of 30 searched); the generator's drivers
never leave the corridors (every test-split state inside) and their nominal actions lie in the
bound as often as before (99.9 %). A narrower steering half-width (0.05 / 0.02 rad on the free
game) saved 19 / 30 of 30 starts but kept only 96.5 % / 86.0 % of the drivers' nominal
actions and abandons the paper's boxes. The paper's bounds and mode boxes are unchanged.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..belief import BeliefUpdater
from ..dynamics import Bicycle4D, CrossingDynamics
from ..hypotheses import HypothesisSpace
from ..joint import JointDynamics
from ..modes import (
    ConstantTurnRatePredictor,
    ModeLayout,
    ProportionalTracker,
    TrajectoryModeUpdater,
    initial_belief,
    make_mode_space,
)
from ..scenario import InitialDistribution, Scenario
from .lane_discipline import RouteCorridorSet

__all__ = [
    "make", "IntersectionMargins", "Route", "ROUTES", "EGO_ROUTE", "vehicle", "mode_space",
    "mode_layout", "LANE", "HALF_WIDTH", "KERB_RADIUS", "DISC_OFFSETS", "DISC_RADIUS",
    "STOP_LINE_S", "TARGET_Y", "NAME", "DEFAULT_NUM_MODES", "MODE_HALF_WIDTH", "MODE_THRESHOLD",
    "HISTORY_STEPS", "FREE_NAME", "lane_discipline", "free", "MARGIN_VARIANTS",
]

NAME = "intersection-neural"
FREE_NAME = "intersection-neural-free"
LANE = 3.75
HALF_WIDTH = LANE
KERB_RADIUS = 6.0
CENTRE = 0.5 * LANE
DISC_OFFSETS = (-0.15, 1.35, 2.85)
DISC_RADIUS = float(np.hypot(0.75, 0.9))
TARGET_Y = 14.0
ROUTE_START = 100.0  # routes start this far from the centre (arc length 0 there)
FRONT_OVERHANG = 3.6  # rear axle to front bumper
STOP_LINE_S = ROUTE_START - (HALF_WIDTH + KERB_RADIUS + FRONT_OVERHANG)  # opponent's rear axle
HISTORY_STEPS = 11  # 1.1 s at 10 Hz, the current state included (MTR's history)
DEFAULT_NUM_MODES = 6
MODE_HALF_WIDTH = (2.0, 0.1)
MODE_THRESHOLD = 0.05


def vehicle() -> Bicycle4D:
    """The model of both cars (the paper's bounds)."""
    return Bicycle4D()


# --- routes ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Route:
    """A lane centreline: a straight entry of length ``entry`` from ``start`` at heading
    ``heading``, an arc of ``radius`` turning by ``turn`` rad (> 0 left, < 0 right, 0 none), then a
    straight exit without end. ``s`` is the arc length from ``start`` (negative behind it)."""

    name: str
    start: tuple[float, float]
    heading: float
    entry: float
    radius: float
    turn: float

    def __post_init__(self):
        if not (self.entry >= 0 and self.radius > 0 and abs(self.turn) <= np.pi):
            raise ValueError(f"route {self.name!r}: expected entry >= 0, radius > 0 and |turn| <= "
                             f"pi, got {self.entry}, {self.radius}, {self.turn}")

    @property
    def arc_length(self) -> float:
        return self.radius * abs(self.turn)

    def _pieces(self):
        d0 = np.array([np.cos(self.heading), np.sin(self.heading)])
        p1 = np.asarray(self.start, float) + self.entry * d0
        side = 1.0 if self.turn >= 0 else -1.0
        centre = p1 + side * self.radius * np.array([-d0[1], d0[0]])
        h2 = self.heading + self.turn
        p2 = centre + _rotate(p1 - centre, self.turn)
        return d0, p1, centre, p2, np.array([np.cos(h2), np.sin(h2)]), side

    def point(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(..., 2)`` and heading ``(...)`` at arc length ``s (...)``."""
        s = np.asarray(s, float)
        d0, p1, centre, p2, d2, side = self._pieces()
        start = np.asarray(self.start, float)
        on_entry = start + np.minimum(s, self.entry)[..., None] * d0
        phi = side * np.clip(s - self.entry, 0.0, self.arc_length) / self.radius
        c, sn = np.cos(phi)[..., None], np.sin(phi)[..., None]
        r = p1 - centre
        on_arc = centre + np.concatenate([c * r[0] - sn * r[1], sn * r[0] + c * r[1]], axis=-1)
        beyond = np.maximum(s - self.entry - self.arc_length, 0.0)[..., None]
        on_exit = p2 + beyond * d2
        seg = np.where(s <= self.entry, 0, np.where(s <= self.entry + self.arc_length, 1, 2))
        pos = np.where((seg == 0)[..., None], on_entry,
                       np.where((seg == 1)[..., None], on_arc, on_exit))
        heading = np.where(seg == 0, self.heading, self.heading + phi)
        return pos, np.mod(heading + np.pi, 2 * np.pi) - np.pi

    def project(self, position) -> np.ndarray:
        """Arc length ``(...)`` of the route's point nearest to ``position (..., 2)``."""
        p = np.asarray(position, float)
        d0, p1, centre, p2, d2, side = self._pieces()
        start = np.asarray(self.start, float)
        s_entry = np.minimum((p - start) @ d0, self.entry)
        rel, ref = p - centre, p1 - centre
        ang = np.arctan2(rel[..., 1], rel[..., 0]) - np.arctan2(ref[1], ref[0])
        ang = side * (np.mod(ang + np.pi, 2 * np.pi) - np.pi)
        s_arc = self.entry + self.radius * np.clip(ang, 0.0, abs(self.turn))
        s_exit = self.entry + self.arc_length + np.maximum((p - p2) @ d2, 0.0)
        cands = np.stack([s_entry, s_arc, s_exit], axis=-1)
        dist = np.linalg.norm(self.point(cands)[0] - p[..., None, :], axis=-1)
        return np.take_along_axis(cands, np.argmin(dist, axis=-1)[..., None], axis=-1)[..., 0]


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


_ENTRY = ROUTE_START - (HALF_WIDTH + KERB_RADIUS)  # the turns start at y = W + R
ROUTES = {
    "straight": Route("straight", (-CENTRE, ROUTE_START), -np.pi / 2, _ENTRY, 1.0, 0.0),
    "left": Route("left", (-CENTRE, ROUTE_START), -np.pi / 2, _ENTRY,
                  HALF_WIDTH + KERB_RADIUS + CENTRE, np.pi / 2),
    "right": Route("right", (-CENTRE, ROUTE_START), -np.pi / 2, _ENTRY,
                   HALF_WIDTH + KERB_RADIUS - CENTRE, -np.pi / 2),
}
EGO_ROUTE = Route("ego", (CENTRE, -ROUTE_START), np.pi / 2, 2 * ROUTE_START, 1.0, 0.0)


# --- margins ---------------------------------------------------------------------------------

def _discs(state4: np.ndarray) -> np.ndarray:
    """Disc centres ``(..., 3, 2)`` of a car ``[x, y, v, psi]``."""
    off = np.asarray(DISC_OFFSETS)
    psi = state4[..., 3:4]
    return np.stack([state4[..., 0:1] + off * np.cos(psi),
                     state4[..., 1:2] + off * np.sin(psi)], axis=-1)


def road_distance(position: np.ndarray) -> np.ndarray:
    """Signed distance ``(...)`` of ``position (..., 2)`` to the off-road blocks (> 0 on the
    road), exact (see the module docstring)."""
    x, y = position[..., 0], position[..., 1]
    out = None
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            a = KERB_RADIUS - (sx * x - HALF_WIDTH)
            b = KERB_RADIUS - (sy * y - HALF_WIDTH)
            sd = np.hypot(np.maximum(a, 0.0), np.maximum(b, 0.0)) + np.minimum(
                np.maximum(a, b), 0.0)
            d = sd - KERB_RADIUS
            out = d if out is None else np.minimum(out, d)
    return out


MARGIN_VARIANTS = ("own-lane",)


@dataclass(frozen=True)
class IntersectionMargins:
    """Failure (road, collision) and target margins of intersection-neural (module docstring).

    ``own_lane``: a stricter failure set for training a value (``variant("own-lane")``, the
    trainer's ``GameConfig.failure_variant``): a third term ``"lane"``, the smallest x of the
    ego's discs minus their radius, so the ego's footprint must stay east of the centre line x = 0
    (its own lane; it drives straight north). Its failure is the minimum of the scenario's and
    that term, never above the scenario's: a value trained for it is conservative on the
    scenario. Why: the scenario's road term alone is largest on the centre line (2.5 m against
    0.7 m in the lane centre), so an avoid value rewards driving there, where an oncoming car in
    its lane is inside the collision radius (docs/intersection.md, part 8)."""

    target_y: float = TARGET_Y
    own_lane: bool = False

    def variant(self, name: str) -> IntersectionMargins:
        """The margins of a named stricter failure set (``MARGIN_VARIANTS``)."""
        if name != "own-lane":
            raise ValueError(f"failure variant: expected one of {MARGIN_VARIANTS} on {NAME}, "
                             f"got {name!r}")
        from dataclasses import replace

        return replace(self, own_lane=True)

    def failure_terms(self, state: np.ndarray) -> dict[str, np.ndarray]:
        ego, opp = _discs(state[..., 0:4]), _discs(state[..., 4:8])
        road = road_distance(ego).min(axis=-1) - DISC_RADIUS
        gaps = np.linalg.norm(ego[..., :, None, :] - opp[..., None, :, :], axis=-1)
        collision = gaps.min(axis=(-2, -1)) - 2.0 * DISC_RADIUS
        terms = {"road": road, "collision": collision}
        if self.own_lane:
            terms["lane"] = ego[..., 0].min(axis=-1) - DISC_RADIUS
        return terms

    def failure(self, state: np.ndarray) -> np.ndarray:
        terms = self.failure_terms(state)
        out = np.minimum(terms["road"], terms["collision"])
        return out if "lane" not in terms else np.minimum(out, terms["lane"])

    def target(self, state: np.ndarray) -> np.ndarray:
        return state[..., 1] - self.target_y


# --- learning dynamics -----------------------------------------------------------------------

def mode_layout(num_modes: int = DEFAULT_NUM_MODES) -> ModeLayout:
    return ModeLayout(num_modes=num_modes, history=HISTORY_STEPS, state_dim=8, action_dim=2)


def mode_space(num_modes: int = DEFAULT_NUM_MODES) -> HypothesisSpace:
    """The scenario's hypothesis space for ``num_modes`` modes (what an updater's ``space`` must
    equal)."""
    car = vehicle()
    return make_mode_space(mode_layout(num_modes), tuple(car.control_lower.tolist()),
                           tuple(car.control_upper.tolist()), MODE_HALF_WIDTH, MODE_THRESHOLD)


def _kinematic_updater(num_modes: int) -> TrajectoryModeUpdater:
    layout = mode_layout(num_modes)
    return TrajectoryModeUpdater(
        space=mode_space(num_modes), layout=layout, vehicle=vehicle(),
        predictor=ConstantTurnRatePredictor(num_modes=num_modes, dt=vehicle().dt),
        tracker=ProportionalTracker(vehicle()))


def _draw_default(updater: BeliefUpdater, layout: ModeLayout, car: Bicycle4D):
    # a partial of a module-level function, not a closure: the scenario must pickle for
    # process workers (compare / calibrate-shield / table3 --workers N)
    return functools.partial(_draw_default_states, updater, layout, car)


def _draw_default_states(updater: BeliefUpdater, layout: ModeLayout, car: Bicycle4D,
                         rng: np.random.Generator, k: int):
    def noise(width):
        return rng.uniform(-width, width, k)

    x0 = np.stack([
        CENTRE + noise(0.3), rng.uniform(-40.0, -20.0, k), rng.uniform(5.0, 10.0, k),
        np.pi / 2 + noise(0.05),
        -CENTRE + noise(0.3), rng.uniform(20.0, 40.0, k), rng.uniform(5.0, 10.0, k),
        -np.pi / 2 + noise(0.05)], axis=-1)
    back = np.arange(layout.history, 0, -1) * car.dt  # x_{-11} .. x_{-1}: 1.1 .. 0.1 s ago
    frames = np.repeat(x0[:, None, :], layout.history, axis=1)
    for i in (0, 4):
        frames[..., i] -= back * x0[:, None, i + 2] * np.cos(x0[:, None, i + 3])
        frames[..., i + 1] -= back * x0[:, None, i + 2] * np.sin(x0[:, None, i + 3])
    return x0, initial_belief(updater, layout, frames, np.zeros((k, 2)))


def free(**options) -> Scenario:
    """``intersection-neural-free``: ``make(lane_discipline=False, **options)``."""
    return make(lane_discipline=False, **options)


def _ego_position(x: np.ndarray) -> np.ndarray:
    return x[..., 0:2]


def _opponent_position(x: np.ndarray) -> np.ndarray:
    return x[..., 4:6]


def lane_discipline() -> RouteCorridorSet:
    """The opponent's admissible steering under lane discipline (module docstring): its
    footprint's axis stays within ``LANE / 2 - 0.9`` m of the centreline of one of its routes."""
    car = vehicle()
    return RouteCorridorSet(
        routes=tuple(ROUTES.values()), half_width=CENTRE - 0.9, axis_offsets=DISC_OFFSETS,
        wheelbase=car.wheelbase, dt=car.dt, control_lower=tuple(car.control_lower.tolist()),
        control_upper=tuple(car.control_upper.tolist()), speed_max=float(car.speed_bounds[1]))


def make(*, updater: BeliefUpdater | None = None, num_modes: int | None = None,
         time_limit_s: float = 15.0, lane_discipline: bool = True) -> Scenario:
    """``updater``: the learning dynamics (default: the kinematic constant turn-rate predictor
    with ``num_modes`` modes, 6 unless given); its ``space`` must be ``mode_space(K)``.
    ``lane_discipline``: the inferred bound is intersected with the steering that keeps the
    opponent in its routes' corridors (``intersection-neural``, the default); False gives the
    mode boxes alone (``intersection-neural-free``, the game before that decision)."""
    if updater is None:
        updater = _kinematic_updater(DEFAULT_NUM_MODES if num_modes is None else num_modes)
    space = getattr(updater, "space", None)
    if not isinstance(space, HypothesisSpace) or not callable(getattr(updater, "update", None)):
        raise TypeError(f"updater: expected a BeliefUpdater (a .space HypothesisSpace and an "
                        f".update method), got {type(updater).__name__}")
    k = space.families[0].size
    if num_modes is not None and num_modes != k:
        raise ValueError(f"num_modes: expected the updater's {k} modes, got {num_modes}")
    if space != mode_space(k):
        raise ValueError(f"updater: expected the space of {NAME} with {k} modes "
                         f"(games.scenarios.intersection.mode_space({k})), got another space")
    car = vehicle()
    layout = mode_layout(k)
    physical = CrossingDynamics(car, vehicle())
    if lane_discipline:
        space = space.with_admissible(globals()["lane_discipline"]())
    game = JointDynamics(physical, space, updater)
    dists = {"default": InitialDistribution(
        "default", "ego x=1.875+U(-0.3,0.3), y~U[-40,-20], v~U[5,10], psi=pi/2+U(-0.05,0.05); "
        "opponent x=-1.875+U(-0.3,0.3), y~U[20,40], v~U[5,10], psi=-pi/2+U(-0.05,0.05); 1 s "
        "of straight constant-speed history; belief from the updater",
        _draw_default(updater, layout, car))}
    names = tuple(f"ego_{n}" for n in car.state_names) + tuple(
        f"opp_{n}" for n in car.state_names) + space.belief_names()
    return Scenario(
        name=NAME if lane_discipline else FREE_NAME,
        description="Paper's third case: ego crossing an intersection vs an oncoming car that "
                    "may go straight, turn left across, turn right, yield or stop; the belief "
                    "is a trajectory predictor's K modes (implicit learning dynamics).",
        game=game,
        margins=IntersectionMargins(),
        initial_distributions=dists,
        default_distribution="default",
        time_limit_s=time_limit_s,
        lane_y=CENTRE,
        target_speed=8.0,
        observation_names=names,
        observation_belief_index=tuple(range(space.belief_dim)),
        ego_position=_ego_position,
        opponent_position=_opponent_position,
        opponent_goals=(),
        opponent_noise=(),
        notes=("lane_y is the ego's lane centre x (it drives north)",),
    )

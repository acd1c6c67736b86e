"""Lane discipline: the steering that keeps a driver inside the corridor of one of its routes.

A state-dependent control set (``RouteCorridorSet``) for ``HypothesisSpace.admissible``: the
inference hypothesis "the driver follows one of the predictor's modes, within +- (2 m/s^2,
0.1 rad)" is sharpened by "and it stays inside the corridor of one of its possible routes", i.e.
its lane outside the intersection and the swept band of its route inside it. Acceleration is not
restricted; steering is restricted to an interval ``[delta_lo(x), delta_hi(x)]``.

Corridor
--------
Route r's corridor: the points whose lateral offset from r's centreline is at most
``half_width`` on either side. The driver is *in* the corridor when its footprint axis points
(``axis_offsets`` ahead of the rear axle: the disc centres) are. ``half_width = LANE / 2 - 0.9``
(0.975 m) keeps the body of a car parallel to its lane inside the lane. The corridor of the
driver is the union over its routes (straight, left, right): on its approach all three coincide
(its own lane), inside the intersection they fan out (the left turn crosses the ego's lane there,
the conflict the scenario is about), after it each is its exit lane. No route's corridor contains
the ego's lane outside the intersection.

Viability (why a steering interval keeps the driver inside)
-------------------------------------------------------------
Return manoeuvre: full counter-steering (``return_steering``, the physical 0.5 rad: turning
radius R0 = L / tan 0.5 = 4.9 m). Under it the axis point d ahead of the rear axle moves on a
circle of radius ``R_d = hypot(R0, d)`` about the turn's centre, and its velocity points
``atan(d / R0)`` away from the car's heading, towards the turn, from the first instant. Each
point is measured in route r's frame at its own nearest route point (lateral offset e, positive
to the left of the route's direction; heading error psi of the car against the route's tangent
there). Turning back to the right from a point whose velocity heads left by
``psi_v = max(psi - atan(d / R0), 0)`` carries it at most ``R (1 - cos psi_v)`` further left,
with ``R = 1 / (1 / R_d - kappa_route)`` the radius relative to the route's curvature (the
circle's excursion in the route's curvilinear frame, kappa_route = 1 / radius on the arcs, 0 on
the straights; the outer side of a bend is the harder one, used for both). So

    reach_left(d) = e + R (1 - cos psi_v),        reach_right(d) the same mirrored,

and the *slack* of r is ``half_width - max_d max(reach_left, reach_right)`` (-inf when some
|psi| > pi/2): >= 0 means the return keeps the axis inside r's corridor.

One step with constant steering delta moves the rear axle along the exact circle of curvature
``tan(delta) / L`` by the step's distance s (the model's path, whatever the speed profile), and s
lies in ``[s_min, s_max]`` over the acceleration box. ``delta_hi`` is the largest steering whose
next pose keeps the left slack >= 0 at s_min and s_max (it shrinks as delta grows: a grid of
``grid`` steerings over [-0.5, 0.5], then ``iterations`` bisections of the bracket where it
changes sign, all batched; resolution 0.1 / 2^6 rad, always on the safe side); ``delta_lo`` the
smallest that keeps the right slack >= 0. The interval of the route with the largest slack now
is used, computed for that route only (a subset of the union of the routes' intervals: sound,
and one box instead of a union). A state from which even full counter-steering cannot keep a
margin gets the one-point interval of full counter-steering on that side; the set is never
empty. The invariance (a driver whose every action lies in the set stays in the union of
corridors) is tested with random in-set actions through the vehicle model
(``tests/test_lane_discipline.py``); it holds to the model's RK4 error, not by proof.

Computation
-----------
``RouteCorridorSet.reference_box`` is the definition above in numpy, batched (8-17 ms per
call at batch 1, 81 ms at 256 on one shared core); ``box`` runs the same arithmetic row by row in a
numba kernel (``lane_discipline_compiled``, imported on the first call, so ``import games``
stays free of numba; 0.04 ms at batch 1, 8 ms at 256) and falls back to the reference
without numba or with ``compiled=False``. The two give bit-identical intervals (tested with
Hypothesis and on episodes; ``lane_discipline_compiled`` says why that is robust).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["RouteCorridorSet"]


@dataclass(frozen=True)
class RouteCorridorSet:
    """Steering interval that keeps the driver at ``state[..., pose_index]`` (x, y, v, psi) inside
    the corridor of one of ``routes`` (module docstring); acceleration in its physical range.

    ``routes``: objects with ``point(s) -> (position, heading)``, ``project(position) -> s``,
    ``radius`` and ``turn`` (``games.scenarios.intersection.Route``). ``compiled``: compute
    ``box`` with the numba kernel (default; used where numba is available and every route is
    exactly a ``Route``, whose geometry the kernel encodes) or with ``reference_box``; it does
    not change the set (and is not part of equality)."""

    routes: tuple
    half_width: float
    axis_offsets: tuple[float, ...]
    wheelbase: float
    dt: float
    control_lower: tuple[float, float]
    control_upper: tuple[float, float]
    speed_max: float
    return_steering: float = 0.5
    pose_index: tuple[int, int, int, int] = (4, 5, 6, 7)
    grid: int = 11
    iterations: int = 6
    compiled: bool = field(default=True, compare=False)
    _cache: dict = field(default_factory=dict, init=False, compare=False, repr=False, hash=False)

    def __post_init__(self):
        if not self.routes:
            raise ValueError("routes: expected at least one route, got none")
        if not (self.half_width > 0 and self.wheelbase > 0 and self.dt > 0):
            raise ValueError(f"expected half_width, wheelbase and dt > 0, got {self.half_width}, "
                             f"{self.wheelbase}, {self.dt}")
        r0 = self.wheelbase / np.tan(self.return_steering)
        kappa = 1.0 / np.hypot(r0, max(abs(d) for d in self.axis_offsets))
        for r in self.routes:
            if not kappa > self._route_curvature(r):
                raise ValueError(f"return_steering: expected a curvature above route "
                                 f"{r.name!r}'s {self._route_curvature(r):.3g}, got {kappa:.3g}")

    @staticmethod
    def _route_curvature(route) -> float:
        return 0.0 if route.turn == 0 else 1.0 / route.radius

    # --- the route frame and the slack -------------------------------------------------------
    def frame(self, route, position, heading):
        """``(e, psi)``: lateral offset (left +) and heading error against ``route``."""
        s = route.project(position)
        p_r, h_r = route.point(s)
        d = position - p_r
        e = -np.sin(h_r) * d[..., 0] + np.cos(h_r) * d[..., 1]
        psi = np.mod(heading - h_r + np.pi, 2 * np.pi) - np.pi
        return e, psi

    def slacks(self, route, position, heading):
        """``(left, right)`` slack of ``route``'s corridor (>= 0: viable), ``(...)`` each: the
        smallest over the axis points of ``half_width - reach`` (module docstring)."""
        kappa0 = np.tan(self.return_steering) / self.wheelbase
        k_route = self._route_curvature(route)
        c, sn = np.cos(heading)[..., None], np.sin(heading)[..., None]
        off = np.asarray(self.axis_offsets, float)
        points = np.stack([position[..., 0:1] + off * c, position[..., 1:2] + off * sn], axis=-1)
        e, psi = self.frame(route, points, heading[..., None])
        turn = np.arctan2(off, 1.0 / kappa0)  # the point's velocity turns by this at once
        radius = 1.0 / (1.0 / np.hypot(1.0 / kappa0, off) - k_route)
        bad = np.any(np.abs(psi) > np.pi / 2, axis=-1)
        left_psi, right_psi = np.maximum(psi - turn, 0.0), np.maximum(-psi - turn, 0.0)
        left = self.half_width - (e + radius * (1.0 - np.cos(left_psi)))
        right = self.half_width - (-e + radius * (1.0 - np.cos(right_psi)))
        return (np.where(bad, -np.inf, left.min(axis=-1)),
                np.where(bad, -np.inf, right.min(axis=-1)))

    def slack(self, state: np.ndarray) -> np.ndarray:
        """The largest slack over the routes ``(...)``: >= 0 inside the union of corridors with
        a return manoeuvre left."""
        pos, psi = self._pose(state)[0:2]
        out = None
        for r in self.routes:
            lft, rgt = self.slacks(r, pos, psi)
            s = np.minimum(lft, rgt)
            out = s if out is None else np.maximum(out, s)
        return out

    # --- one step ----------------------------------------------------------------------------
    def _pose(self, state):
        x, y, v, psi = (state[..., i] for i in self.pose_index)
        return np.stack([x, y], axis=-1), psi, v

    def _distances(self, v):
        """``[s_min, s_max]`` (2, ...): the step's distance over the acceleration box
        (speed clipped to [0, speed_max] within the step)."""
        def dist(a):
            t_hit = np.where(a < 0, v / np.maximum(-a, 1e-12),
                             np.where(a > 0, (self.speed_max - v) / np.maximum(a, 1e-12), np.inf))
            t = np.clip(t_hit, 0.0, self.dt)
            return v * t + 0.5 * a * t * t + (v + a * t) * (self.dt - t)
        s_min, s_max = dist(self.control_lower[0]), dist(self.control_upper[0])
        return np.stack([s_min, s_max])

    @staticmethod
    def _arc(position, heading, delta, s, wheelbase):
        kappa = np.tan(delta) / wheelbase
        x = kappa * s
        small = np.abs(x) < 1e-9
        safe = np.where(small, 1.0, x)
        fwd = np.where(small, s, s * np.sin(x) / safe)
        lat = np.where(small, 0.5 * s * x, s * (1.0 - np.cos(x)) / safe)
        c, sn = np.cos(heading), np.sin(heading)
        nxt = np.stack([position[..., 0] + fwd * c - lat * sn,
                        position[..., 1] + fwd * sn + lat * c], axis=-1)
        return nxt, heading + x

    def _next_slacks(self, route, position, heading, dists, delta):
        """``(left, right)`` slack after one step of steering ``delta (..., G)``, the worst over
        the distances ``dists (2, ...)``: ``(..., G)`` each."""
        p = position[..., None, None, :]
        h = heading[..., None, None]
        s = np.moveaxis(dists, 0, -1)[..., None, :]
        p1, h1 = self._arc(p, h, delta[..., None], s, self.wheelbase)
        left, right = self.slacks(route, p1, h1)
        return left.min(axis=-1), right.min(axis=-1)

    def _interval(self, route, position, heading, dists):
        """``(delta_lo, delta_hi)`` of one route: a grid of ``grid`` steerings, then
        ``iterations`` bisections of the bracket where each side's slack changes sign."""
        lo_d = max(-self.return_steering, self.control_lower[1])
        hi_d = min(self.return_steering, self.control_upper[1])
        grid = np.linspace(lo_d, hi_d, self.grid)
        shape = heading.shape
        left, right = self._next_slacks(route, position, heading, dists,
                                        np.broadcast_to(grid, shape + grid.shape))
        ok_l, ok_r = left >= 0, right >= 0
        g = self.grid
        # hi: ok_l holds below it (F_left grows with delta); first failing grid point
        k_hi = np.where(ok_l.all(axis=-1), g, np.argmin(ok_l, axis=-1))
        # lo: ok_r holds above it; last failing grid point
        k_lo = np.where(ok_r.all(axis=-1), -1, g - 1 - np.argmin(ok_r[..., ::-1], axis=-1))
        good = np.stack([grid[np.clip(k_hi - 1, 0, g - 1)], grid[np.clip(k_lo + 1, 0, g - 1)]],
                        axis=-1)
        bad = np.stack([grid[np.clip(k_hi, 0, g - 1)], grid[np.clip(k_lo, 0, g - 1)]], axis=-1)
        refine = np.stack([(k_hi > 0) & (k_hi < g), (k_lo >= 0) & (k_lo < g - 1)], axis=-1)
        for _ in range(self.iterations):
            mid = 0.5 * (good + bad)
            left, right = self._next_slacks(route, position, heading, dists, mid)
            ok = np.stack([left[..., 0], right[..., 1]], axis=-1) >= 0
            good = np.where(refine & ok, mid, good)
            bad = np.where(refine & ~ok, mid, bad)
        # all grid points fine: no limit on that side; none: full counter-steering (k = 0 / g-1)
        hi = np.where(k_hi == g, hi_d, good[..., 0])
        lo = np.where(k_lo == -1, lo_d, good[..., 1])
        return lo, hi

    def box(self, state: np.ndarray, belief: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` ``(..., 2)``: the acceleration box and the steering interval of the
        route with the largest slack now (computed for that route only; the last call's result
        is reused for the same states, as the simulator, the opponent and the violation monitor
        ask for the bound of one state in turn).

        Computed by the compiled kernel (``lane_discipline_compiled``, numba, imported on the
        first call) where numba is available and ``compiled`` is True, else by
        ``reference_box``; the two give the same intervals (tested)."""
        state = np.asarray(state, float)
        if state.ndim == 0 or state.shape[-1] <= max(self.pose_index):
            raise ValueError(f"state: expected shape (..., n) with n > {max(self.pose_index)} "
                             f"(pose at {self.pose_index}), got {state.shape}")
        key = (state.shape, state.tobytes())
        if self._cache.get("key") == key:
            lower, upper = self._cache["value"]
            return lower.copy(), upper.copy()
        program = self._program() if self.compiled else None
        if program is None:
            lower, upper = self.reference_box(state)
        else:
            from .lane_discipline_compiled import steering_intervals

            pose = np.ascontiguousarray(state[..., list(self.pose_index)].reshape(-1, 4))
            steer = steering_intervals(program, pose).reshape(state.shape[:-1] + (2,))
            shape = state.shape[:-1]
            lower = np.stack([np.full(shape, float(self.control_lower[0])), steer[..., 0]],
                             axis=-1)
            upper = np.stack([np.full(shape, float(self.control_upper[0])), steer[..., 1]],
                             axis=-1)
        self._cache.update(key=key, value=(lower.copy(), upper.copy()))
        return lower, upper

    def _program(self):
        """The compiled kernel's arrays (built once), or None without numba or for routes
        other than ``Route`` (the kernel encodes that class's geometry)."""
        if "program" not in self._cache:
            from . import lane_discipline_compiled as compiled
            from .intersection import Route

            supported = compiled.HAVE_NUMBA and all(type(r) is Route for r in self.routes)
            self._cache["program"] = compiled.corridor_program(self) if supported else None
        return self._cache["program"]

    def reference_box(self, state: np.ndarray, belief: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """``box`` in numpy, batched over the states (the definition the compiled kernel
        follows; no cache): 8-17 ms per call at batch 1 (docs/intersection.md)."""
        state = np.asarray(state, float)
        position, heading, v = self._pose(state)
        dists = self._distances(v)
        slack = np.stack([np.minimum(*self.slacks(r, position, heading)) for r in self.routes])
        best = np.argmax(slack, axis=0)
        d_lo = np.full(heading.shape, float(self.control_lower[1]))
        d_hi = np.full(heading.shape, float(self.control_upper[1]))
        for i, r in enumerate(self.routes):
            rows = best == i
            if not np.any(rows):
                continue
            lo, hi = self._interval(r, position[rows], heading[rows], dists[:, rows])
            cross = lo > hi  # both edges bind: the middle
            d_lo[rows] = np.where(cross, 0.5 * (lo + hi), lo)
            d_hi[rows] = np.where(cross, 0.5 * (lo + hi), hi)
        shape = heading.shape
        lower = np.stack([np.full(shape, self.control_lower[0]), d_lo], axis=-1)
        upper = np.stack([np.full(shape, self.control_upper[0]), d_hi], axis=-1)
        return lower, upper

    def centre(self, state: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        lo, hi = self.box(state, belief)
        return 0.5 * (lo + hi)

"""Mode beliefs: the learning dynamics of a multi-modal trajectory predictor (paper section 4.3).

A trajectory predictor reads the last H physical states and returns K modes of the opponent's
future (mean positions) with weights. The robot's belief is those K modes, each reduced to the
nominal action that follows it, plus the history the next prediction needs.

Layout (``ModeLayout``: K modes, H frames of the n-D physical state, m-D opponent action)::

    belief = [w_1 .. w_K | u_1 .. u_K (m each) | x_{t-H+1} .. x_{t-1} (n each, oldest first)]

The weights are one hypothesis family (``"mode"``, on the simplex); the nominal actions and the
past states are *belief parameters* (``HypothesisSpace.parameter_names``): not probabilities,
checked for finiteness only. The current state x_t is the physical state, so the H frames of a
prediction are the H - 1 past ones of the belief and x_t. Keeping the history in the belief makes
the update a function of (b, x, u_o) as the updater protocol has it, batched like any other belief,
frozen with the trial by the simulator, and saved with the joint state.

Update (``TrajectoryModeUpdater.update(b_t, x_t, u_o_t)``, exactly once per step)::

    frames    = [past frames of b_t, x_t]            H frames
    P, w      = predictor.predict(frames)            P (N, K, T, 2): opponent positions at
                                                     t+1 .. t+T; w (N, K) on the simplex
    x_o'      = opponent.step(x_o_t, u_o_t)          the opponent at t+1 (exact; the ego's
                                                     action is not needed)
    u_k       = tracker(x_o', P[:, k, 1:])           the action at t+1 that follows mode k
    b_{t+1}   = [w, u, frames[1:]]

Inferred bound (``make_mode_space``): mode k's set is the box ``u_k +- half_width`` (the paper:
(2 m/s^2, 0.1 rad)) intersected with the opponent's physical box; the plausible modes are those
with ``w_k >= threshold`` (the paper's 0.05 mode-weight mask); the bound is their union and the
projection onto it is ``games.hypotheses.project_onto_union`` (exact nearest point). If no
weight reaches the threshold the bound relaxes to the physical box (``HypothesisSpace``); the
nominal actions are clipped into the physical box, so a mode's set is never empty.

Proportional tracker (``ProportionalTracker``), from the opponent's state (p, v, psi) and a mode's
mean path P (positions at 0.1, 0.2, ... s ahead)::

    d     = arc length of P over the next tau = n dt seconds (from p)
    a     = (2 / tau) (d / tau - v)                 (the constant acceleration that covers d in tau)
    q     = first point of P whose arc length from p is >= max(l_min, v t_la)   (3 m, 0.7 s)
    delta = atan(2 L sin(alpha) / |q - p|)          (pure pursuit; alpha = bearing of q)

both clipped to the physical box. Pure pursuit is exact on a circle (delta = atan(L / r) for any
look-ahead), so a driver that follows a circular lane is tracked exactly whatever its own
look-ahead.

Kinematic predictors (``constant_velocity_path``, ``constant_turn_rate_path``) are the baselines
of the predictor's evaluation, and ``ConstantTurnRatePredictor`` is the default learning dynamics
of a scenario without a trained predictor (one mode with weight 1, the others copies of it with
weight 0, i.e. masked).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .dynamics import Bicycle4D
from .hypotheses import BeliefBoxSet, Hypothesis, HypothesisFamily, HypothesisSpace

__all__ = [
    "ModeLayout", "TrajectoryPredictor", "ProportionalTracker", "TrajectoryModeUpdater",
    "ConstantTurnRatePredictor", "make_mode_space", "initial_belief", "constant_velocity_path",
    "constant_turn_rate_path",
]


@dataclass(frozen=True)
class ModeLayout:
    """Where the weights, nominal actions and past states sit in the belief (module docstring).

    ``opponent_offset``: index of the opponent's ``[x, y, v, psi]`` in the physical state.
    """

    num_modes: int
    history: int
    state_dim: int
    action_dim: int = 2
    opponent_offset: int = 4

    def __post_init__(self):
        if self.num_modes < 1 or self.history < 1 or self.action_dim < 1:
            raise ValueError(f"expected num_modes, history, action_dim >= 1, got "
                             f"{self.num_modes}, {self.history}, {self.action_dim}")
        if not 0 <= self.opponent_offset <= self.state_dim - 4:
            raise ValueError(f"opponent_offset: expected in [0, {self.state_dim - 4}], got "
                             f"{self.opponent_offset}")

    @property
    def weights(self) -> slice:
        return slice(0, self.num_modes)

    @property
    def nominal(self) -> slice:
        return slice(self.num_modes, self.num_modes * (1 + self.action_dim))

    @property
    def past(self) -> slice:
        start = self.nominal.stop
        return slice(start, start + (self.history - 1) * self.state_dim)

    @property
    def belief_dim(self) -> int:
        return self.past.stop

    def parameter_names(self, state_names: tuple[str, ...] | None = None) -> tuple[str, ...]:
        names = state_names or tuple(f"x{i}" for i in range(self.state_dim))
        nominal = tuple(f"u_mode[{k + 1}][{j}]" for k in range(self.num_modes)
                        for j in range(self.action_dim))
        past = tuple(f"past[t-{self.history - 1 - i}][{n}]" for i in range(self.history - 1)
                     for n in names)
        return nominal + past

    def pack(self, weights: np.ndarray, nominal: np.ndarray, past: np.ndarray) -> np.ndarray:
        """``weights (..., K)``, ``nominal (..., K, m)``, ``past (..., H-1, n)`` -> belief."""
        batch = weights.shape[:-1]
        return np.concatenate([weights, nominal.reshape(batch + (-1,)),
                               past.reshape(batch + (-1,))], axis=-1)

    def unpack(self, belief: np.ndarray):
        """belief -> ``(weights (..., K), nominal (..., K, m), past (..., H-1, n))``."""
        batch = belief.shape[:-1]
        return (belief[..., self.weights],
                belief[..., self.nominal].reshape(batch + (self.num_modes, self.action_dim)),
                belief[..., self.past].reshape(batch + (self.history - 1, self.state_dim)))

    def frames(self, belief: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The H frames ``(..., H, n)`` of a prediction at ``state`` (past ones, then state)."""
        return np.concatenate([self.unpack(belief)[2], state[..., None, :]], axis=-2)


def make_mode_space(layout: ModeLayout, full_lower: tuple[float, ...],
                    full_upper: tuple[float, ...], half_width: tuple[float, ...],
                    threshold: float, state_names: tuple[str, ...] | None = None
                    ) -> HypothesisSpace:
    """One family ``"mode"`` of K belief boxes ``u_k +- half_width`` (module docstring). Its
    ``sigma`` / ``observed_axes`` are unused (no Bayesian likelihood reads this family)."""
    k, m = layout.num_modes, layout.action_dim
    hyps = tuple(
        Hypothesis(f"m{i + 1}", BeliefBoxSet(tuple(range(k + m * i, k + m * (i + 1))),
                                             tuple(float(w) for w in half_width)))
        for i in range(k))
    family = HypothesisFamily("mode", hyps, threshold=float(threshold), sigma=1.0,
                              observed_axes=tuple(range(m)))
    return HypothesisSpace((family,), tuple(full_lower), tuple(full_upper),
                           layout.parameter_names(state_names))


@runtime_checkable
class TrajectoryPredictor(Protocol):
    """Reads ``frames (N, H, n)`` (oldest first, physical layout) and returns the opponent's
    modes: mean positions ``(N, K, T, 2)`` at 0.1 s, 0.2 s, ... after the last frame and weights
    ``(N, K)`` on the simplex."""

    num_modes: int

    def predict(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class ProportionalTracker:
    """Nominal action that follows a mean path (module docstring)."""

    vehicle: Bicycle4D
    speed_horizon_steps: int = 10
    lookahead_time: float = 0.7
    min_lookahead: float = 3.0

    def __post_init__(self):
        if self.speed_horizon_steps < 1 or self.lookahead_time < 0 or self.min_lookahead <= 0:
            raise ValueError(f"expected speed_horizon_steps >= 1, lookahead_time >= 0, "
                             f"min_lookahead > 0, got {self.speed_horizon_steps}, "
                             f"{self.lookahead_time}, {self.min_lookahead}")

    def nominal(self, state: np.ndarray, path: np.ndarray) -> np.ndarray:
        """``state (..., 4)`` = [x, y, v, psi], ``path (..., K, T, 2)`` -> ``(..., K, 2)``."""
        car = self.vehicle
        n = min(self.speed_horizon_steps, path.shape[-2])
        tau = n * car.dt
        p = state[..., None, None, 0:2]
        v, psi = state[..., None, 2], state[..., None, 3]
        steps = np.diff(np.concatenate([np.broadcast_to(p, path[..., :1, :].shape), path],
                                       axis=-2), axis=-2)
        arc = np.cumsum(np.linalg.norm(steps, axis=-1), axis=-1)  # (..., K, T)
        accel = (2.0 / tau) * (arc[..., n - 1] / tau - v)
        look = np.maximum(self.min_lookahead, v * self.lookahead_time)
        reached = arc >= look[..., None]
        idx = np.where(np.any(reached, axis=-1), np.argmax(reached, axis=-1), arc.shape[-1] - 1)
        q = np.take_along_axis(path, idx[..., None, None], axis=-2)[..., 0, :]
        rel = q - p[..., 0, :]
        c, s = np.cos(psi), np.sin(psi)
        lateral = -s * rel[..., 0] + c * rel[..., 1]
        dist2 = np.sum(rel * rel, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            steer = np.where(dist2 > 0.25, np.arctan(2.0 * car.wheelbase * lateral / dist2), 0.0)
        out = np.stack([accel, steer], axis=-1)
        return np.clip(out, car.control_lower, car.control_upper)


@dataclass(frozen=True)
class TrajectoryModeUpdater:
    """The mode-belief learning dynamics around any ``TrajectoryPredictor`` (module docstring);
    implements ``games.belief.BeliefUpdater``."""

    space: HypothesisSpace
    layout: ModeLayout
    vehicle: Bicycle4D
    predictor: TrajectoryPredictor
    tracker: ProportionalTracker = field(default=None)

    def __post_init__(self):
        if self.tracker is None:
            object.__setattr__(self, "tracker", ProportionalTracker(self.vehicle))
        if self.space.belief_dim != self.layout.belief_dim:
            raise ValueError(f"space: expected belief_dim {self.layout.belief_dim} (the layout's), "
                             f"got {self.space.belief_dim}")
        if getattr(self.predictor, "num_modes", None) != self.layout.num_modes:
            raise ValueError(f"predictor: expected {self.layout.num_modes} modes, got "
                             f"{getattr(self.predictor, 'num_modes', None)}")

    def predict(self, belief: np.ndarray, state: np.ndarray):
        """The predictor's modes at ``state`` with the belief's history: ``(P, w)``."""
        frames = self.layout.frames(belief, state)
        batch = frames.shape[:-2]
        flat = frames.reshape((-1,) + frames.shape[-2:])
        means, weights = self.predictor.predict(flat)
        return (means.reshape(batch + means.shape[1:]), weights.reshape(batch + weights.shape[1:]))

    def update(self, belief: np.ndarray, state: np.ndarray,
               opponent_action: np.ndarray) -> np.ndarray:
        lay = self.layout
        batch = np.broadcast_shapes(belief.shape[:-1], state.shape[:-1],
                                    opponent_action.shape[:-1])
        belief = np.broadcast_to(belief, batch + belief.shape[-1:])
        state = np.broadcast_to(state, batch + state.shape[-1:])
        means, weights = self.predict(belief, state)
        opp = state[..., lay.opponent_offset:lay.opponent_offset + 4]
        opp_next = self.vehicle.step_unchecked(opp, np.broadcast_to(opponent_action,
                                                                    batch + (2,)))
        nominal = self.tracker.nominal(opp_next, means[..., 1:, :])
        past = lay.frames(belief, state)[..., 1:, :]
        return lay.pack(np.asarray(weights, np.float64), nominal, past)


def initial_belief(updater, layout: ModeLayout, frames: np.ndarray,
                   opponent_action: np.ndarray) -> np.ndarray:
    """The belief at x_0 from the H states ``frames (N, H, n)`` = x_{-H} .. x_{-1} and the
    opponent's action at x_{-1}: one ``updater.update`` from a belief that holds x_{-H} ..
    x_{-2} (its weights uniform, its nominal actions zero: the update does not read them)."""
    n = frames.shape[0]
    prior = layout.pack(np.full((n, layout.num_modes), 1.0 / layout.num_modes),
                        np.zeros((n, layout.num_modes, layout.action_dim)), frames[:, :-1])
    return updater.update(prior, frames[:, -1], opponent_action)


# --- kinematic predictors --------------------------------------------------------------------

def constant_velocity_path(opponent: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """``(N, steps, 2)`` positions of constant speed and heading from ``[x, y, v, psi] (N, 4)``."""
    t = dt * np.arange(1, steps + 1)
    d = opponent[:, None, 2] * t
    return np.stack([opponent[:, None, 0] + d * np.cos(opponent[:, None, 3]),
                     opponent[:, None, 1] + d * np.sin(opponent[:, None, 3])], axis=-1)


def constant_turn_rate_path(previous: np.ndarray, opponent: np.ndarray, steps: int,
                            dt: float) -> np.ndarray:
    """``(N, steps, 2)`` positions at constant speed and yaw rate, the yaw rate from the heading
    change since ``previous`` (the state dt before); straight below 1e-6 rad/s."""
    rate = np.mod(opponent[:, 3] - previous[:, 3] + np.pi, 2 * np.pi) - np.pi
    rate = rate / dt
    t = dt * np.arange(1, steps + 1)
    x, y, v, psi = (opponent[:, None, i] for i in range(4))
    w = rate[:, None]
    straight = np.abs(w) < 1e-6
    w_safe = np.where(straight, 1.0, w)
    turn_x = x + v / w_safe * (np.sin(psi + w * t) - np.sin(psi))
    turn_y = y - v / w_safe * (np.cos(psi + w * t) - np.cos(psi))
    cv = constant_velocity_path(opponent, steps, dt)
    return np.where(straight[..., None], cv, np.stack([turn_x, turn_y], axis=-1))


@dataclass(frozen=True)
class ConstantTurnRatePredictor:
    """A kinematic ``TrajectoryPredictor``: the constant turn-rate and velocity path as mode 1
    (weight 1), modes 2..K copies of it with weight 0."""

    num_modes: int
    dt: float
    horizon: int = 80
    opponent_offset: int = 4

    def predict(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o = self.opponent_offset
        path = constant_turn_rate_path(frames[:, -2, o:o + 4] if frames.shape[1] > 1
                                       else frames[:, -1, o:o + 4], frames[:, -1, o:o + 4],
                                       self.horizon, self.dt)
        means = np.repeat(path[:, None], self.num_modes, axis=1)
        weights = np.zeros((frames.shape[0], self.num_modes))
        weights[:, 0] = 1.0
        return means, weights

"""Opponent (human) models that need no learned policy.

* ``NoisilyRationalHuman``: each trial draws a hidden type and goal; every step the human walks to
  its goal with the discrete LQR gain of a single integrator (python-control ``dlqr``, Q = I,
  R = 6 I, which gives the authors' gain of about 0.4 1/s at dt = 0.1 s), adds bounded uniform
  noise (the authors' half-widths 0.1 / 0.5 m/s), and saturates to its true type's box. It is a
  real human, not projected onto the inferred bound.
* ``RandomInBound``: a uniformly chosen plausible hypothesis box, then a uniform point in it; so it
  always satisfies the inference hypothesis.
* ``ScriptedDeceptiveHuman``: heads for the ego's lane while alternating between the two types'
  typical actions so that the type belief stays ambiguous: when the belief leans pedestrian it
  plays the segway's typical action, and vice versa. Projected onto the inferred bound (a modelled
  opponent).

All draw their randomness from ``games.rng.counter_uniform`` (per trial, per step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from games.hypotheses import BoxSet
from games.joint import JointState
from games.rng import counter_uniform
from games.scenario import Scenario

__all__ = ["NoisilyRationalHuman", "RandomInBound", "ScriptedDeceptiveHuman", "type_boxes"]

STREAM_HIDDEN_TYPE = 11
STREAM_HIDDEN_GOAL = 12
STREAM_HUMAN_NOISE = 13
STREAM_RANDOM_BOX = 14
STREAM_RANDOM_POINT = 15


def type_boxes(scenario: Scenario) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Names and boxes ``(K, m)`` of the scenario's ``type`` family (constant boxes)."""
    families = {f.name: f for f in scenario.hypotheses.families}
    if "type" not in families:
        raise ValueError(f"{scenario.name}: expected a hypothesis family named 'type'")
    fam = families["type"]
    for h in fam.hypotheses:
        if not isinstance(h.control_set, BoxSet):
            raise ValueError(f"type {h.name!r}: expected a constant box")
    lo = np.array([h.control_set.lower for h in fam.hypotheses], dtype=float)
    hi = np.array([h.control_set.upper for h in fam.hypotheses], dtype=float)
    return fam.names, lo, hi


@dataclass
class NoisilyRationalHuman:
    """LQR walk to a hidden goal plus bounded noise, saturated to the hidden type's box."""

    state_cost: float = 1.0
    control_cost: float = 6.0
    noise_half_width: tuple[float, ...] | None = None
    projected: bool = False

    def __post_init__(self):
        if not (self.state_cost > 0 and self.control_cost > 0):
            raise ValueError(f"expected positive LQR weights, got Q={self.state_cost}, "
                             f"R={self.control_cost}")
        self._ready = False

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        import control  # python-control is slow to import; only this model needs it

        opp = scenario.dynamics.opponent
        m = opp.control_dim
        a, b = np.eye(m), opp.dt * np.eye(m)
        gain, _, _ = control.dlqr(a, b, self.state_cost * np.eye(m), self.control_cost * np.eye(m))
        self.gain = np.asarray(gain)
        self._noise = np.asarray(scenario.opponent_noise if self.noise_half_width is None
                                 else self.noise_half_width, dtype=float)
        if self._noise.shape != (m,):
            raise ValueError(f"noise_half_width: expected {m} values, got {self._noise.shape}")
        _, lo, hi = type_boxes(scenario)
        goals = np.asarray(scenario.opponent_goals, dtype=float)
        trials = np.asarray(trials)
        self.hidden_type = np.minimum(
            (counter_uniform(seed, trials, 0, STREAM_HIDDEN_TYPE, 1)[:, 0] * len(lo)).astype(int),
            len(lo) - 1)
        self.hidden_goal = np.minimum(
            (counter_uniform(seed, trials, 0, STREAM_HIDDEN_GOAL, 1)[:, 0] * len(goals))
            .astype(int), len(goals) - 1)
        self._lo, self._hi = lo[self.hidden_type], hi[self.hidden_type]
        self._goal = goals[self.hidden_goal]
        self._split = scenario.dynamics.ego.state_dim
        self._seed, self._trials = seed, trials
        self._ready = True

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        if not self._ready:
            raise RuntimeError("NoisilyRationalHuman.act called before reset")
        position = z.physical[..., self._split:]
        u = -(position - self._goal) @ self.gain.T
        noise = counter_uniform(self._seed, self._trials, step, STREAM_HUMAN_NOISE, u.shape[-1])
        u = u + (2.0 * noise - 1.0) * self._noise
        return np.clip(u, self._lo, self._hi)


@dataclass
class RandomInBound:
    """Uniform within the inferred bound of the current belief."""

    projected: bool = True

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        self._space = scenario.hypotheses
        self._seed, self._trials = seed, np.asarray(trials)

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        bound = self._space.inferred_bound(z.physical, z.belief)
        u_box = counter_uniform(self._seed, self._trials, step, STREAM_RANDOM_BOX, 1)[:, 0]
        u_pt = counter_uniform(self._seed, self._trials, step, STREAM_RANDOM_POINT,
                               self._space.control_dim)
        return bound.sample(u_box, u_pt)


@dataclass
class ScriptedDeceptiveHuman:
    """Heads for the ego's lateral position, alternating type-typical vertical speeds.

    ``pedestrian_speed`` and ``segway_speed`` are the typical |vy| of each type (defaults: the
    authors' likelihood means, 1 and 5 m/s). The pedestrian-typical action moves toward the ego's
    lateral position; the segway-typical action is always downward (a segway cannot move up), so
    a human below the ego alternates between approaching and backing off.
    """

    pedestrian_speed: float = 1.0
    segway_speed: float = 5.0
    projected: bool = True

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        names, _, _ = type_boxes(scenario)
        if set(names) != {"pedestrian", "segway"}:
            raise ValueError(f"ScriptedDeceptiveHuman: expected types pedestrian and segway, got "
                             f"{names}")
        self._ped = names.index("pedestrian")
        self._scenario = scenario
        opp = scenario.dynamics.opponent
        self._lo, self._hi = opp.control_lower, opp.control_upper

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        sc = self._scenario
        ego_y = sc.ego_position(z.physical)[..., 1]
        human_y = sc.opponent_position(z.physical)[..., 1]
        down = ego_y < human_y
        b_ped = z.belief[..., self._ped]
        play_segway = b_ped >= 0.5
        vy = np.where(play_segway, -self.segway_speed,
                      np.where(down, -self.pedestrian_speed, self.pedestrian_speed))
        u = np.zeros(z.physical.shape[:-1] + (self._lo.size,))
        u[..., -1] = vy
        return np.clip(u, self._lo, self._hi)

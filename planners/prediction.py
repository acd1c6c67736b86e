"""Predicted opponent positions for the planners' collision constraints, from the joint state.

The joint state z = (x, b) does not hold the opponent's last applied action, so "constant
velocity" cannot mean "repeat the last observed velocity". Here it means what the belief model
predicts: the opponent plays the centre of the control set of the *most likely joint hypothesis*
(MAP) at the current state, which for the crossing scenarios is

* crossing-18d: the centre of (type box) intersected with (goal band), i.e. the goal's nominal
  walking velocity limited to the type's capability;
* crossing-5d: the centre of the type's vy interval (pedestrian 0, segway -4 m/s);
* intersection-neural: the most probable mode's nominal action (its box's centre, read from the
  belief), held; the predictor's mean path itself is ``planners.intersection``'s
  ``"most-likely-mode"``.

The joint probability of a hypothesis is the product of the family marginals (the belief holds
one marginal per family); hypotheses with an empty set are skipped; ties go to the first.

Modes (``PREDICTIONS``):

* ``"map-constant-velocity"`` (default): that control, computed once at the current state and held
  over the horizon;
* ``"map-rollout"``: the MAP hypothesis is fixed at the current belief, but its (state-dependent)
  set centre is re-evaluated at every predicted opponent position (a goal-directed walk);
* ``"none"``: no opponent (the collision rows are switched off).

Output: positions ``(B, N+1, 2)`` with row 0 the current position, and ``opponent_parameters``
turns them into the planners' stage parameters ``(B, N+1, 3) = (x_h, y_h, present)``.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from games.hypotheses import HypothesisSpace
from games.joint import JointState
from games.scenario import Scenario

__all__ = ["PREDICTIONS", "map_control", "predict_opponent", "opponent_parameters",
           "checked_batch"]

Prediction = Literal["map-constant-velocity", "map-rollout", "none"]
PREDICTIONS = get_args(Prediction)


def _joint_probability(space: HypothesisSpace, belief: np.ndarray) -> np.ndarray:
    index = space.joint_index()
    prob = np.ones(belief.shape[:-1] + (space.num_joint,))
    for f, sl in enumerate(space.slices()):
        prob = prob * belief[..., sl][..., index[:, f]]
    return prob


def map_control(space: HypothesisSpace, physical: np.ndarray, belief: np.ndarray,
                hypothesis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centre of the MAP joint hypothesis's set: ``(control (B, m), hypothesis index (B,))``.

    With ``hypothesis`` given, the centre of that hypothesis's set is returned instead (the
    hypothesis stays fixed while its state-dependent set moves); where that set is empty at the
    state, the MAP choice at that state is used.
    """
    lower, upper = space.joint_boxes(physical, belief=belief)
    nonempty = np.all(lower <= upper, axis=-1)
    if hypothesis is None:
        prob = np.where(nonempty, _joint_probability(space, belief), -1.0)
        hypothesis = np.argmax(prob, axis=-1)
    else:
        ok = np.take_along_axis(nonempty, hypothesis[..., None], axis=-1)[..., 0]
        if not np.all(ok):
            prob = np.where(nonempty, _joint_probability(space, belief), -1.0)
            hypothesis = np.where(ok, hypothesis, np.argmax(prob, axis=-1))
    pick = hypothesis[..., None, None]
    lo = np.take_along_axis(lower, pick, axis=-2)[..., 0, :]
    hi = np.take_along_axis(upper, pick, axis=-2)[..., 0, :]
    return 0.5 * (lo + hi), hypothesis


def checked_batch(z: JointState, horizon: int, mode: str, modes: tuple[str, ...]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(physical (B, n), belief (B, nb))`` of ``z`` as float arrays, after checking that
    ``mode`` is one of ``modes`` and ``horizon`` an integer >= 1 (the predictions' inputs)."""
    if mode not in modes:
        raise ValueError(f"mode: expected one of {modes}, got {mode!r}")
    if not (isinstance(horizon, int) and horizon >= 1):
        raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
    return (np.atleast_2d(np.asarray(z.physical, dtype=np.float64)),
            np.atleast_2d(np.asarray(z.belief, dtype=np.float64)))


def predict_opponent(scenario: Scenario, z: JointState, horizon: int,
                     mode: Prediction = "map-constant-velocity") -> np.ndarray:
    """Predicted opponent positions ``(B, horizon+1, 2)`` for a batch ``z`` (see module doc)."""
    physical, belief = checked_batch(z, horizon, mode, PREDICTIONS)
    space, dynamics = scenario.hypotheses, scenario.dynamics
    opponent = dynamics.opponent
    positions = [scenario.opponent_position(physical)]
    if mode == "none":
        return np.repeat(positions[0][:, None, :], horizon + 1, axis=1)
    control, hypothesis = map_control(space, physical, belief)
    state = physical
    for _ in range(horizon):
        ego, opp = dynamics.split(state)
        state = np.concatenate([ego, opponent.step_unchecked(opp, control)], axis=-1)
        positions.append(scenario.opponent_position(state))
        if mode == "map-rollout":
            control, hypothesis = map_control(space, state, belief, hypothesis)
    return np.stack(positions, axis=1)


def opponent_parameters(positions: np.ndarray, present: bool = True) -> np.ndarray:
    """Stage parameters ``(..., N+1, 3)`` of the crossing problems from ``(..., N+1, 2)``."""
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim < 2 or positions.shape[-1] != 2:
        raise ValueError(f"positions: expected shape (..., N+1, 2), got {positions.shape}")
    flag = np.full(positions.shape[:-1] + (1,), 1.0 if present else 0.0)
    return np.concatenate([positions, flag], axis=-1)

"""Smoothness of the ego's applied controls: mean squared jerk and steering-rate sign changes.

Per trial, with the applied ego controls ``u_0, ..., u_{T-1}`` of its T active steps (the steps
it ran, the step that ended it included) and the step ``dt``:

* **mean squared jerk** (m^2/s^6): the jerk of the longitudinal acceleration control ``a``
  (control name ``"a"``) by finite differences, ``j_k = (a_k - a_{k-1}) / dt`` for
  ``k = 1..T-1``, and ``MSJ = (1 / (T-1)) sum_k j_k^2``; NaN for a trial of fewer than two steps.
  The acceleration before the first step is not known and is not assumed.
* **steering-rate sign changes** (a count): the steering rate ``r_k`` is the control itself where it
  is one (the bicycle's ``"omega"``, k = 0..T-1), the rate of the steering angle where the angle is
  the control (``Bicycle4D``'s ``"delta"``: ``r_k = (delta_k - delta_{k-1}) / dt``, k = 1..T-1), or,
  for an ego without steering, the rate of its lateral control (the point mass's lateral speed
  ``"w"``, likewise). Rates with ``|r_k| <= SIGN_TOLERANCE`` count as zero (a solver's round-off
  around a straight course is no chattering); a sign change is a nonzero rate whose sign differs
  from that of the last nonzero rate before it, with any number of zero rates between (so
  ``+, 0, -`` is one change and ``+, 0, +`` none).

``SmoothnessAccumulator`` adds these up on the fly, step by step, for a batch of trials (the
simulator keeps one even when it records no trajectories: a few arrays of shape ``(N,)``);
``smoothness_of`` computes them from a recorded ``(N, T, m)`` control array and the trials'
step counts (the same numbers; a test checks both against a hand computation).
"""

from __future__ import annotations

import numpy as np

__all__ = ["SmoothnessAccumulator", "smoothness_of", "SIGN_TOLERANCE", "channels_of"]

SIGN_TOLERANCE = 1e-3  # |rate| at or below this counts as zero (rad/s, or m/s^2 for "w")

# control names -> (is it a rate already?) for the steering channel, in order of preference
_STEERING = (("omega", True), ("delta", False), ("w", False))


def channels_of(control_names: tuple[str, ...]) -> tuple[int, int, bool] | None:
    """``(acceleration index, steering index, steering is a rate)`` of an ego's controls, or
    None when they name no acceleration ``"a"`` or no steering channel (``"omega"`` /
    ``"delta"`` / ``"w"``).
    """
    names = tuple(control_names)
    if "a" not in names:
        return None
    for name, is_rate in _STEERING:
        if name in names:
            return names.index("a"), names.index(name), is_rate
    return None


class SmoothnessAccumulator:
    """Running per-trial sums of the module docstring's metrics for ``n`` trials."""

    def __init__(self, control_names: tuple[str, ...], n: int, dt: float):
        if not dt > 0:
            raise ValueError(f"dt: expected > 0, got {dt}")
        self.channels = channels_of(control_names)
        self.dt = float(dt)
        self._previous = None
        self._steps = np.zeros(n, dtype=np.int64)
        self._jerk_sum = np.zeros(n)
        self._last_sign = np.zeros(n, dtype=np.int8)
        self._changes = np.zeros(n, dtype=np.int64)

    def add(self, control: np.ndarray, active: np.ndarray) -> None:
        """One step: ``control (n, m)`` applied, ``active (n,)`` the trials that ran it."""
        if self.channels is None:
            return
        ia, isteer, is_rate = self.channels
        control = np.asarray(control, dtype=np.float64)
        active = np.asarray(active, dtype=bool)
        has_previous = active & (self._steps > 0)
        if self._previous is not None:
            jerk = (control[:, ia] - self._previous[:, ia]) / self.dt
            self._jerk_sum += np.where(has_previous, jerk * jerk, 0.0)
        if is_rate:
            rate, counted = control[:, isteer], active
        else:
            rate = (control[:, isteer] - (control[:, isteer] if self._previous is None
                                          else self._previous[:, isteer])) / self.dt
            counted = has_previous
        sign = np.where(np.abs(rate) > SIGN_TOLERANCE, np.sign(rate), 0).astype(np.int8)
        nonzero = counted & (sign != 0)
        self._changes += nonzero & (self._last_sign != 0) & (sign != self._last_sign)
        self._last_sign = np.where(nonzero, sign, self._last_sign)
        self._previous = np.where(active[:, None], control,
                                  control if self._previous is None else self._previous)
        self._steps += active

    def mean_squared_jerk(self) -> np.ndarray | None:
        """``(n,)`` per trial (NaN under two steps); None without the channels."""
        if self.channels is None:
            return None
        samples = self._steps - 1
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(samples > 0, self._jerk_sum / np.maximum(samples, 1), np.nan)

    def sign_changes(self) -> np.ndarray | None:
        """``(n,)`` steering-rate sign changes per trial; None without the channels."""
        return None if self.channels is None else self._changes.copy()


def smoothness_of(controls: np.ndarray, steps: np.ndarray, control_names: tuple[str, ...],
                  dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(mean squared jerk (N,), sign changes (N,))`` of recorded ``controls (N, T, m)``, of
    which trial i ran the first ``steps[i]`` steps; None without the channels."""
    controls = np.asarray(controls, dtype=np.float64)
    steps = np.asarray(steps, dtype=np.int64)
    if controls.ndim != 3 or steps.shape != controls.shape[:1]:
        raise ValueError(f"expected controls (N, T, m) and steps (N,), got {controls.shape} "
                         f"and {steps.shape}")
    acc = SmoothnessAccumulator(control_names, controls.shape[0], dt)
    if acc.channels is None:
        return None
    for t in range(controls.shape[1]):
        acc.add(controls[:, t], t < steps)
    return acc.mean_squared_jerk(), acc.sign_changes()

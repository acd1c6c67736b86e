"""Value sources for the shield from the exact crossing-5d grid values.

``GridValueSource(values, baseline)`` exposes one of the four Table 1 values (``map``,
``contingency``, ``robust``, ``deception-game``; see ``learned_values.grid.policies``) through the
shield's protocols:

* ``value(z)`` / ``q_value(z, u_e)``: that baseline's value and one-step game value (each trial
  reads the variant its baseline selects at its belief);
* ``control(z)``: the value-optimal ego control of that value (the fallback);
* ``action(z, u_e)``: the imagined adversary, the minimiser of that value's next value inside the
  modelled inferred bound (epsilon of the scenario).

``outside="avoid"`` (default) applies the Table 1 policies' rule outside the reach-avoid set
(``learned_values.grid.policies``): at states where the baseline's reach-avoid value is < 0 and
its avoid-only value is >= 0, all four read the avoid value instead, shifted down by
``avoid_offset``, so that a shield margin m certifies there when the avoid one-step value is
>= m + avoid_offset (default 0.9: with the usual margin 0.1, the avoid switch sits at 1.0, the
avoid margin measured for Table 1), the fallback is the avoid argmax (brake and wait) and the
imagined adversary the avoid value's minimiser. ``outside="argmax"`` reads the reach-avoid value
everywhere.
"""

from __future__ import annotations

import numpy as np

from games.joint import JointState

__all__ = ["GridValueSource", "DEFAULT_AVOID_OFFSET"]

DEFAULT_AVOID_OFFSET = 0.9


class GridValueSource:
    def __init__(self, values, baseline: str, *, outside: str = "avoid",
                 avoid_offset: float = DEFAULT_AVOID_OFFSET):
        from learned_values.grid.policies import BASELINES, OUTSIDE_RULES

        if baseline not in BASELINES:
            raise ValueError(f"baseline: expected one of {BASELINES}, got {baseline!r}")
        if outside not in OUTSIDE_RULES:
            raise ValueError(f"outside: expected one of {OUTSIDE_RULES}, got {outside!r}")
        if outside == "avoid" and not values.has_avoid:
            raise ValueError("outside='avoid': expected the avoid-only variants in the values "
                             "(dgshield solve-grid solves them)")
        if not np.isfinite(avoid_offset):
            raise ValueError(f"avoid_offset: expected a finite number, got {avoid_offset}")
        self.values, self.baseline = values, baseline
        self.outside, self.avoid_offset = outside, float(avoid_offset)
        self._space = values.scenario.hypotheses
        self._speeds = values.values["deception-game"].opponent_speeds

    def _split(self, z: JointState):
        """Row indices of the reach-avoid branch and of the avoid branch."""
        if self.outside != "avoid":
            return np.arange(z.physical.shape[0]), np.zeros(0, dtype=np.int64)
        out = self.values.outside(self.baseline, z)
        return np.flatnonzero(~out), np.flatnonzero(out)

    def _branches(self, z: JointState, fn, width: int | None = None) -> np.ndarray:
        """``fn(rows, avoid)`` on each branch's rows, assembled into one array."""
        ra, av = self._split(z)
        n = z.physical.shape[0]
        out = np.empty((n,) if width is None else (n, width))
        for rows, avoid in ((ra, False), (av, True)):
            if rows.size:
                out[rows] = fn(rows, avoid)
        return out

    def value(self, z: JointState) -> np.ndarray:
        return self._branches(z, lambda rows, avoid: self.values.value(
            self.baseline, z[rows], avoid=avoid) - (self.avoid_offset if avoid else 0.0))

    def q_value(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        u = np.asarray(ego_control, float)
        return self._branches(z, lambda rows, avoid: self.values.q_value(
            self.baseline, z[rows], u[rows], avoid=avoid) - (self.avoid_offset if avoid else 0.0))

    def control(self, z: JointState) -> np.ndarray:
        m = self.values.scenario.dynamics.ego.control_lower.size
        return self._branches(z, lambda rows, avoid: self.values.ego_control(
            self.baseline, z[rows], avoid=avoid), width=m)

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        from learned_values.grid.value import inferred_mask

        u = np.asarray(ego_control, float)
        mask = inferred_mask(self._space, z, self._speeds)
        return self._branches(z, lambda rows, avoid: self.values.opponent_control(
            self.baseline, z[rows], u[rows], mask[rows], avoid=avoid), width=1)

"""Value sources for the shield from the exact crossing-5d grid values.

``GridValueSource(values, baseline)`` exposes one of the four Table 1 values (``map``,
``contingency``, ``robust``, ``deception-game``; see ``learned_values.grid_policies``) through the
shield's protocols:

* ``value(z)`` / ``q_value(z, u_e)``: that baseline's value and one-step game value (each trial
  reads the variant its baseline selects at its belief);
* ``control(z)``: the value-optimal ego control of that value (the fallback);
* ``action(z, u_e)``: the imagined adversary, the minimiser of that value's next value inside the
  modelled inferred bound (epsilon of the scenario).
"""

from __future__ import annotations

import numpy as np

from games.joint import JointState

__all__ = ["GridValueSource"]


class GridValueSource:
    def __init__(self, values, baseline: str):
        from learned_values.grid_policies import BASELINES

        if baseline not in BASELINES:
            raise ValueError(f"baseline: expected one of {BASELINES}, got {baseline!r}")
        self.values, self.baseline = values, baseline
        self._space = values.scenario.hypotheses
        self._speeds = values.values["deception-game"].opponent_speeds

    def value(self, z: JointState) -> np.ndarray:
        from learned_values.grid_policies import _VARIANT_ORDER

        sel = self.values.selection(self.baseline, z)
        out = np.empty(sel.size)
        for k in np.unique(sel):
            rows = np.flatnonzero(sel == k)
            out[rows] = self.values.values[_VARIANT_ORDER[k]].value(z[rows])
        return out

    def q_value(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        return self.values.q_value(self.baseline, z, ego_control)

    def control(self, z: JointState) -> np.ndarray:
        return self.values.ego_control(self.baseline, z)

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        from learned_values.grid_value import inferred_mask

        mask = inferred_mask(self._space, z, self._speeds)
        return self.values.opponent_control(self.baseline, z, ego_control, mask)

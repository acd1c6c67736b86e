"""The policies of Table 1 built from the crossing-5d grid values, and the grid adversaries.

Ego baselines (paper section 4.1), each reading one of the four solved values per trial:

* ``map``: the belief-less value of the most likely type (b_pedestrian >= 0.5: ``pedestrian``,
  else ``segway``);
* ``contingency``: the belief-less value over the types whose belief is >= epsilon now
  (both: ``robust``; one: that type's value), no future learning;
* ``robust``: the belief-less value over all types (the optimal CBF);
* ``deception-game``: the belief-space value.

Two forms of each (``GridEgoPolicy``): ``value-optimal`` plays the argmax of the one-step game
value of its value; ``least-restrictive`` plays a nominal controller's control when its one-step
game value is >= ``margin``, else the value-optimal control (a value switch).

Opponents (``GridAdversary``): inside an inferred bound (epsilon 0.2: modelled, projected; the
unmodelled 0.05: not projected), the minimiser of a target value's next value given the ego's
control. ``belief-adversary`` targets the Deception Game value whatever the ego plays;
``targeted-adversary`` targets the evaluated policy's own value (for MAP: the value of the type
it currently believes, which the adversary beats with the other, still plausible, type).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.simulate import ControlDecision, EgoPolicy

from .grid_value import GridValue, inferred_mask

__all__ = ["BASELINES", "FORMS", "ValueSet", "GridEgoPolicy", "GridAdversary"]

BASELINES = ("map", "contingency", "robust", "deception-game")
FORMS = ("least-restrictive", "value-optimal")
_VARIANT_ORDER = ("pedestrian", "segway", "robust", "deception-game")


@dataclass(frozen=True, eq=False)
class ValueSet:
    """The four solved variants of one scenario and the baselines' selection rules."""

    values: dict[str, GridValue]

    def __post_init__(self):
        missing = [v for v in _VARIANT_ORDER if v not in self.values]
        if missing:
            raise ValueError(f"values: expected the variants {_VARIANT_ORDER}, missing "
                             f"{missing}")

    @property
    def scenario(self) -> Scenario:
        return self.values["deception-game"].scenario

    @property
    def threshold(self) -> float:
        return float(self.scenario.hypotheses.families[0].threshold)

    def selection(self, baseline: str, z: JointState) -> np.ndarray:
        """``(N,)`` index into ``_VARIANT_ORDER`` of the value each trial uses now."""
        n = z.physical.shape[0]
        b = np.asarray(z.belief[:, 0], float)
        if baseline == "map":
            return np.where(b >= 0.5, 0, 1)
        if baseline == "contingency":
            space = self.scenario.hypotheses
            plausible = space.plausible(np.asarray(z.belief, float))  # (N, 2)
            both = plausible[:, 0] & plausible[:, 1]
            return np.where(both, 2, np.where(plausible[:, 0], 0, 1))
        if baseline == "robust":
            return np.full(n, 2)
        if baseline == "deception-game":
            return np.full(n, 3)
        raise ValueError(f"baseline: expected one of {BASELINES}, got {baseline!r}")

    def _per_trial(self, baseline: str, z: JointState, fn):
        sel = self.selection(baseline, z)
        out = None
        for k in np.unique(sel):
            rows = np.flatnonzero(sel == k)
            part = fn(self.values[_VARIANT_ORDER[k]], z[rows], rows)
            if out is None:
                out = np.empty((sel.size,) + part.shape[1:], dtype=part.dtype)
            out[rows] = part
        return out

    def value(self, baseline: str, z: JointState) -> np.ndarray:
        """``(N,)`` the value each trial's baseline reads at z."""
        return self._per_trial(baseline, z, lambda v, zz, rows: v.value(zz))

    def q_value(self, baseline: str, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        u = np.asarray(ego_control, float)
        return self._per_trial(baseline, z, lambda v, zz, rows: v.q_value(zz, u[rows]))

    def ego_control(self, baseline: str, z: JointState) -> np.ndarray:
        return self._per_trial(baseline, z, lambda v, zz, rows: v.ego_control(zz))

    def opponent_control(self, baseline: str, z: JointState, ego_control: np.ndarray,
                         mask: np.ndarray) -> np.ndarray:
        u = np.asarray(ego_control, float)
        return self._per_trial(baseline, z, lambda v, zz, rows: v.opponent_control(
            zz, u[rows], mask[rows]))


class GridEgoPolicy:
    """A Table 1 ego policy (``games.simulate.EgoPolicy``); see the module docstring.

    ``nominal`` (least-restrictive form only) is any ego policy, e.g. a lane keeper.
    """

    def __init__(self, values: ValueSet, baseline: str, form: str = "least-restrictive", *,
                 nominal: EgoPolicy | None = None, margin: float = 0.0):
        if baseline not in BASELINES:
            raise ValueError(f"baseline: expected one of {BASELINES}, got {baseline!r}")
        if form not in FORMS:
            raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
        if form == "least-restrictive" and nominal is None:
            raise ValueError("nominal: expected a nominal ego policy for the least-restrictive "
                             "form, got None")
        if not np.isfinite(margin):
            raise ValueError(f"margin: expected a finite number, got {margin}")
        self.values, self.baseline, self.form = values, baseline, form
        self.nominal, self.margin = nominal, float(margin)

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        if scenario.name != self.values.scenario.name:
            raise ValueError(f"expected scenario {self.values.scenario.name!r}, got "
                             f"{scenario.name!r}")
        if self.nominal is not None:
            self.nominal.reset(scenario, initial, trials, seed)

    def act(self, z: JointState, step: int):
        if self.form == "value-optimal":
            return self.values.ego_control(self.baseline, z)
        u_nom = self.nominal.act(z, step)
        if isinstance(u_nom, ControlDecision):
            u_nom = u_nom.control
        u_nom = np.asarray(u_nom, float)
        q = self.values.q_value(self.baseline, z, u_nom)
        switch = ~(q >= self.margin)  # NaN (off the grid) switches too
        u = u_nom.copy()
        if np.any(switch):
            rows = np.flatnonzero(switch)
            u[rows] = self.values.ego_control(self.baseline, z[rows])
        return ControlDecision(u, switch)


class GridAdversary:
    """The minimiser of a target value inside an inferred bound (``games.simulate.Opponent``).

    ``target``: a baseline name whose value is minimised (``deception-game`` for the belief-space
    adversary). ``threshold``: epsilon of the bound the adversary respects (0.2 modelled, 0.05
    unmodelled); ``projected`` tells the simulator whether to project (modelled: True).
    """

    def __init__(self, values: ValueSet, target: str = "deception-game", *,
                 threshold: float | None = None, projected: bool = True):
        if target not in BASELINES:
            raise ValueError(f"target: expected one of {BASELINES}, got {target!r}")
        eps = values.threshold if threshold is None else float(threshold)
        if not 0.0 <= eps <= 1.0:
            raise ValueError(f"threshold: expected a value in [0, 1], got {threshold}")
        self.values, self.target, self.threshold = values, target, eps
        self.projected = bool(projected)
        self._space = values.scenario.hypotheses.with_thresholds([eps])
        self._speeds = values.values["deception-game"].opponent_speeds

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        if scenario.name != self.values.scenario.name:
            raise ValueError(f"expected scenario {self.values.scenario.name!r}, got "
                             f"{scenario.name!r}")

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        mask = inferred_mask(self._space, z, self._speeds)
        return self.values.opponent_control(self.target, z, ego_control, mask)

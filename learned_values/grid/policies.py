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

Outside its own reach-avoid set (its value < 0) a policy has no strategy that both reaches and
stays safe, and the argmax of a reach-avoid value there prefers an approach that fails by a
little to a stop that never reaches (the value scores both by their worst margin, and
l = p_x - 100 is very negative far from the line). ``outside="avoid"`` (default) therefore
switches, there, to the same rule on an avoid-only value (stay safe for ever, no target): the
nominal control when its avoid one-step value is >= ``avoid_margin``, else the avoid argmax
(value-optimal form: the avoid argmax). Each baseline uses the avoid value of its own model: MAP
and contingency that of the type set they currently use (``pedestrian-avoid``, ``segway-avoid``,
``robust-avoid``), robust ``robust-avoid``, the Deception Game ``deception-game-avoid`` (belief
space, inferred bound). Where the avoid value is negative too, nothing certifies either, and the
policy keeps its reach-avoid rule (a trial whose reach-avoid value dips just below 0 through
interpolation drift must not be handed to a value that has given up). ``outside="argmax"`` keeps
the reach-avoid rule everywhere (the form of the earlier tables).

Opponents (``GridAdversary``): inside an inferred bound (epsilon 0.2: modelled, projected; the
unmodelled 0.05: not projected), the minimiser of a target value's next value given the ego's
control. ``belief-adversary`` targets the Deception Game value whatever the ego plays;
``targeted-adversary`` targets the evaluated policy's own value (for MAP: the value of the type
it currently believes, which the adversary beats with the other, still plausible, type).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.simulate import ControlDecision, EgoPolicy

from .value import GridValue, inferred_mask

__all__ = ["BASELINES", "FORMS", "OUTSIDE_RULES", "DEFAULT_AVOID_MARGIN", "ValueSet",
           "GridEgoPolicy", "GridAdversary"]

BASELINES = ("map", "contingency", "robust", "deception-game")
Form = Literal["least-restrictive", "value-optimal"]
FORMS = get_args(Form)
OutsideRule = Literal["avoid", "argmax"]
OUTSIDE_RULES = get_args(OutsideRule)
# the switch margin on the avoid value: it must cover the avoid value's interpolation drift along
# a braking manoeuvre (docs/grid_dp.md: the robust policy failed 57.5 / 33.0 / 0.5 / 0.0 % of 200
# trials at 0.25 / 0.5 / 0.75 / 1.0)
DEFAULT_AVOID_MARGIN = 1.0
_VARIANT_ORDER = ("pedestrian", "segway", "robust", "deception-game")
# the avoid-only value that stands in for each entry of _VARIANT_ORDER outside its set
_AVOID_ORDER = ("pedestrian-avoid", "segway-avoid", "robust-avoid", "deception-game-avoid")


@dataclass(frozen=True, eq=False)
class ValueSet:
    """The solved variants of one scenario and the baselines' selection rules: the four
    reach-avoid variants always, the avoid-only ones (``has_avoid``) for ``outside="avoid"``."""

    values: dict[str, GridValue]

    def __post_init__(self):
        missing = [v for v in _VARIANT_ORDER if v not in self.values]
        if missing:
            raise ValueError(f"values: expected the variants {_VARIANT_ORDER}, missing "
                             f"{missing}")

    @property
    def has_avoid(self) -> bool:
        return all(v in self.values for v in _AVOID_ORDER)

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

    def _per_trial(self, baseline: str, z: JointState, fn, avoid: bool = False):
        sel = self.selection(baseline, z)
        order = _AVOID_ORDER if avoid else _VARIANT_ORDER
        if avoid and not self.has_avoid:
            raise ValueError(f"values: expected the avoid-only variants {_AVOID_ORDER} "
                             f"(dgshield solve-grid solves them), got {sorted(self.values)}")
        out = None
        for k in np.unique(sel):
            rows = np.flatnonzero(sel == k)
            part = fn(self.values[order[k]], z[rows], rows)
            if out is None:
                out = np.empty((sel.size,) + part.shape[1:], dtype=part.dtype)
            out[rows] = part
        return out

    def value(self, baseline: str, z: JointState, *, avoid: bool = False) -> np.ndarray:
        """``(N,)`` the value each trial's baseline reads at z (``avoid``: its avoid value)."""
        return self._per_trial(baseline, z, lambda v, zz, rows: v.value(zz), avoid)

    def q_value(self, baseline: str, z: JointState, ego_control: np.ndarray, *,
                avoid: bool = False) -> np.ndarray:
        u = np.asarray(ego_control, float)
        return self._per_trial(baseline, z, lambda v, zz, rows: v.q_value(zz, u[rows]), avoid)

    def ego_control(self, baseline: str, z: JointState, *, avoid: bool = False) -> np.ndarray:
        return self._per_trial(baseline, z, lambda v, zz, rows: v.ego_control(zz), avoid)

    def opponent_control(self, baseline: str, z: JointState, ego_control: np.ndarray,
                         mask: np.ndarray, *, avoid: bool = False) -> np.ndarray:
        u = np.asarray(ego_control, float)
        return self._per_trial(baseline, z, lambda v, zz, rows: v.opponent_control(
            zz, u[rows], mask[rows]), avoid)

    def outside(self, baseline: str, z: JointState) -> np.ndarray:
        """``(N,)``: where the avoid rule applies, i.e. the baseline's reach-avoid value is < 0
        and its avoid value is >= 0 (see the module docstring)."""
        return (self.value(baseline, z) < 0.0) & (self.value(baseline, z, avoid=True) >= 0.0)


class GridEgoPolicy:
    """A Table 1 ego policy (``games.simulate.EgoPolicy``); see the module docstring.

    ``nominal`` (least-restrictive form only) is any ego policy, e.g. a lane keeper.
    ``outside``: the rule outside the policy's own reach-avoid set (``OUTSIDE_RULES``).
    ``ControlDecision.intervened`` marks the trials that did not get the nominal control. A
    trial whose state has left the grid (no value-optimal control there) gets full braking, that
    trial alone.
    """

    def __init__(self, values: ValueSet, baseline: str, form: Form = "least-restrictive", *,
                 nominal: EgoPolicy | None = None, margin: float = 0.0,
                 outside: OutsideRule = "avoid", avoid_margin: float = DEFAULT_AVOID_MARGIN):
        if baseline not in BASELINES:
            raise ValueError(f"baseline: expected one of {BASELINES}, got {baseline!r}")
        if form not in FORMS:
            raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
        if form == "least-restrictive" and nominal is None:
            raise ValueError("nominal: expected a nominal ego policy for the least-restrictive "
                             "form, got None")
        if not np.isfinite(margin):
            raise ValueError(f"margin: expected a finite number, got {margin}")
        if outside not in OUTSIDE_RULES:
            raise ValueError(f"outside: expected one of {OUTSIDE_RULES}, got {outside!r}")
        if outside == "avoid" and not values.has_avoid:
            raise ValueError(f"outside='avoid': expected the avoid-only variants in the values "
                             f"(dgshield solve-grid solves them), got {sorted(values.values)}")
        self.values, self.baseline, self.form = values, baseline, form
        self.nominal, self.margin, self.outside = nominal, float(margin), outside
        self.avoid_margin = float(avoid_margin)
        if not np.isfinite(self.avoid_margin):
            raise ValueError(f"avoid_margin: expected a finite number, got {avoid_margin}")

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        if scenario.name != self.values.scenario.name:
            raise ValueError(f"expected scenario {self.values.scenario.name!r}, got "
                             f"{scenario.name!r}")
        if self.nominal is not None:
            self.nominal.reset(scenario, initial, trials, seed)

    def _rule(self, z: JointState, u_nom: np.ndarray | None, avoid: bool):
        """The form's rule on the reach-avoid (or, ``avoid``, the avoid-only) values."""
        if u_nom is None:  # value-optimal
            u = self.values.ego_control(self.baseline, z, avoid=avoid)
            return u, np.ones(u.shape[0], dtype=bool)
        u = np.array(u_nom, dtype=float)
        q = self.values.q_value(self.baseline, z, u, avoid=avoid)
        switch = ~(q >= (self.avoid_margin if avoid else self.margin))  # NaN switches too
        if np.any(switch):
            rows = np.flatnonzero(switch)
            u[rows] = self.values.ego_control(self.baseline, z[rows], avoid=avoid)
        return u, switch

    def act(self, z: JointState, step: int):
        n = z.physical.shape[0]
        u_nom = None
        if self.form == "least-restrictive":
            u_nom = self.nominal.act(z, step)
            if isinstance(u_nom, ControlDecision):
                u_nom = u_nom.control
            u_nom = np.asarray(u_nom, float)
        out = np.empty((n, 2))
        intervened = np.empty(n, dtype=bool)
        inside = np.ones(n, dtype=bool)
        if self.outside == "avoid":  # avoid rule where V < 0 but the avoid value is >= 0
            inside = ~self.values.outside(self.baseline, z)
        for mask, avoid in ((inside, False), (~inside, True)):
            rows = np.flatnonzero(mask)
            if rows.size:
                out[rows], intervened[rows] = self._rule(
                    z[rows], None if u_nom is None else u_nom[rows], avoid)
        lost = ~np.all(np.isfinite(out), axis=1)  # the values have no control there (off grid)
        if np.any(lost):
            ego = self.values.scenario.dynamics.ego
            out[lost] = np.clip(np.zeros(ego.control_dim), ego.control_lower, ego.control_upper)
            out[lost, 0] = ego.control_lower[0]  # full braking, that row only
            intervened[lost] = True
        if self.form == "value-optimal":
            return out
        return ControlDecision(out, intervened)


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
        u = self.values.opponent_control(self.target, z, ego_control, mask)
        # off the grid the values give no minimiser: that row's human stands still
        return np.where(np.isfinite(u), u, 0.0)

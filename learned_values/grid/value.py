"""A solved crossing-5d grid value as an object the shield can query (batched).

``GridValue`` answers, for joint states ``z`` (``games.JointState`` with batch shape ``(N,)``):

* ``value(z) (N,)``: the value at z (>= 0: inside the reach-avoid set).
* ``next_values(z, u_e) (N, K)``: the value after one step ``F(z, u_e, u_j)`` for every speed
  ``u_j`` of the opponent lattice (``opponent_speeds``), through the scenario's joint dynamics
  (the Bayesian update included).
* ``opponent_mask(z) (N, K)``: the lattice speeds this value's game lets the opponent use (the
  inferred bound of the belief for ``deception-game``, a fixed set for the belief-less variants).
* ``q_value(z, u_e) (N,)``: the one-step game value ``min_{u_j admissible} V(F(z, u_e, u_j))``;
  as in the grid game, speeds that take the opponent off the grid's y_h axis are not
  admissible (NaN when none is left).
* ``ego_control(z) (N, 2)``: the value-optimal control, argmax of ``q_value`` over the ego
  lattice (``ego_controls``; ties go to the first, which the lattice orders by descending
  acceleration, then straight before sideways).
* ``opponent_control(z, u_e, mask=None) (N, 1)``: the opponent's minimiser, over ``mask`` (default
  ``opponent_mask(z)``; an adversary outside the model passes its own).

``control(z)`` and ``action(z, u_e)`` are the same as ``ego_control`` and ``opponent_control``
under the names of the shield's protocols (``shield.protocols``: a ``GridValue`` is a value
function, a fallback policy and an imagined adversary at once).

How a value is read off the grid at an arbitrary z (the grid's edge rules, never extrapolation):
multilinear interpolation in (log-odds, y_h, p_y, v, p_x), then ``min(g(x), max(l(x), .))`` with
the exact margins at z (interpolation overestimates the convex collision margin, reference notes
pitfall 2; the true value satisfies ``min(g, l) <= V <= g``). The grid game's edge rules apply
before that clip: beyond the last p_x node (inside the target) the value is ``min(g, l)`` with
p_x at the last node; with p_y off the ego_y axis it is the road margin (negative); any other
coordinate off the grid gives NaN (with the config's ``opponent_low_edge == "clamp"``, a y_h below
the axis is read at its first node, the grid game's rule).

An avoid-only variant (``*-avoid``, ``objective == "avoid"``) reads ``min(g(x), .)`` instead (no
target), and beyond the last p_x node the failure margin with p_x at the last node.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

from .crossing import CrossingGridConfig, log_odds, objective_of, opponent_set_name, type_sets
from .lattice import Grid

__all__ = ["GridValue"]


@dataclass(frozen=True, eq=False)
class GridValue:
    """See the module docstring. ``values`` has ``grid.shape``; ``info`` is the discretisation
    record of ``crossing.build_game``; ``report`` the solver's convergence report."""

    scenario: Scenario
    variant: str
    grid: Grid
    values: np.ndarray
    config: CrossingGridConfig
    info: dict
    report: dict
    threshold: float | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        if self.values.shape != self.grid.shape:
            raise ValueError(f"values: expected shape {self.grid.shape}, got "
                             f"{self.values.shape}")
        speeds = np.asarray(self.info["opponent_speeds"], dtype=np.float64)
        accel = sorted(self.info["accelerations"], reverse=True)
        lateral = sorted(self.info["lateral_speeds"], key=lambda w: (abs(w), w))
        ego = np.array([[a, w] for a in accel for w in lateral], dtype=np.float64)
        self._cache["speeds"] = speeds
        self._cache["ego"] = ego
        objective = self.info.get("objective", objective_of(self.variant))
        if objective != objective_of(self.variant):
            raise ValueError(f"info: expected objective {objective_of(self.variant)!r} for the "
                             f"{self.variant!r} variant, got {objective!r}")
        set_name = opponent_set_name(self.variant)
        self._cache["belief_space"] = set_name == "deception-game"
        if set_name == "deception-game":
            eps = self.info["threshold"] if self.threshold is None else self.threshold
            self._cache["space"] = self.scenario.hypotheses.with_thresholds([float(eps)])
        else:
            sets = type_sets(self.scenario)
            boxes = list(sets.values()) if set_name == "robust" else [sets[set_name]]
            self._cache["fixed"] = np.array(
                [any(lo - 1e-9 <= u <= hi + 1e-9 for lo, hi in boxes) for u in speeds])

    @property
    def objective(self) -> str:
        """``"reach-avoid"`` or ``"avoid"`` (the ``*-avoid`` variants)."""
        return objective_of(self.variant)

    # --- lattices ------------------------------------------------------------------------------
    @property
    def opponent_speeds(self) -> np.ndarray:
        return self._cache["speeds"].copy()

    @property
    def ego_controls(self) -> np.ndarray:
        return self._cache["ego"].copy()

    # --- values ---------------------------------------------------------------------------------
    def _coordinates(self, physical: np.ndarray, belief: np.ndarray) -> np.ndarray:
        px, py, v, yh = (physical[..., i] for i in range(4))
        if self.config.opponent_low_edge == "clamp":  # the grid game's edge rule
            yh = np.maximum(yh, self.grid.axis("opponent_y")[0])
        if self._cache["belief_space"]:
            s = log_odds(belief[..., 0])
        else:
            s = np.zeros(px.shape)
        return np.stack([s, yh, py, v, px], axis=-1)

    def value_of(self, physical: np.ndarray, belief: np.ndarray) -> np.ndarray:
        """``value`` on raw arrays ``physical (..., 4)``, ``belief (..., 2)``."""
        margins = self.scenario.margins
        g = margins.failure(physical)
        l_ = margins.target(physical)
        raw = self.grid.interpolate(self.values, self._coordinates(physical, belief))
        x_axis, y_axis = self.grid.axis("ego_x"), self.grid.axis("ego_y")
        beyond = physical[..., 0] > x_axis[-1]
        if np.any(beyond):  # the grid game's rule: min(g, l) with p_x at the last node
            at_edge = np.array(physical, dtype=np.float64, copy=True)
            at_edge[..., 0] = x_axis[-1]
            edge = margins.failure(at_edge)
            if self.objective != "avoid":
                edge = np.minimum(edge, margins.target(at_edge))
            raw = np.where(beyond, edge, raw)
        off_road = (physical[..., 1] < y_axis[0]) | (physical[..., 1] > y_axis[-1])
        raw = np.where(off_road, margins.failure_terms(physical)["road"], raw)
        if self.objective == "avoid":
            return np.minimum(g, raw)
        return np.minimum(g, np.maximum(l_, raw))

    def value(self, z: JointState) -> np.ndarray:
        return self.value_of(np.asarray(z.physical, float), np.asarray(z.belief, float))

    def next_values(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        """``(N, K)`` values of ``F(z, u_e, u_j)`` over the opponent lattice (see module doc).
        ``ego_control`` is ``(N, 2)``."""
        speeds = self._cache["speeds"]
        n = z.physical.shape[0]
        k = speeds.size
        phys = np.repeat(z.physical[:, None, :], k, axis=1)
        bel = np.repeat(z.belief[:, None, :], k, axis=1)
        u_e = np.repeat(np.asarray(ego_control, float)[:, None, :], k, axis=1)
        u_o = np.broadcast_to(speeds[None, :, None], (n, k, 1))
        nxt, _ = self.scenario.game.step_unchecked(JointState(phys, bel), u_e, u_o,
                                                   project=False)
        return self.value_of(nxt.physical, nxt.belief)

    def opponent_mask(self, z: JointState) -> np.ndarray:
        """``(N, K)``: lattice speeds admissible in this value's game at z."""
        speeds = self._cache["speeds"]
        n = z.physical.shape[0]
        if not self._cache["belief_space"]:
            return np.broadcast_to(self._cache["fixed"], (n, speeds.size)).copy()
        return inferred_mask(self._cache["space"], z, speeds)

    def q_value(self, z: JointState, ego_control: np.ndarray,
                mask: np.ndarray | None = None) -> np.ndarray:
        """One-step game value ``(N,)``: worst case over ``mask`` (default: this game's)."""
        mask = self.opponent_mask(z) if mask is None else mask
        nv = self.next_values(z, ego_control)
        # NaN: the action takes the opponent off its axis, which the grid game excludes
        q = np.min(np.where(mask & ~np.isnan(nv), nv, np.inf), axis=-1)
        return np.where(np.isinf(q), np.nan, q)

    def q_values_all(self, z: JointState) -> np.ndarray:
        """``(N, E)`` one-step game values of every ego lattice control."""
        ego = self._cache["ego"]
        n, e = z.physical.shape[0], ego.shape[0]
        zz = JointState(np.repeat(z.physical, e, axis=0), np.repeat(z.belief, e, axis=0))
        u = np.tile(ego, (n, 1))
        mask = np.repeat(self.opponent_mask(z), e, axis=0)
        return self.q_value(zz, u, mask).reshape(n, e)

    def ego_control(self, z: JointState) -> np.ndarray:
        """The value-optimal ego control ``(N, 2)``; a row of NaN where every candidate's value
        is NaN (z off the grid): the row is unusable, the others are unaffected."""
        q = self.q_values_all(z)
        bad = np.all(np.isnan(q), axis=-1)
        best = np.nanargmax(np.where(bad[:, None], 0.0, q), axis=-1)
        out = self._cache["ego"][best].astype(np.float64)
        out[bad] = np.nan
        return out

    def opponent_control(self, z: JointState, ego_control: np.ndarray,
                         mask: np.ndarray | None = None) -> np.ndarray:
        """The opponent's minimiser ``(N, 1)`` of the next value over ``mask``; NaN on the rows
        where no admissible action keeps the opponent on the grid."""
        mask = self.opponent_mask(z) if mask is None else mask
        nv = self.next_values(z, ego_control)
        nv = np.where(mask, np.where(np.isnan(nv), np.inf, nv), np.inf)
        bad = np.all(np.isinf(nv), axis=-1)
        out = self._cache["speeds"][np.argmin(nv, axis=-1)][:, None].astype(np.float64)
        out[bad] = np.nan
        return out

    # --- the shield's protocols (shield.protocols): value function, fallback, adversary -------
    def control(self, z: JointState) -> np.ndarray:
        """``ego_control``: a ``GridValue`` is also the shield's fallback policy."""
        return self.ego_control(z)

    def action(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        """``opponent_control`` over this game's bound: the shield's imagined adversary."""
        return self.opponent_control(z, ego_control)


def inferred_mask(space, z: JointState, speeds: np.ndarray) -> np.ndarray:
    """``(N, K)``: which lattice speeds lie in the inferred bound of ``space`` at z."""
    bound = space.inferred_bound(np.asarray(z.physical, float), np.asarray(z.belief, float))
    return np.stack([bound.contains(np.full(z.physical.shape[:-1] + (1,), u)) for u in speeds],
                    axis=-1)

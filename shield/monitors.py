"""Monitors: does a proposed ego control keep the robot recoverably safe? (batched)

* ``ValueMonitor``: certify ``u`` when ``Q(z, u) >= margin`` (the one-step game value of applying
  ``u`` now and the fallback game afterwards, worst case over the imagined adversary).
* ``RolloutMonitor`` (imagined gameplay): apply ``u`` for one step against the imagined adversary,
  then the fallback policy against the adversary for ``horizon`` steps through the joint dynamics
  F (belief updated, adversary projected onto the inferred bound when ``project``); certify when
  the imagined game never fails (g >= 0 at every imagined state; reaching the target ends the
  check as safe) and, when ``terminal_margin`` is set, ends with ``V >= terminal_margin``.
  A check of one state runs compiled (``shield.fast.rollout_single``) when the fallback, the
  adversary and the value function are one trained game and the scenario's joint step compiles.
  With an ``AdversarySet`` as the adversary every member plays its own imagined game (one batch)
  and a row is certified only when all of them are; its value is the smallest over the members.

Both return a ``MonitorResult``: ``certified (N,)``, ``value (N,)`` (Q for the value monitor; the
smallest failure margin along the imagined game for the rollout monitor) and ``finite (N,)``
(False where the check itself produced non-finite numbers; such rows are never certified).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.termination import step_outcome

from .adversaries import AdversarySet
from .protocols import Adversary, FallbackPolicy, ValueFunction
from .tolerances import BOX_TOL

__all__ = ["MonitorResult", "ValueMonitor", "RolloutMonitor", "MonitorError"]


class MonitorError(RuntimeError):
    """A part the monitor relies on (value, fallback, adversary) failed or returned garbage."""


@dataclass(frozen=True)
class MonitorResult:
    certified: np.ndarray
    value: np.ndarray
    finite: np.ndarray


def _checked_rows(array, shape, what: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape != shape:
        raise MonitorError(f"{what}: expected shape {shape}, got {array.shape}")
    return array


@dataclass(frozen=True)
class ValueMonitor:
    value_function: ValueFunction
    margin: float = 0.0

    def check(self, z: JointState, ego_control: np.ndarray) -> MonitorResult:
        n = ego_control.shape[0]
        q = _checked_rows(self.value_function.q_value(z, ego_control), (n,), "q_value")
        finite = np.isfinite(q)
        return MonitorResult(certified=finite & (q >= self.margin), value=q, finite=finite)


def _kernel_adversaries(scenario: Scenario, game, adversary, fast):
    """The compiled kernel's ``(kind, constant, intercept)`` per imagined adversary, or None when
    one of them has no compiled form (a network other than the fallback's game, a user's own)."""
    from .adversaries import ConstantAdversary, InterceptAdversary

    m_o = scenario.dynamics.opponent.control_dim
    none_c, none_i = np.zeros(m_o), np.zeros(3, dtype=np.int64)
    members = adversary.members if isinstance(adversary, AdversarySet) else (adversary,)
    out = []
    for member in members:
        if member is game:
            out.append((fast.ADVERSARY_NETWORK, none_c, none_i))
        elif type(member) is ConstantAdversary:
            out.append((fast.ADVERSARY_CONSTANT, np.asarray(member.control, dtype=np.float64),
                        none_i))
        elif type(member) is InterceptAdversary and member.scenario is scenario:
            lateral = _lateral_indices(scenario)
            if lateral is None:
                return None
            k = scenario.dynamics.opponent.control_names.index("vy")
            out.append((fast.ADVERSARY_INTERCEPT, none_c, np.array([k, *lateral], np.int64)))
        else:
            return None
    return tuple(out)


def _lateral_indices(scenario: Scenario):
    """``(i, j)`` with ``ego_position(x)[1] == x[i]`` and ``opponent_position(x)[1] == x[j]`` for
    every state (checked on random states), or None when a lateral position is not one state
    entry."""
    n = scenario.dynamics.state_dim
    rng = np.random.default_rng(0)
    probe = rng.normal(size=(8, n))
    found = []
    for position in (scenario.ego_position, scenario.opponent_position):
        y = np.asarray(position(probe))[:, 1]
        hits = [i for i in range(n) if np.array_equal(probe[:, i], y)]
        if len(hits) != 1:
            return None
        found.append(hits[0])
    return tuple(found)


@dataclass(frozen=True)
class RolloutMonitor:
    scenario: Scenario
    fallback: FallbackPolicy
    adversary: Adversary
    horizon: int = 20
    project: bool = True
    value_function: ValueFunction | None = None
    terminal_margin: float | None = None

    def __post_init__(self):
        if int(self.horizon) < 0:
            raise ValueError(f"horizon: expected >= 0, got {self.horizon}")
        if self.terminal_margin is not None and self.value_function is None:
            raise ValueError("terminal_margin: expected a value_function to evaluate it")
        if self._compiled is not None:  # compile (or load from numba's cache) now
            space, ego = self.scenario.hypotheses, self.scenario.dynamics.ego
            nets, joint, fast, members = self._compiled
            for kind, constant, intercept in members:
                fast.rollout_single(nets, joint, np.zeros(self.scenario.dynamics.state_dim),
                                     space.uniform_belief(), np.zeros(ego.control_dim), 0,
                                     bool(self.project), self.terminal_margin is not None, 0.0,
                                     kind, constant, intercept)

    @functools.cached_property
    def _compiled(self):
        return self._compiled_programs()

    def _compiled_programs(self):
        """``(networks, joint step, shield.fast, members)`` for the one-state kernel
        ``shield.fast.rollout_single`` (the module is imported here, only then): when fallback
        and (with a terminal check) value function are one trained game with a compiled program,
        the adversary is that game or an ``AdversarySet`` of it and bound strategies
        (``ConstantAdversary``, ``InterceptAdversary``), and the scenario's joint step compiles;
        else None. ``members``: the kernel's adversary arguments, one triple per imagined
        adversary."""
        game = self.fallback
        if not (hasattr(game, "network_description")
                and (self.terminal_margin is None or self.value_function is game)):
            return None
        from games.compiled import joint_program

        from . import fast

        members = _kernel_adversaries(self.scenario, game, self.adversary, fast)
        if members is None:
            return None
        program = fast.program_of(game)
        if program is None:
            return None
        try:
            joint = joint_program(self.scenario)
        except NotImplementedError:
            return None
        return program.arrays, joint.arrays, fast, members

    @property
    def compiled(self) -> bool:
        """Whether one-state checks run the compiled kernel."""
        return self._compiled is not None

    def _check_compiled(self, z: JointState, u: np.ndarray) -> MonitorResult:
        nets, joint, fast, members = self._compiled
        x = np.ascontiguousarray(z.physical[0], dtype=np.float64)
        b = np.ascontiguousarray(z.belief[0], dtype=np.float64)
        u0 = np.ascontiguousarray(u[0], dtype=np.float64)
        all_certified, all_finite, value = True, True, np.inf
        for kind, constant, intercept in members:  # as the batched path: AND / min over members
            status, certified, finite, worst = fast.rollout_single(
                nets, joint, x, b, u0, int(self.horizon), bool(self.project),
                self.terminal_margin is not None,
                0.0 if self.terminal_margin is None else float(self.terminal_margin),
                kind, constant, intercept)
            if status == fast.ROLLOUT_BAD_FALLBACK:
                raise MonitorError("fallback returned a non-finite control")
            if status == fast.ROLLOUT_BAD_ADVERSARY:
                raise MonitorError("adversary returned a non-finite action")
            all_certified &= bool(certified)
            all_finite &= bool(finite)
            value = min(value, worst) if not (np.isnan(value) or np.isnan(worst)) else np.nan
        return MonitorResult(certified=np.array([all_certified]), value=np.array([value]),
                             finite=np.array([all_finite]))

    def _opponent(self, z: JointState, u: np.ndarray) -> np.ndarray:
        opp = self.scenario.dynamics.opponent
        a = _checked_rows(self.adversary.action(z, u), u.shape[:1] + (opp.control_dim,),
                          "adversary action")
        if not np.all(np.isfinite(a)):
            raise MonitorError("adversary returned a non-finite action")
        return np.clip(a, opp.control_lower, opp.control_upper)

    def _fallback(self, z: JointState, n: int) -> np.ndarray:
        ego = self.scenario.dynamics.ego
        u = _checked_rows(self.fallback.control(z), (n, ego.control_dim), "fallback control")
        if not np.all(np.isfinite(u)):
            raise MonitorError("fallback returned a non-finite control")
        if (np.any(u < ego.control_lower - BOX_TOL)
                or np.any(u > ego.control_upper + BOX_TOL)):
            raise MonitorError("fallback returned a control outside the ego box")
        return u

    def check(self, z: JointState, ego_control: np.ndarray) -> MonitorResult:
        n = ego_control.shape[0]
        sc = self.scenario
        shapes = ((n, sc.dynamics.state_dim), (n, sc.hypotheses.belief_dim),
                  (n, sc.dynamics.ego.control_dim))
        if (np.shape(z.physical), np.shape(z.belief), np.shape(ego_control)) != shapes:
            raise ValueError(f"RolloutMonitor.check: expected physical {shapes[0]}, belief "
                             f"{shapes[1]} and controls {shapes[2]}, got {np.shape(z.physical)}, "
                             f"{np.shape(z.belief)}, {np.shape(ego_control)}")
        if n == 1 and self._compiled is not None:  # shapes checked: the kernel does not
            return self._check_compiled(z, ego_control)
        k = len(self.adversary) if isinstance(self.adversary, AdversarySet) else 1
        if k > 1:  # K imagined games per row, one batch: block j is member j's game
            z = JointState(np.tile(z.physical, (k, 1)), np.tile(z.belief, (k, 1)))
            ego_control = np.tile(ego_control, (k, 1))
        result = self._rollout(z, ego_control)
        if k == 1:
            return result
        return MonitorResult(certified=result.certified.reshape(k, n).all(axis=0),
                             value=result.value.reshape(k, n).min(axis=0),
                             finite=result.finite.reshape(k, n).all(axis=0))

    def _rollout(self, z: JointState, ego_control: np.ndarray) -> MonitorResult:
        game, margins = self.scenario.game, self.scenario.margins
        n = ego_control.shape[0]
        alive = np.ones(n, dtype=bool)  # still being checked
        failed = np.zeros(n, dtype=bool)
        worst = np.full(n, np.inf)
        u = ego_control
        for k in range(int(self.horizon) + 1):
            if k > 0:
                u = self._fallback(z, n)
            z, _ = game.step_unchecked(z, u, self._opponent(z, u), project=self.project)
            ends = step_outcome(margins, z.physical, alive)  # a NaN margin is a failure
            worst = np.where(alive, np.minimum(worst, ends.failure_margin), worst)
            failed |= ends.failed
            alive &= ~ends.ended
            if not np.any(alive):
                break
        finite = np.isfinite(worst) | ~failed
        certified = ~failed
        if self.terminal_margin is not None:
            v = _checked_rows(self.value_function.value(z), (n,), "value")
            finite &= np.isfinite(v) | ~alive
            certified &= ~alive | (np.isfinite(v) & (v >= self.terminal_margin))
        return MonitorResult(certified=certified & finite, value=worst, finite=finite)

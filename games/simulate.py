"""Batched closed-loop simulation: N trials in lock-step, each seeded on its own.

One step of the loop, for all trials at once::

    u_e      = ego.act(z_t, t)                       # (N, m_e), inside the ego box
    u_o      = opponent.act(z_t, u_e, t)             # (N, m_o), inside the opponent box
    z_{t+1}  = F(z_t, u_e, u_o)                      # projected onto the inferred bound iff
                                                     # opponent.projected (modelled opponent)
    failed   = g(x_{t+1}) < 0;  completed = not failed and l(x_{t+1}) >= 0

A trial ends at its first failure or completion; its state is frozen from then on. Trials still
running after ``scenario.max_steps`` steps time out (a time-out is not a failure).

An ego policy with an ``observe(z_t, u_o, active)`` method is told, after every step, the
opponent action that was applied from ``z_t`` (what a robot's tracker measures; a violation
monitor tests it against the inferred bound, ``shield.recovery``). A policy that reports
``ControlDecision.recovering`` gets its first such step per trial recorded
(``SimulationResult.first_recovery_step``: the reaction to a violated inference hypothesis).
A policy whose decisions carry ``ControlDecision.code`` (a per-trial integer, e.g. a shield's
reason) gets it recorded per step with the trajectories (``SimulationResult.intervention_code``);
what the integers mean is the policy's business (``shield.Reason`` for a shielded ego).

Reproducibility: policies draw their randomness from ``games.rng.counter_uniform(seed, trials,
step, stream)``, so a trial's outcome depends only on (seed, trial index), not on N or on which
other trials run beside it.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from .joint import JointState
from .scenario import Scenario
from .smoothness import SmoothnessAccumulator
from .termination import freeze, step_outcome
from .violation import bound_violation, family_violations

__all__ = ["EgoPolicy", "Opponent", "ControlDecision", "Outcome", "SimulationResult", "simulate",
           "concatenate_results"]


class ControlDecision(NamedTuple):
    """What an ego policy may return instead of a bare control: the control and, per trial,
    whether a safety layer intervened and (optionally) whether it acted in recovery from a
    violated inference hypothesis, and an integer code of why (recorded with the trajectories,
    never interpreted here)."""

    control: np.ndarray
    intervened: np.ndarray
    recovering: np.ndarray | None = None
    code: np.ndarray | None = None


@runtime_checkable
class EgoPolicy(Protocol):
    """A batched ego controller."""

    def reset(self, scenario: Scenario, initial: JointState, trials: np.ndarray,
              seed: int) -> None: ...

    def act(self, z: JointState, step: int) -> np.ndarray | ControlDecision: ...


@runtime_checkable
class Opponent(Protocol):
    """A batched opponent. ``projected`` says whether the simulator projects its actions onto
    the inferred bound (a *modelled* opponent that satisfies the inference hypothesis)."""

    projected: bool

    def reset(self, scenario: Scenario, initial: JointState, trials: np.ndarray,
              seed: int) -> None: ...

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray: ...


class Outcome(enum.IntEnum):
    COMPLETED = 1
    FAILED = 2
    TIMEOUT = 3


@dataclass(frozen=True)
class SimulationResult:
    """Per-trial outcomes (shape ``(N,)``) and, when recorded, trajectories (batch-first).

    ``end_step`` is the step at which the trial failed or completed (``max_steps`` on time-out);
    ``completion_time_s`` is NaN unless completed; ``active_steps`` counts the steps each trial
    ran and ``intervention_steps`` those on which a safety layer intervened. Trajectories:
    ``physical (N, T+1, n)``, ``belief (N, T+1, nb)``, ``ego_controls (N, T, m_e)``,
    ``opponent_controls (N, T, m_o)`` (applied, i.e. after projection), ``intervened (N, T)``;
    T is the number of steps run. ``violation_steps`` counts the steps on which the opponent's
    applied action lay outside the inferred bound of the step's belief (``games.violation``:
    never for a projected opponent), ``first_violation_step`` the first such step (-1: none).
    ``mean_squared_jerk`` and ``steering_sign_changes`` (``(N,)``, ``games.smoothness``: the
    applied ego controls' jerk and steering-rate chattering) are kept whether or not
    trajectories are recorded; None for an ego whose controls name no acceleration or steering.
    ``intervention_code (N, T)`` (int16, with the trajectories) is the ego's per-step
    ``ControlDecision.code``, -1 after the trial ended; None for an ego that gives no codes.
    """

    trials: np.ndarray
    outcome: np.ndarray
    end_step: np.ndarray
    completion_time_s: np.ndarray
    intervention_steps: np.ndarray
    active_steps: np.ndarray
    min_failure_margin: np.ndarray
    dt: float
    wall_time_s: float
    ego_time_s: float
    physical: np.ndarray | None = None
    belief: np.ndarray | None = None
    ego_controls: np.ndarray | None = None
    opponent_controls: np.ndarray | None = None
    intervened: np.ndarray | None = None
    ego_timing: dict | None = None
    violation_steps: np.ndarray | None = None
    first_violation_step: np.ndarray | None = None
    first_recovery_step: np.ndarray | None = None
    violation_family_steps: np.ndarray | None = None
    mean_squared_jerk: np.ndarray | None = None
    steering_sign_changes: np.ndarray | None = None
    intervention_code: np.ndarray | None = None

    @property
    def num_trials(self) -> int:
        return int(self.trials.size)

    @property
    def failed(self) -> np.ndarray:
        return self.outcome == Outcome.FAILED

    @property
    def completed(self) -> np.ndarray:
        return self.outcome == Outcome.COMPLETED

    @property
    def timed_out(self) -> np.ndarray:
        return self.outcome == Outcome.TIMEOUT


def _check_action(action, size, lower, upper, n, who):
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (n, size):
        raise RuntimeError(f"{who}: expected an action of shape {(n, size)}, got {action.shape}")
    if not np.all(np.isfinite(action)):
        raise RuntimeError(f"{who}: returned a non-finite action")
    if np.any(action < lower - 1e-9) or np.any(action > upper + 1e-9):
        raise RuntimeError(f"{who}: returned an action outside its box [{lower.tolist()}, "
                           f"{upper.tolist()}]")
    return action


def _append_code(codes: list, code, step: int, frozen: np.ndarray) -> None:
    """Record step ``step``'s decision code (-1 for frozen trials); nothing until a first code,
    then -1 for the steps before it."""
    if code is None and not codes:
        return
    no_code = np.full(frozen.shape, -1, dtype=np.int16)
    codes += [no_code] * (step - len(codes))
    codes.append(no_code if code is None else
                 np.where(frozen, no_code, np.asarray(code, np.int16).reshape(frozen.shape)))


def simulate(scenario: Scenario, ego: EgoPolicy, opponent: Opponent, *, seed: int,
             trials=None, initial: JointState | None = None, distribution: str | None = None,
             record: bool = True, on_step=None) -> SimulationResult:
    """Run the trials in lock-step; see the module docstring.

    ``trials`` are integer trial indices (default ``range(N)`` with N from ``initial``); the start
    of each trial is ``initial`` if given, else drawn by ``scenario.sample_initial``.
    ``on_step(t)``, if given, is called after every step (progress bars).
    """
    if initial is None:
        if trials is None:
            raise ValueError("expected trials or initial states, got neither")
        trials = np.asarray(trials, dtype=np.int64).reshape(-1)
        initial = scenario.sample_initial(seed, trials, distribution)
    else:
        initial = scenario.validate(initial)
        if initial.physical.ndim != 2:
            raise ValueError(f"initial: expected a batch (N, n), got {initial.physical.shape}")
        n = initial.physical.shape[0]
        trials = np.arange(n) if trials is None else np.asarray(trials, np.int64).reshape(-1)
        if trials.size != n:
            raise ValueError(f"trials: expected {n} indices, got {trials.size}")
    g0 = scenario.margins.failure(initial.physical)
    if np.any(g0 < 0):
        raise ValueError(f"initial: expected safe starts (failure margin >= 0), got min {g0.min()}")

    n = trials.size
    game, margins = scenario.game, scenario.margins
    ego_model, opp_model = scenario.dynamics.ego, scenario.dynamics.opponent
    ego.reset(scenario, initial, trials, seed)
    opponent.reset(scenario, initial, trials, seed)

    z = initial.copy()
    active = np.ones(n, dtype=bool)
    outcome = np.full(n, int(Outcome.TIMEOUT), dtype=np.int64)
    end_step = np.full(n, scenario.max_steps, dtype=np.int64)
    interventions = np.zeros(n, dtype=np.int64)
    active_steps = np.zeros(n, dtype=np.int64)
    min_margin = g0.copy()
    violations = np.zeros(n, dtype=np.int64)
    first_violation = np.full(n, -1, dtype=np.int64)
    family_steps = np.zeros((n, len(game.space.families)), dtype=np.int64)
    first_recovery = np.full(n, -1, dtype=np.int64)
    reports_recovery = False
    observe = getattr(ego, "observe", None)
    smoothness = SmoothnessAccumulator(ego_model.control_names, n, scenario.dt)
    xs, bs, ues, uos, ints, codes = [z.physical], [z.belief], [], [], [], []
    start = time.perf_counter()
    ego_time = 0.0
    for t in range(scenario.max_steps):
        tic = time.perf_counter()
        decision = ego.act(z, t)
        ego_time += time.perf_counter() - tic
        code = None
        if isinstance(decision, ControlDecision):
            u_e, intervened = decision.control, np.asarray(decision.intervened, dtype=bool)
            if decision.recovering is not None:
                reports_recovery = True
                rec = active & np.asarray(decision.recovering, dtype=bool)
                first_recovery = np.where(rec & (first_recovery < 0), t, first_recovery)
            code = decision.code
        else:
            u_e, intervened = decision, np.zeros(n, dtype=bool)
        u_e = _check_action(u_e, ego_model.control_dim, ego_model.control_lower,
                            ego_model.control_upper, n, "ego policy")
        u_o = _check_action(opponent.act(z, u_e, t), opp_model.control_dim,
                            opp_model.control_lower, opp_model.control_upper, n, "opponent")
        z_next, u_o = game.step_unchecked(z, u_e, u_o, project=opponent.projected)
        # a projected opponent's applied action lies in the bound by construction
        violated = active & (False if opponent.projected else
                             bound_violation(game.space, z.physical, z.belief, u_o))
        violations += violated
        if np.any(violated):
            family_steps[violated] += family_violations(
                game.space, z.physical[violated], z.belief[violated], u_o[violated])
        first_violation = np.where(violated & (first_violation < 0), t, first_violation)
        if observe is not None:
            observe(z, u_o, active.copy())
        smoothness.add(u_e, active)
        frozen = ~active
        freeze(z_next, z, active)
        interventions += intervened & active
        active_steps += active
        ends = step_outcome(margins, z_next.physical, active)
        min_margin = np.where(active, np.minimum(min_margin, ends.failure_margin), min_margin)
        failed, completed = ends.failed, ends.completed
        outcome[failed] = int(Outcome.FAILED)
        outcome[completed] = int(Outcome.COMPLETED)
        end_step[failed | completed] = t + 1
        active &= ~(failed | completed)
        z = z_next
        if record:
            xs.append(z.physical)
            bs.append(z.belief)
            ues.append(u_e)
            uos.append(u_o)
            ints.append(intervened & ~frozen)
            _append_code(codes, code, t, frozen)
        if on_step is not None:
            on_step(t)
        if not np.any(active):
            break
    wall = time.perf_counter() - start
    timing = ego.timing() if hasattr(ego, "timing") else None
    completion = np.where(outcome == Outcome.COMPLETED, end_step * scenario.dt, np.nan)
    traj = {}
    if record:
        traj = dict(physical=np.stack(xs, axis=1), belief=np.stack(bs, axis=1),
                    ego_controls=np.stack(ues, axis=1) if ues else None,
                    opponent_controls=np.stack(uos, axis=1) if uos else None,
                    intervened=np.stack(ints, axis=1) if ints else None,
                    intervention_code=np.stack(codes, axis=1) if codes else None)
    return SimulationResult(trials=trials, outcome=outcome, end_step=end_step,
                            completion_time_s=completion, intervention_steps=interventions,
                            active_steps=active_steps,
                            min_failure_margin=min_margin, dt=scenario.dt, wall_time_s=wall,
                            ego_time_s=ego_time, ego_timing=timing,
                            violation_steps=violations, first_violation_step=first_violation,
                            violation_family_steps=family_steps,
                            first_recovery_step=first_recovery if reports_recovery else None,
                            mean_squared_jerk=smoothness.mean_squared_jerk(),
                            steering_sign_changes=smoothness.sign_changes(), **traj)


def concatenate_results(results: list[SimulationResult]) -> SimulationResult:
    """Join results of disjoint trial sets (e.g. from several processes) in the given order.

    Trajectories of different lengths are padded with their final (frozen) state; padded steps
    carry zero controls, no intervention and code -1.
    """
    if not results:
        raise ValueError("expected at least one result, got none")
    if len(results) == 1:
        return results[0]
    cat = {name: np.concatenate([getattr(r, name) for r in results])
           for name in ("trials", "outcome", "end_step", "completion_time_s",
                        "intervention_steps", "active_steps", "min_failure_margin")}
    if all(r.violation_steps is not None for r in results):
        for name in ("violation_steps", "first_violation_step", "violation_family_steps"):
            cat[name] = np.concatenate([getattr(r, name) for r in results])
    if all(r.first_recovery_step is not None for r in results):
        cat["first_recovery_step"] = np.concatenate([r.first_recovery_step for r in results])
    for name in ("mean_squared_jerk", "steering_sign_changes"):
        if all(getattr(r, name) is not None for r in results):
            cat[name] = np.concatenate([getattr(r, name) for r in results])
    traj = {}
    if all(r.physical is not None for r in results):
        steps = max(r.physical.shape[1] for r in results)

        def pad(a, length, zero):
            extra = length - a.shape[1]
            if extra == 0:
                return a
            tail = np.zeros_like(a[:, -1:]) if zero else a[:, -1:]
            return np.concatenate([a, np.repeat(tail, extra, axis=1)], axis=1)

        traj["physical"] = np.concatenate([pad(r.physical, steps, False) for r in results])
        traj["belief"] = np.concatenate([pad(r.belief, steps, False) for r in results])
        for name in ("ego_controls", "opponent_controls", "intervened"):
            parts = [getattr(r, name) for r in results]
            if all(p is not None for p in parts):
                traj[name] = np.concatenate([pad(p, steps - 1, True) for p in parts])
        codes = [r.intervention_code for r in results]
        if any(c is not None for c in codes):
            codes = [np.full((r.num_trials, r.physical.shape[1] - 1), -1, np.int16)
                     if c is None else c for r, c in zip(results, codes, strict=True)]
            traj["intervention_code"] = np.concatenate(
                [np.pad(c, ((0, 0), (0, steps - 1 - c.shape[1])), constant_values=-1)
                 for c in codes])
    timing = None
    if all(r.ego_timing for r in results):
        timing = {k: sum(r.ego_timing[k] for r in results) for k in results[0].ego_timing}
    return SimulationResult(**cat, dt=results[0].dt,
                            wall_time_s=max(r.wall_time_s for r in results),
                            ego_time_s=sum(r.ego_time_s for r in results), ego_timing=timing,
                            **traj)

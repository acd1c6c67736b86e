"""The MPC or the iLQR as a batched ego policy (``games.simulate.EgoPolicy``).

The simulator runs N trials in lock-step; the policy keeps one warm-start record (the last
``PlanResult``) per trial and calls the one planner, built once, trial by trial. A trial's plans
depend only on its own states and its own previous plan, never on the other trials. Each step:

1. predict the opponent over the horizon from the joint state (``planners.prediction``, default
   the MAP hypothesis's set centre held constant; on intersection-neural
   ``planners.intersection``'s predictions, e.g. the predictor's most likely mode);
2. ``plan(ego state, parameters=prediction, warm_start=that trial's last plan)``;
3. apply the plan's ``u0`` (inside the control box whatever the status; see ``planners.plan``).

Trials whose state has failed or completed (the simulator freezes them) are not planned for; they
get the box point nearest to zero, which the simulator ignores.

The policy object holds only its settings until ``reset``: the CasADi problem and solver are built
there (and kept while the scenario stays the same), and dropped when the object is pickled, so
the policy can be sent to worker processes, each of which builds its own solver.

``statistics()`` summarises the calls since ``reset``: counts per (status, source), iterations
and solve times (p50 / p99 / max).

Value-constrained MPC (``first_step``, docs/value_constraint.md): ``first_step(scenario)`` builds a
``planners.FirstStepConstraint`` (the first control's game value condition); each step its
``parameters(z)`` are computed for the running trials and passed to the solve. With
``hand_failures=True`` a trial whose solve did not succeed (``not plan.solved``) gets a NaN
control and is flagged in ``planner_errors()``: a shield around the policy
(``shield.wrappers.ShieldedPolicy``) then applies its fallback with the reason ``PLANNER_ERROR``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from games.joint import JointState
from games.scenario import Scenario
from games.termination import step_outcome

from .crossing import TrackingWeights, crossing_problem
from .ilqr import ILQRConfig, ILQRPlanner
from .intersection import (
    INTERSECTION_PREDICTIONS,
    intersection_problem,
    is_intersection,
    opponent_stage_parameters,
)
from .mpc import MPCConfig, MPCPlanner
from .plan import PlanResult
from .prediction import PREDICTIONS, Prediction, opponent_parameters, predict_opponent

__all__ = ["PlannerPolicy", "PLANNERS"]

PlannerName = Literal["mpc", "ilqr"]
PLANNERS = get_args(PlannerName)


@dataclass
class PlannerPolicy:
    """A nominal planner driving the ego of a crossing or intersection scenario; see the module
    docstring."""

    planner: PlannerName = "mpc"
    """``"mpc"`` (``MPCPlanner``) or ``"ilqr"`` (``ILQRPlanner``)"""
    config: MPCConfig | ILQRConfig | None = None
    """the planner's settings (default: the planner's defaults, with the MPC's NLP functions
    compiled to C, ``MPCConfig(compiled=True)``, as the iLQR is by default: the closed loop is
    where the speed matters; without a C compiler it falls back to the interpreted functions)"""
    prediction: Prediction = "map-constant-velocity"
    """one of ``planners.prediction.PREDICTIONS`` (crossing scenarios) or
    ``planners.intersection.INTERSECTION_PREDICTIONS`` (intersection-neural)"""
    weights: TrackingWeights | None = None
    """tracking cost weights (default ``TrackingWeights()``; on intersection-neural read as in
    ``planners.intersection.intersection_problem``)"""
    collision_margin: float = 0.5
    """added to the scenario's collision radius in the planner's constraint (m)"""
    road_margin: float = 0.1
    """kept from the road edges by the footprint (m)"""
    first_step: Callable | None = None
    """MPC only: ``first_step(scenario) -> FirstStepConstraint``, a value condition on the first
    control (None: the plain MPC)"""
    horizon_value: Callable | None = None
    """MPC with ``first_step`` only: ``horizon_value(scenario) -> HorizonValueConstraint``,
    value rows along the horizon (None: none); its ``context(z)`` is computed for the running
    trials each step and passed to the solve"""
    hand_failures: bool = False
    """give a NaN control (and a ``planner_errors()`` flag) where the solve did not succeed,
    instead of the plan's own fallback (shifted previous plan or stopping controls)"""
    _planner: object = field(default=None, init=False, repr=False)
    _key: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.planner not in PLANNERS:
            raise ValueError(f"planner: expected one of {PLANNERS}, got {self.planner!r}")
        kind = MPCConfig if self.planner == "mpc" else ILQRConfig
        if self.config is None:
            self.config = MPCConfig(compiled=True) if self.planner == "mpc" else ILQRConfig()
        if not isinstance(self.config, kind):
            raise TypeError(f"config: expected a {kind.__name__} for planner {self.planner!r}, "
                            f"got {type(self.config).__name__}")
        if self.first_step is not None and (self.planner != "mpc" or not callable(
                self.first_step)):
            raise ValueError(f"first_step: expected a callable with planner 'mpc', got "
                             f"{self.first_step!r} with planner {self.planner!r}")
        if self.horizon_value is not None and (self.first_step is None or not callable(
                self.horizon_value)):
            raise ValueError(f"horizon_value: expected a callable with a first_step, got "
                             f"{self.horizon_value!r} with first_step {self.first_step!r}")
        if self.prediction not in PREDICTIONS + INTERSECTION_PREDICTIONS:
            raise ValueError(f"prediction: expected one of "
                             f"{tuple(dict.fromkeys(PREDICTIONS + INTERSECTION_PREDICTIONS))}, "
                             f"got {self.prediction!r}")
        self._last: list[PlanResult | None] = []
        self._log: list[tuple] = []  # (status, source, iterations, seconds, value record)
        self._scenario: Scenario | None = None
        self._constraint = None
        self._horizon = None
        self._errors = np.zeros(0, dtype=bool)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.update(_planner=None, _key=None, _scenario=None, _last=[], _log=[],
                     _constraint=None, _horizon=None)
        return state

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def build(self, scenario: Scenario):
        """The planner for ``scenario`` (built on first use, then reused)."""
        key = (scenario.name, scenario.lane_y, scenario.target_speed, scenario.dt)
        if self._planner is None or self._key != key:
            allowed = INTERSECTION_PREDICTIONS if is_intersection(scenario) else PREDICTIONS
            if self.prediction not in allowed:
                raise ValueError(f"prediction: expected one of {allowed} on {scenario.name}, "
                                 f"got {self.prediction!r}")
            build = intersection_problem if is_intersection(scenario) else crossing_problem
            problem = build(scenario, weights=self.weights,
                            collision_margin=self.collision_margin, road_margin=self.road_margin)
            if self.first_step is not None:
                self._constraint = self.first_step(scenario)
                self._horizon = (None if self.horizon_value is None
                                 else self.horizon_value(scenario))
                self._planner = MPCPlanner(problem, self.config, first_step=self._constraint,
                                           horizon_value=self._horizon)
            else:
                kind = MPCPlanner if self.planner == "mpc" else ILQRPlanner
                self._planner = kind(problem, self.config)
            self._key = key
        return self._planner

    def reset(self, scenario: Scenario, initial: JointState, trials, seed: int) -> None:
        self.build(scenario)
        self._scenario = scenario
        self._last = [None] * int(np.asarray(trials).size)
        self._log = []

    def act(self, z: JointState, step: int) -> np.ndarray:
        if self._scenario is None:
            raise RuntimeError("PlannerPolicy.act called before reset")
        sc, planner = self._scenario, self._planner
        physical = np.asarray(z.physical)
        if physical.shape[0] != len(self._last):
            raise ValueError(f"z: expected {len(self._last)} trials (as at reset), got "
                             f"{physical.shape[0]}")
        ended = step_outcome(sc.margins, physical).ended
        ego_state, _ = sc.dynamics.split(physical)
        problem = planner.problem
        controls = np.tile(np.clip(0.0, problem.control_lower, problem.control_upper),
                           (physical.shape[0], 1))
        self._errors = np.zeros(physical.shape[0], dtype=bool)
        running = np.flatnonzero(~ended)
        if running.size == 0:
            return controls
        if is_intersection(sc):
            parameters = opponent_stage_parameters(sc, z[running], self.horizon,
                                                   self.prediction)
        else:
            positions = predict_opponent(sc, z[running], self.horizon, self.prediction)
            parameters = opponent_parameters(positions, present=self.prediction != "none")
        theta = (None if self._constraint is None
                 else np.asarray(self._constraint.parameters(z[running]), dtype=np.float64))
        contexts = (None if self._horizon is None
                    else np.asarray(self._horizon.context(z[running]), dtype=np.float64))
        for j, i in enumerate(running):
            extra = {} if theta is None else {"constraint_parameters": theta[j]}
            if contexts is not None:
                extra["horizon_parameters"] = contexts[j]
            result = planner.plan(ego_state[i], parameters=parameters[j],
                                  warm_start=self._last[i], **extra)
            self._last[i] = result
            controls[i] = result.u0
            if self.hand_failures and not result.solved:
                controls[i] = np.nan
                self._errors[i] = True
            self._log.append((result.status.value, result.source.value, result.iterations,
                              result.solve_time_s, result.value_constraint))
        return controls

    def planner_errors(self) -> np.ndarray:
        """``(N,)``: the trials of the last ``act`` whose control is NaN because their solve
        did not succeed (``hand_failures``; all False otherwise)."""
        return self._errors.copy()

    def last_plans(self) -> list[PlanResult | None]:
        """The latest plan of every trial (None where none was made)."""
        return list(self._last)

    def statistics(self) -> dict:
        """Counts per ``status/source``, iterations and solve times since ``reset``; with a
        ``first_step`` constraint also ``value_constraint``: counts of solves per call
        (``linearisations``), of solved calls whose true value met the margin (``satisfied``) or
        not (``unsatisfied``), and of solved calls with slack > 1e-6 (``slack_positive``)."""
        if not self._log:
            return {"calls": 0}
        times = np.array([entry[3] for entry in self._log])
        iters = np.array([entry[2] for entry in self._log])
        counts = Counter(f"{entry[0]}/{entry[1]}" for entry in self._log)
        return {"calls": len(self._log), "outcomes": dict(counts),
                "solve_time_p50_s": float(np.percentile(times, 50)),
                "solve_time_p99_s": float(np.percentile(times, 99)),
                "solve_time_max_s": float(times.max()), "solve_time_total_s": float(times.sum()),
                "iterations_p50": float(np.percentile(iters, 50)),
                "iterations_max": int(iters.max()), **_constraint_summary(self._log)}


def _constraint_summary(log) -> dict:
    records = [(entry[0], entry[4]) for entry in log if entry[4] is not None]
    if not records:
        return {}
    solved = [r for status, r in records if status == "solved"]
    lin = Counter(r.linearisations for _, r in records)
    return {"value_constraint": {
        "linearisations": {str(k): lin[k] for k in sorted(lin)},
        "satisfied": sum(r.satisfied for r in solved),
        "unsatisfied": sum(not r.satisfied for r in solved),
        "slack_positive": sum(bool(r.slack > 1e-6) for r in solved)}}

"""Nominal controllers: the CasADi MPC and the iLQR (with their plan record), simple tracking
controllers, and non-learned opponent models.

``MPCPlanner`` / ``ILQRPlanner`` solve an ``OptimalControlProblem`` (``crossing_problem(scenario)``
for the crossing egos) and return a ``PlanResult``; ``PlannerPolicy`` runs either as a batched
ego policy in the simulator. See docs/planners.md.
"""

from .crossing import TrackingWeights, crossing_problem
from .ilqr import ILQRConfig, ILQRPlanner
from .lane_keep import FullSpeedAhead, LaneKeeper
from .mpc import MPCConfig, MPCPlanner
from .ocp import LinearDynamics, OptimalControlProblem
from .opponents import NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman
from .plan import Planner, PlanResult, PlanSource, PlanStatus
from .policy import PlannerPolicy
from .prediction import opponent_parameters, predict_opponent
from .value_constraint import (
    FirstStepConstraint,
    HorizonValueConstraint,
    LinearisedValueConstraint,
    ValueConstraintRecord,
)

__all__ = [
    "FirstStepConstraint", "FullSpeedAhead", "HorizonValueConstraint", "ILQRConfig",
    "ILQRPlanner", "LaneKeeper",
    "LinearDynamics", "LinearisedValueConstraint", "MPCConfig",
    "MPCPlanner", "NoisilyRationalHuman", "OptimalControlProblem", "Planner", "PlanResult",
    "PlanSource", "PlanStatus",
    "PlannerPolicy", "RandomInBound", "ScriptedDeceptiveHuman", "TrackingWeights",
    "ValueConstraintRecord", "crossing_problem", "opponent_parameters", "predict_opponent",
]

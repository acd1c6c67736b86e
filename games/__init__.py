"""The game model: dynamics, margins, hypotheses, belief updaters, inferred bound, scenarios and
the batched simulator. Pure numpy; imports nothing else of the library.

Sign convention: margins and values >= 0 are safe. Arrays are batch-first ``(..., n)``.
"""

from . import simulate  # the batched simulator: games.simulate.simulate(...)
from .belief import BayesianUpdater, BeliefUpdater
from .dynamics import (
    Bicycle4D,
    Bicycle5D,
    CrossingDynamics,
    CrossingHuman1D,
    Human2D,
    PointMass3D,
)
from .hypotheses import (
    BeliefBoxSet,
    BoxSet,
    GoalBandSet,
    Hypothesis,
    HypothesisFamily,
    HypothesisSpace,
    InferredBound,
    project_onto_union,
)
from .joint import JointDynamics, JointState
from .scenario import InitialDistribution, Scenario
from .scenarios import describe_scenarios, register_scenario, scenario, scenario_names
from .termination import StepOutcome, freeze, step_outcome

__all__ = [
    "BayesianUpdater", "BeliefUpdater", "BeliefBoxSet", "Bicycle4D", "Bicycle5D",
    "CrossingDynamics", "CrossingHuman1D", "Human2D", "PointMass3D", "BoxSet", "GoalBandSet",
    "Hypothesis", "HypothesisFamily",
    "HypothesisSpace", "InferredBound", "project_onto_union", "JointDynamics", "JointState",
    "InitialDistribution", "Scenario", "describe_scenarios", "register_scenario", "scenario",
    "scenario_names", "simulate", "StepOutcome", "freeze", "step_outcome",
]

"""Nominal controllers: simple tracking controllers and non-learned opponent models.

(The CasADi MPC and the iLQR come with the planner issue.)
"""

from .lane_keep import LaneKeeper
from .opponents import NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman

__all__ = ["LaneKeeper", "NoisilyRationalHuman", "RandomInBound", "ScriptedDeceptiveHuman"]

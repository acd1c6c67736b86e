"""Why the shield returned the control it returned (``ShieldDecision.reason``)."""

from __future__ import annotations

import enum

__all__ = ["Reason"]


class Reason(enum.IntEnum):
    CERTIFIED = 0
    LATCHED = 1
    SWITCHED = 2
    BLENDED = 3
    BLEND_INFEASIBLE = 4
    BLEND_SOLVER_ERROR = 5
    BLEND_RECHECK_FAILED = 6
    NONFINITE_VALUE = 7
    BAD_NOMINAL = 8
    BAD_STATE = 9
    MONITOR_ERROR = 10
    FALLBACK_ERROR = 11
    OUTPUT_GUARD = 12
    PLANNER_ERROR = 13

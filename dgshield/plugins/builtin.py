"""The model's own egos and opponents (``planners``' lane keeper and scripted humans)."""

from __future__ import annotations

from planners import LaneKeeper, NoisilyRationalHuman, RandomInBound, ScriptedDeceptiveHuman

from ..registry import register_ego, register_opponent


def register() -> None:
    """Register the lane keeper and the scripted humans (plug-in entry)."""
    register_ego("lane-keep", lambda scenario, **kw: LaneKeeper(**kw),
                 "proportional lane keeping at the scenario's target speed")
    register_opponent("noisily-rational", lambda scenario, **kw: NoisilyRationalHuman(**kw),
                      "LQR walk to a hidden goal with bounded noise, inside its hidden type's box")
    register_opponent("random", lambda scenario, **kw: RandomInBound(**kw),
                      "uniform within the inferred control bound")
    register_opponent("deceptive", lambda scenario, **kw: ScriptedDeceptiveHuman(**kw),
                      "heads for the ego, alternating type-typical actions (projected)")

"""The CasADi MPC and the iLQR as named egos."""

from __future__ import annotations

from ..registry import register_ego


def _planner_ego(kind: str, options: dict):
    from planners import PlannerPolicy

    return PlannerPolicy(planner=kind, **options)


def register() -> None:
    """Register the planners as egos (plug-in entry)."""
    register_ego("mpc", lambda scenario, **kw: _planner_ego("mpc", kw),
                 "CasADi MPC (fatrop, N = 20) tracking lane and speed, avoiding the MAP-predicted "
                 "opponent")
    register_ego("ilqr", lambda scenario, **kw: _planner_ego("ilqr", kw),
                 "compiled iLQR (box-DDP + augmented Lagrangian, N = 20), same problem as mpc")

"""intersection-neural's egos and opponents that need no trained values (``planners.intersection``,
``planners.intersection_opponents``, ``learned_values.predictor.drivers``).

Egos (on intersection-neural and intersection-neural-free only):

* ``ilqr``: the compiled iLQR re-planning every step on the predictor's most likely mode (the
  paper's iLQR baseline; on the crossing scenarios the name keeps its crossing planner);
* ``ilqr-robust``: the same iLQR avoiding the swept set of the whole opponent box;
* ``lane-keep``: lane keeping at the target speed, ignoring the opponent;
* ``brake``: full braking to a standstill, keeping the lane (never enters the intersection);
* ``generator-driver``: the data generator's ego driver (IDM along the lane, braking for a car
  turning across it).

Opponents:

* ``generator-drivers``: the data generator's drivers replayed (one per trial, behaviour, route
  and parameters drawn from (seed, trial); non-adversarial, not projected);
* ``greedy-adversary``: the greedy collision seeker inside the inferred bound (projected);
* ``greedy-adversary-unprojected``: its twin over the whole physical box (not projected).
"""

from __future__ import annotations

from ..registry import register_for_scenarios, register_opponent

SCENARIOS = ("intersection-neural", "intersection-neural-free")


def _only_here(what: str, scenario) -> None:
    if scenario.name not in SCENARIOS:
        raise ValueError(f"{what}: expected one of {SCENARIOS}, got {scenario.name!r}")


# the robust plans are infeasible most of the time (the swept set of the whole opponent box
# covers the road ahead) and then fall back to braking whatever the budget: 15 iterations in 2
# outer rounds (instead of 100 in 6) lose nothing and make it about 5 times faster
_ROBUST_CONFIG = {"max_iterations": 15, "al_iterations": 2}


def _ilqr(prediction: str, config: dict | None = None):
    def factory(scenario, **kw):
        from planners import ILQRConfig, PlannerPolicy

        if config is not None:
            kw.setdefault("config", ILQRConfig(**config))
        return PlannerPolicy(planner="ilqr", **{"prediction": prediction, **kw})
    return factory


def _lane_keep(scenario, **kw):
    from planners.intersection import IntersectionLaneKeeper

    return IntersectionLaneKeeper(**kw)


def _brake(scenario, **kw):
    from planners.intersection import IntersectionBraker

    return IntersectionBraker(**kw)


def _generator_ego(scenario, **kw):
    from learned_values.predictor.drivers import DriverEgo

    _only_here("generator-driver", scenario)
    return DriverEgo(**kw)


def _generator_opponent(scenario, **kw):
    from learned_values.predictor.drivers import DriverOpponent

    _only_here("generator-drivers", scenario)
    return DriverOpponent(**kw)


def _greedy(region: str):
    def factory(scenario, **kw):
        from planners.intersection_opponents import GreedyAdversary

        _only_here(f"greedy adversary ({region})", scenario)
        return GreedyAdversary(region=region, **kw)
    return factory


def register() -> None:
    """Register intersection-neural's egos and opponents (plug-in entry)."""
    register_for_scenarios("ego", "ilqr", SCENARIOS, _ilqr("most-likely-mode"),
                           "intersection-neural: re-planning every step on the predictor's most "
                           "likely mode")
    register_for_scenarios("ego", "ilqr-robust", SCENARIOS, _ilqr("reachable-set", _ROBUST_CONFIG),
                           "intersection-neural: compiled iLQR avoiding the swept set of the "
                           "whole opponent box (robust)")
    register_for_scenarios("ego", "lane-keep", SCENARIOS, _lane_keep,
                           "intersection-neural: pure pursuit of the lane at the target speed")
    register_for_scenarios("ego", "brake", SCENARIOS, _brake,
                           "intersection-neural: full braking to a standstill in the lane")
    register_for_scenarios("ego", "generator-driver", SCENARIOS, _generator_ego,
                           "intersection-neural: the data generator's IDM ego driver")
    register_for_scenarios("opponent", "generator-drivers", SCENARIOS, _generator_opponent,
                           "intersection-neural: the data generator's drivers replayed "
                           "(non-adversarial, not projected)")
    register_opponent("greedy-adversary", _greedy("bound"),
                      "intersection-neural: greedy collision seeker inside the inferred bound "
                      "(projected)")
    register_opponent("greedy-adversary-unprojected", _greedy("physical"),
                      "intersection-neural: greedy collision seeker over the whole physical box "
                      "(not projected)")

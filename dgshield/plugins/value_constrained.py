"""``mpc-vc``: the value-constrained MPC, shielded by its value source's own shield.

The ego ``mpc-vc`` on crossing-5d, crossing-18d and intersection-neural is::

    ShieldedPolicy(PlannerPolicy("mpc", first_step=ValueCondition(...), hand_failures=True),
                   make_shield("deception-game", scenario))

The MPC's first control must satisfy the one-step game value condition ``Q(z, u_0) >= margin``
of the Deception Game value source (an exact L1-penalised soft constraint,
``planners.value_constraint``); the post-hoc shield stays in the loop as the last line of
defence: a solve that does not succeed hands its step to the shield's fallback (reason
``PLANNER_ERROR``), and a control whose constraint was relaxed (slack > 0) is checked by the
shield like any nominal control. So ``mpc-vc`` is never less safe than ``mpc+deception-game``:
every control it applies passed the same shield.

Q per scenario:

* crossing-5d: the exact grid value (``GridValueSource``, with its rule outside the reach-avoid
  set: the avoid-only value shifted down by ``avoid_offset`` where it applies), as the rows of
  ``learned_values.grid.casadi_value.OneStepGridQ`` (a re-parameterised window, no 60 M-node
  interpolant).
* crossing-18d: the learned critic (twin minimum at the opponent actor's action) by sequential
  linearisation (``planners.LinearisedValueConstraint``): ``Q`` and ``dQ/du`` are evaluated
  outside the NLP (the shield's compiled batch-1 kernels ``shield.fast_networks``, else
  ``LearnedGame.q_value_and_gradient``), the NLP's row is ``c + g . (u_0 - ubar)`` with 5
  parameters and compiles like the plain MPC's. (The critic inside the NLP, its 346 134 weights
  as parameters of an interpreted call node, took 0.8 s per solve; its C code did not compile.)
* intersection-neural: the learned mode critic of ``dgshield.plugins.learned_intersection``
  (checkpoint ``intersection-neural/deception``; ``ModeGame``: the twin minimum at the adversary's
  answer to ``u_0``), by the same sequential linearisation, ``Q`` and ``dQ/du`` from
  ``ModeGame.q_value_and_gradient`` (the total derivative through the adversary's answer,
  hand-derived in numpy on the value source's numpy backend; ``shield.fast_networks`` has no kernels
  for the mode networks), the row in the ego's problem of ``planners.intersection`` (the MPC's
  first-step rows are problem-agnostic). The scenario must carry the checkpoint's learning dynamics
  (``games.scenario("intersection-neural", updater=load_updater())``); without a checkpoint
  ``mpc-vc`` raises the value source's ValueError (how to train one, ``DGSHIELD_CHECKPOINTS``). The
  planner's options are the plain ``mpc``'s (prediction ``map-constant-velocity`` unless
  ``prediction=`` says otherwise), as for ``mpc+deception-game``.

Optionally (``horizon_stages``, crossing-5d only), ``V(x_k, b) >= margin`` along the horizon
with the belief frozen at the current one and the opponent at the MPC's own prediction
(``planners.HorizonValueConstraint`` with the rows of
``learned_values.grid.casadi_value.HorizonGridValue``; the same variant and avoid-branch shift
as the first-step rows at the current state), each stage an exact L1 soft constraint.

The margin: the shield's own (``margin`` of a value monitor, 0 for intersection-neural's
uncalibrated checkpoint; for a rollout monitor, whose certificate is not a one-step value, its
``terminal_margin``), plus ``margin_offset`` so that a solution at the solver's tolerance still
passes the shield.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..registry import (
    artifacts,
    make_shield,
    make_value_source,
    register_ego_shield,
    register_for_scenarios,
)

__all__ = ["ValueCondition", "HorizonCondition", "shield_margin", "register"]

SCENARIOS = ("crossing-5d", "crossing-18d", "intersection-neural")
VALUE_SOURCE = "deception-game"  # the value source mpc-vc constrains by and is shielded by


def shield_margin(shield) -> float:
    """The one-step value the shield asks of a nominal control (see the module docstring)."""
    config = shield.config
    if config.monitor == "value" or config.terminal_margin is None:
        return float(config.margin)
    return float(config.terminal_margin)


@dataclass(frozen=True)
class ValueCondition:
    """``ValueCondition(...)(scenario) -> planners.FirstStepConstraint`` for the value source
    ``value`` (picklable: the policy rebuilds it in each worker)."""

    value: str = "deception-game"
    margin: float | None = None
    """None: ``shield_margin`` of the source's shield"""
    margin_offset: float = 1e-3
    penalty: float = 1e4
    """rho of the exact L1 penalty"""
    max_linearisations: int = 4
    """crossing-18d (network value, linearised per solve): solves per planner call at most"""

    def __call__(self, scenario):
        from planners.value_constraint import FirstStepConstraint

        source = make_value_source(self.value, scenario)
        margin = (shield_margin(source.shield(scenario)) if self.margin is None
                  else float(self.margin)) + self.margin_offset
        vf = source.value_function
        if scenario.name == "crossing-5d":
            return _grid_constraint(vf, margin, self.penalty, FirstStepConstraint)
        if hasattr(vf, "network_description") or hasattr(vf, "q_value_and_gradient"):
            from planners.value_constraint import LinearisedValueConstraint

            return _network_constraint(scenario, vf, margin, self.penalty,
                                       self.max_linearisations, LinearisedValueConstraint)
        raise ValueError(f"mpc-vc: expected the crossing-5d grid value or a network game (with "
                         f"network_description or q_value_and_gradient) as the value function "
                         f"of {self.value!r}, got {type(vf).__name__}")


@dataclass(frozen=True)
class HorizonCondition:
    """``HorizonCondition(...)(scenario) -> planners.HorizonValueConstraint``: ``V(x_k, frozen
    belief) >= margin`` at ``stages`` of the value source ``value`` (crossing-5d grid values
    only; picklable)."""

    value: str = "deception-game"
    stages: tuple = tuple(range(2, 21))
    margin: float | None = None
    """None: ``shield_margin`` of the source's shield"""
    margin_offset: float = 1e-3
    penalty: float = 1e4
    window: tuple = (8, 4, 6)
    """nodes of each stage's (p_y, v, p_x) window (``HorizonGridValue``)"""

    def __call__(self, scenario):
        from learned_values.grid.casadi_value import HorizonGridValue
        from planners.value_constraint import HorizonValueConstraint

        from .grid_sources import GridValueSource

        if scenario.name != "crossing-5d":
            raise ValueError(f"horizon_stages: expected scenario crossing-5d (the grid value; "
                             f"no horizon value of a learned critic yet), got {scenario.name!r}")
        source = make_value_source(self.value, scenario)
        margin = (shield_margin(source.shield(scenario)) if self.margin is None
                  else float(self.margin)) + self.margin_offset
        vf = source.value_function
        if not isinstance(vf, GridValueSource):
            raise ValueError(f"horizon_stages: expected a GridValueSource, got "
                             f"{type(vf).__name__}")
        variant = _variant_of(vf)
        values = vf.values.values
        rows = HorizonGridValue(values[variant], self.window)
        stages = tuple(int(k) for k in self.stages)

        def context(z):
            _, avoid = vf._split(z)
            flag = np.zeros((z.physical.shape[0], 1))
            flag[avoid] = 1.0
            return np.concatenate([np.atleast_2d(z.belief), flag], axis=1)

        def parameters(ctx, X, P):
            ks = np.asarray(stages)
            avoid = ctx[-1] > 0.5
            value = values[f"{variant}-avoid"] if avoid else values[variant]
            return rows.stage_parameters(value, ctx[:-1], P[ks, 1], P[ks, 2], X[ks],
                                         -vf.avoid_offset if avoid else 0.0)

        return HorizonValueConstraint(
            rows=rows.rows, margin=margin, stages=stages, parameters=parameters,
            context=context, penalty=self.penalty,
            describe={"v": "crossing-5d grid value at the planned states, belief frozen, "
                           "opponent predicted (HorizonGridValue)", "variant": variant,
                      "stages": list(stages), "window": list(self.window)})


def _variant_of(source) -> str:
    order = {"map": None, "contingency": None, "robust": "robust",
             "deception-game": "deception-game"}
    variant = order[source.baseline]
    if variant is None:
        raise ValueError(f"mpc-vc: expected a single-variant baseline (robust, deception-game), "
                         f"got {source.baseline!r}")
    return variant


def _grid_constraint(source, margin, penalty, kind):
    from learned_values.grid.casadi_value import OneStepGridQ

    from .grid_sources import GridValueSource

    if not isinstance(source, GridValueSource):
        raise ValueError(f"mpc-vc: expected a GridValueSource, got {type(source).__name__}")
    variant = _variant_of(source)
    values = source.values.values
    rows = OneStepGridQ(values[variant])

    def parameters(z):
        ra, av = source._split(z)
        theta = np.empty((z.physical.shape[0], rows.parameter_dim))
        if ra.size:
            theta[ra] = rows.parameters(values[variant], z[ra], 0.0)
        if av.size:
            theta[av] = rows.parameters(values[f"{variant}-avoid"], z[av], -source.avoid_offset)
        return theta

    return kind(rows=rows.rows, margin=margin, parameters=parameters, penalty=penalty,
                describe={"q": "crossing-5d grid one-step value (OneStepGridQ)",
                          "variant": variant, "outside": source.outside})


def _network_constraint(scenario, game, margin, penalty, max_linearisations, kind):
    """The learned critic's condition by sequential linearisation
    (``planners.LinearisedValueConstraint``): ``Q`` and ``dQ/du`` of the twin minimum at the
    opponent actor's (adversary's) action come from ``_NetworkValue`` (the shield's compiled
    batch-1 kernels, or the game's ``q_value_and_gradient``: ``LearnedGame``'s, ``ModeGame``'s),
    outside the NLP, whose row has ``1 + 2 m`` parameters (5 for the bicycles' 2 controls)."""
    n, nb = scenario.dynamics.state_dim, scenario.hypotheses.belief_dim
    value = _NetworkValue(game, n, nb)
    return kind(value_and_gradient=value, control_dim=scenario.dynamics.ego.control_dim,
                context_dim=n + nb, margin=margin, parameters=_context, penalty=penalty,
                max_linearisations=max_linearisations,
                describe={"q": f"learned twin critic, linearised per solve (Q and dQ/du of "
                               f"{type(game).__name__}'s networks outside the NLP)",
                          "evaluator": value.evaluator,
                          "max_linearisations": max_linearisations})


def _context(z) -> np.ndarray:
    """``(B, n + nb)``: the physical state and the belief of each joint state."""
    return np.concatenate([np.atleast_2d(z.physical), np.atleast_2d(z.belief)], axis=1)


class _NetworkValue:
    """``(context (n + nb,), u (m,)) -> (Q, dQ/du)`` of a network game at one joint state: the
    compiled kernels of ``shield.fast_networks`` (``q_and_gradient``, agreeing with the numpy
    networks to float32 rounding) where they run, else the game's ``q_value_and_gradient``
    (``LearnedGame``'s numpy back-propagation; ``ModeGame``'s numpy forward-mode derivative,
    or torch autograd on its torch backend: ``program_of`` is None for a game without
    ``network_description``). ``evaluator`` records which."""

    def __init__(self, game, n: int, nb: int):
        from shield import fast_networks

        self.game, self.n, self.nb = game, n, nb
        program = fast_networks.program_of(game)
        self._arrays = None if program is None else program.arrays
        self._kernel = fast_networks.q_and_gradient
        self._grad = np.empty(np.size(game.scenario.dynamics.ego.control_lower))
        self.evaluator = ("shield.fast_networks" if program is not None
                          else f"{type(game).__name__}.q_value_and_gradient")

    def __call__(self, context, u):
        context = np.asarray(context, dtype=np.float64)
        x, b = context[:self.n], context[self.n:]
        u = np.ascontiguousarray(u, dtype=np.float64)
        if self._arrays is not None:
            q = self._kernel(self._arrays, np.ascontiguousarray(x), np.ascontiguousarray(b), u,
                             self._grad)
            return float(q), self._grad.copy()
        from games.joint import JointState

        q, grad = self.game.q_value_and_gradient(JointState(x[None], b[None]), u[None])
        return float(q[0]), np.asarray(grad[0], dtype=np.float64)


def _mpc_vc(scenario, *, value: str = VALUE_SOURCE, margin: float | None = None,
            margin_offset: float = 1e-3, penalty: float = 1e4, max_linearisations: int = 4,
            horizon_stages: tuple | None = None, horizon_margin_offset: float | None = None,
            horizon_penalty: float = 1e4, shield_config=None,
            shield_overrides: dict | None = None, **options):
    from planners import PlannerPolicy
    from shield.wrappers import ShieldedPolicy

    if scenario.name not in SCENARIOS:
        raise ValueError(f"mpc-vc: expected one of the scenarios {SCENARIOS}, got "
                         f"{scenario.name!r}")
    condition = ValueCondition(value, margin, margin_offset, penalty, max_linearisations)
    horizon = None
    if horizon_stages is not None:
        horizon = HorizonCondition(
            value, tuple(horizon_stages), margin,
            margin_offset if horizon_margin_offset is None else horizon_margin_offset,
            horizon_penalty)
        horizon(scenario)  # a clear error now (not in a worker) for a scenario without one
    nominal = PlannerPolicy(planner="mpc", first_step=condition, horizon_value=horizon,
                            hand_failures=True, **options)
    shield = make_shield(value, scenario, shield_config=shield_config,
                         shield_overrides=shield_overrides)
    return ShieldedPolicy(nominal, shield)


def register() -> None:
    """Register ``mpc-vc`` for the crossing scenarios and intersection-neural (plug-in)."""
    register_for_scenarios("ego", "mpc-vc", SCENARIOS, _mpc_vc,
                           "value-constrained MPC: the first control keeps the Deception Game "
                           "one-step value >= the shield's margin (exact L1 soft constraint), "
                           "shielded by make_shield('deception-game') as the last line of "
                           "defence (crossing-5d grid, crossing-18d learned critic, "
                           "intersection-neural learned mode critic)",
                           artifacts=lambda scenario: artifacts("value source", "deception-game",
                                                                scenario))
    register_ego_shield("mpc-vc", VALUE_SOURCE)

"""Network families of the ISAACS trainer: which networks a scenario's game is trained with.

The trainer (``sac.Learner``, ``trainer.Trainer``, ``leaderboard``, ``checkpoint``) talks to its
three networks through one small interface, whatever their architecture::

    ego.sample(obs) -> (u_e, log_prob)       ego.deterministic(obs) -> u_e
    opponent_sample(opponent, obs, u_e)      opponent_deterministic(opponent, obs, u_e)
    critic(obs, u_e, u_o) -> (2, B)

and ``family_for(scenario, game)`` picks the family from the scenario's belief layout:

* ``"flat"``: ``networks.GaussianActor`` actors and ``networks.TwinCritic`` over the flat
  observation (crossing-5d, crossing-18d, every robust game). The opponent does not see the
  ego's action (``u_e`` is ignored), as before this module existed; nothing about those runs
  changed.
* ``"mode"``: the permutation-invariant networks of ``mode_networks`` on a mode belief
  (``games.modes``: one hypothesis family named ``"mode"`` whose belief is the mode layout, as on
  ``intersection-neural`` and ``-free``) in the deception game: ``ModeEgoActor``,
  ``ModeAdversary`` (its actions lie in the inferred bound by construction; on a game with an
  admissible set it reads the admissible box from the observation's last ``2 m_o`` columns,
  ``vec_env.observe``) and ``TwinModeCritic``. The networks normalise the physical state only
  (the first ``n`` entries of the trainer's normaliser).

``ego_only_margins(scenario)`` is the game without the opponent of the static pretraining
phase (``PhaseConfig`` kind ``"pretrain-static"``): the scenario's failure terms without the
``"collision"`` term (on intersection-neural: the road margin), the same target.

``learning_dynamics(scenario)`` is the identity of the scenario's belief updater (the classes
and a SHA-256 of the predictor's weights), which a mode checkpoint records and loading checks.
"""

from __future__ import annotations

import hashlib
from typing import Literal, get_args

import numpy as np
import torch
from torch import nn

from games.scenario import Scenario

from .config import TrainConfig
from .networks import GaussianActor, Normalizer, TwinCritic

__all__ = ["FAMILIES", "family_for", "build_networks", "opponent_sample",
           "opponent_deterministic", "ObservedModeAdversary", "learning_dynamics",
           "mode_layout_of", "EgoOnlyMargins", "ego_only_margins",
           "with_failure_variant"]

Family = Literal["flat", "mode"]
FAMILIES = get_args(Family)


def mode_layout_of(scenario: Scenario):
    """The ``games.modes.ModeLayout`` of a mode-belief scenario, or None for any other belief."""
    from games.modes import ModeLayout

    space = scenario.hypotheses
    if len(space.families) != 1 or space.families[0].name != "mode":
        return None
    n = scenario.dynamics.state_dim
    k = space.families[0].size
    m = scenario.dynamics.opponent.control_dim
    past = space.belief_dim - k * (1 + m)  # the (history - 1) past frames of n entries each
    if n < 1 or past < 0 or past % n:
        return None
    history = past // n + 1
    layout = ModeLayout(num_modes=k, history=history, state_dim=n, action_dim=m)
    return layout if layout.belief_dim == space.belief_dim else None


def family_for(scenario: Scenario, game: str) -> Family:
    """``"mode"`` for the deception game on a mode belief, ``"flat"`` otherwise (docstring)."""
    if game == "deception" and mode_layout_of(scenario) is not None:
        return "mode"
    return "flat"


class ObservedModeAdversary(nn.Module):
    """``ModeAdversary`` on the trainer's observation: ``obs = [x | b | A_lower | A_upper]``
    where the game has an admissible set (``vec_env.observe``), ``[x | b]`` otherwise."""

    def __init__(self, net):
        super().__init__()
        self.net = net
        self.action_dim = int(net.inputs.layout.action_dim)

    def _split(self, obs: torch.Tensor):
        if not self.net.admissible:
            return obs, None
        m = self.action_dim
        return obs[..., :-2 * m], (obs[..., -2 * m:-m], obs[..., -m:])

    def sample(self, obs: torch.Tensor, u_ego: torch.Tensor):
        z, adm = self._split(obs)
        return self.net.sample(z, u_ego, adm)

    def deterministic(self, obs: torch.Tensor, u_ego: torch.Tensor) -> torch.Tensor:
        z, adm = self._split(obs)
        return self.net.deterministic(z, u_ego, adm)


def opponent_sample(opponent: nn.Module, obs: torch.Tensor, u_ego: torch.Tensor):
    """A sample and its log-probability of either family's opponent (the flat one ignores the
    ego's action)."""
    if isinstance(opponent, ObservedModeAdversary):
        return opponent.sample(obs, u_ego)
    return opponent.sample(obs)


def opponent_deterministic(opponent: nn.Module, obs: torch.Tensor,
                           u_ego: torch.Tensor) -> torch.Tensor:
    if isinstance(opponent, ObservedModeAdversary):
        return opponent.deterministic(obs, u_ego)
    return opponent.deterministic(obs)


def build_networks(scenario: Scenario, cfg: TrainConfig, centre, scale,
                   generator: torch.Generator | None = None):
    """``(family, ego, opponent, critic)`` of the scenario's game, freshly initialised."""
    from .vec_env import observation_names

    ego_m, opp_m = scenario.dynamics.ego, scenario.dynamics.opponent
    ego_box = (ego_m.control_lower, ego_m.control_upper)
    opp_box = (opp_m.control_lower, opp_m.control_upper)
    net = cfg.network
    family = family_for(scenario, cfg.game.game)
    if family == "flat":
        obs_dim = len(observation_names(scenario, cfg.game))
        ego = GaussianActor(obs_dim, *ego_box, net.actor_hidden, Normalizer(centre, scale),
                            net.log_std_bounds)
        opponent = GaussianActor(obs_dim, *opp_box, net.actor_hidden, Normalizer(centre, scale),
                                 net.log_std_bounds)
        critic = TwinCritic(obs_dim, ego_box, opp_box, net.critic_hidden,
                            Normalizer(centre, scale), generator=generator)
        return family, ego, opponent, critic
    from .mode_networks import ModeAdversary, ModeEgoActor, TwinModeCritic

    space = scenario.hypotheses
    layout = mode_layout_of(scenario)
    n = scenario.dynamics.state_dim
    norm = Normalizer(np.asarray(centre)[:n], np.asarray(scale)[:n])
    threshold = float(space.families[0].threshold)
    half = _mode_half_width(space)
    hidden, head = int(net.mode_hidden), tuple(int(h) for h in net.mode_head)
    ego = ModeEgoActor(layout, norm, ego_box, opp_box, threshold, hidden, head)
    adversary = ModeAdversary(layout, norm, ego_box, opp_box, threshold, half, hidden, head,
                              net.log_std_bounds, admissible=space.admissible is not None)
    critic = TwinModeCritic(layout, norm, ego_box, opp_box, threshold, ego_m.state_dim, hidden,
                            head)
    return family, ego, ObservedModeAdversary(adversary), critic


def _mode_half_width(space) -> np.ndarray:
    """The half width of the mode boxes (``BeliefBoxSet.half_width`` of the mode family)."""
    widths = {tuple(float(w) for w in getattr(h.control_set, "half_width", ()))
              for h in space.families[0].hypotheses}
    if len(widths) != 1:
        raise ValueError(f"scenario: expected mode boxes of one half width, got {sorted(widths)}")
    return np.array(widths.pop())


def learning_dynamics(scenario: Scenario) -> dict:
    """The identity of the scenario's belief updater: its class, its predictor's class and a
    SHA-256 of what the predictor computes with (the weights and biases of a neural predictor;
    the repr of a parameter-only one such as ``ConstantTurnRatePredictor``) and the tracker."""
    updater = scenario.game.updater
    predictor = getattr(updater, "predictor", None)
    digest = hashlib.sha256()
    net = getattr(predictor, "_net", None)
    if net is not None and hasattr(net, "weights"):
        for arr in (*net.weights, *net.biases):
            a = np.ascontiguousarray(arr)
            digest.update(str((a.dtype.str, a.shape)).encode())
            digest.update(a.tobytes())
        digest.update(repr(getattr(net, "cfg", None)).encode())
    else:
        digest.update(repr(predictor).encode())
    digest.update(repr(getattr(updater, "tracker", None)).encode())

    def name(obj) -> str | None:
        return None if obj is None else f"{type(obj).__module__}.{type(obj).__qualname__}"

    return {"updater": name(updater), "predictor": name(predictor),
            "sha256": digest.hexdigest()}


class EgoOnlyMargins:
    """The scenario's margins without the opponent: ``failure`` is the minimum of the failure
    terms other than ``"collision"``, ``target`` the scenario's (``ego_only_margins``)."""

    def __init__(self, margins):
        self.margins = margins

    def failure(self, state: np.ndarray) -> np.ndarray:
        terms = self.margins.failure_terms(state)
        rest = [v for k, v in terms.items() if k != "collision"]
        out = rest[0]
        for v in rest[1:]:
            out = np.minimum(out, v)
        return out

    def target(self, state: np.ndarray) -> np.ndarray:
        return self.margins.target(state)


def ego_only_margins(scenario: Scenario) -> EgoOnlyMargins:
    """The margins of the static pretraining phase; a scenario whose margins do not name a
    ``"collision"`` term besides others (``failure_terms``) is refused."""
    margins = scenario.margins
    terms = getattr(margins, "failure_terms", None)
    probe = np.asarray(scenario.sample_initial(0, range(1)).physical)
    names = set(terms(probe)) if callable(terms) else set()
    if "collision" not in names or len(names) < 2:
        raise ValueError(f"scenario: expected margins with a 'collision' failure term and an "
                         f"ego-only one (failure_terms) for the static pretraining phase, got "
                         f"{sorted(names) or 'none'} on {scenario.name!r}")
    return EgoOnlyMargins(margins)


def with_failure_variant(scenario: Scenario, name: str) -> Scenario:
    """``scenario`` with the stricter failure set ``name`` of its margins (``margins.variant``;
    ``GameConfig.failure_variant``): the game the value is trained on. The scenario's name,
    dynamics and starts are unchanged, so the checkpoint serves the scenario itself."""
    from dataclasses import replace

    variant = getattr(scenario.margins, "variant", None)
    if not callable(variant):
        raise ValueError(f"failure_variant: expected a scenario whose margins offer variants "
                         f"(margins.variant), got {name!r} on {scenario.name!r}, which offers "
                         f"none")
    return replace(scenario, margins=variant(name))

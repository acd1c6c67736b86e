r"""ISAACS' leaderboard: which opponents to keep and train against, and which ego to ship.

Leaderboard (joint phase, every ``check_every_rounds`` rounds, on fixed evaluation starts drawn
once per run): the deterministic current ego is rolled out against the zero opponent, every stored
opponent and the current one, all in one batch. Opponents are scored by the current ego's safe rate
against them (lower is stronger); the current opponent replaces the weakest stored one when it is
stronger (or the board is not full). Egos are ranked by ``LeaderboardConfig.ego_rule``: "safe",
their worst-case (then mean) safe rate, or "safe-progress", the egos whose worst-case failure
rate is within ``max_failure`` of the best one's first, by how often they reach the target in
time (a time-out is safe, so "safe" alone prefers an ego that stops); the best ``keep_egos``
are kept with the critic of their time. At the end every stored ego plays every stored
opponent; the bundled opponent is the one with the lowest mean safe rate, the bundled ego the
best under the same rule (the authors shipped the last iterate).

``update_board`` is one check of the joint phase, ``select`` the final all-against-all selection;
the rule that ranks egos is ``LeaderboardConfig.ego_key`` (config.py).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch

from .families import opponent_deterministic
from .networks import GaussianActor
from .vec_env import evaluate_outcomes

__all__ = ["Board", "torch_policy", "torch_opponent_policy", "snapshot", "opponent_policy",
           "update_board", "select"]

def torch_policy(actor: GaussianActor):
    """The ego's deterministic policy ``obs -> u_e`` (numpy float64)."""
    @torch.inference_mode()
    def act(obs: np.ndarray) -> np.ndarray:
        return actor.deterministic(torch.from_numpy(obs.astype(np.float32))).numpy().astype(
            np.float64)

    return act


def torch_opponent_policy(actor: torch.nn.Module):
    """An opponent's deterministic policy ``(obs, u_e) -> u_o`` (either family, ``families``)."""
    @torch.inference_mode()
    def act(obs: np.ndarray, u_ego: np.ndarray) -> np.ndarray:
        f32 = np.float32
        return opponent_deterministic(actor, torch.from_numpy(obs.astype(f32)),
                                      torch.from_numpy(u_ego.astype(f32))).numpy().astype(
            np.float64)

    return act


def snapshot(module: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@dataclass
class Board:
    """Leaderboard entries: opponents ``{id, step, state, safe_rate}``, egos ``{id, step, ego,
    critic, worst, mean}``."""

    opponents: list = field(default_factory=list)
    egos: list = field(default_factory=list)
    next_id: int = 0
    history: list = field(default_factory=list)


def opponent_policy(learner, state: dict):
    """The deterministic policy of a stored opponent's weights."""
    actor = copy.deepcopy(learner.opponent)
    actor.load_state_dict(state)
    return torch_opponent_policy(actor)


def ego_key(lb, entry: dict, best_worst_safe: float) -> tuple:
    """``lb.ego_key`` of a stored ego; entries stored by a run before the progress fields read
    as never reaching the target."""
    return lb.ego_key(entry["worst"], entry["mean"], entry.get("reached_worst", 0.0),
                      entry.get("reached_mean", 0.0), best_worst_safe)


def update_board(board: Board, lb, learner, env_steps: int, safe: np.ndarray,
                 reached: np.ndarray) -> dict:
    """One joint-phase check: ``safe`` / ``reached`` are the current ego's rates against the zero
    opponent, every stored opponent and the current one. The current opponent replaces the
    weakest stored one when it is stronger (or the board is not full); the current ego joins the
    egos, which are ranked by ``lb.ego_key`` and cut to ``lb.keep_egos``."""
    stored_rates, current_rate = safe[1:-1], safe[-1]
    worst = float(safe.min())
    for entry, rate in zip(board.opponents, stored_rates, strict=True):
        entry["safe_rate"] = float(rate)  # history weight 0: the latest check counts
    new = {"id": board.next_id, "step": env_steps, "state": snapshot(learner.opponent),
           "safe_rate": float(current_rate)}
    board.next_id += 1
    if len(board.opponents) < lb.keep_opponents:
        board.opponents.append(new)
    else:
        weakest = int(np.argmax([o["safe_rate"] for o in board.opponents]))
        if board.opponents[weakest]["safe_rate"] > current_rate:
            board.opponents[weakest] = new
    board.egos.append({"id": board.next_id, "step": env_steps, "ego": snapshot(learner.ego),
                       "critic": snapshot(learner.critic), "opponent": snapshot(learner.opponent),
                       "worst": worst, "mean": float(safe.mean()),
                       "reached_worst": float(reached.min()),
                       "reached_mean": float(reached.mean())})
    board.next_id += 1
    best = max(e["worst"] for e in board.egos)
    board.egos.sort(key=lambda e: (*ego_key(lb, e, best), e["step"]), reverse=True)
    del board.egos[lb.keep_egos:]
    strongest = min(board.opponents, key=lambda o: o["safe_rate"])
    board.history.append({"env_steps": env_steps, "safe": safe.tolist(),
                          "reached": reached.tolist()})
    return {"strongest_opponent_safe": strongest["safe_rate"],
            "board_best_ego_worst": board.egos[0]["worst"]}


def select(scenario, game_cfg, lb, learner, board: Board, env_steps: int, eval_starts) -> dict:
    """Every stored ego (and the current one) against every stored opponent (and the current
    one, and the zero opponent); loads the chosen ego, its critic and the strongest opponent into
    ``learner`` and returns the record of the choice."""
    egos = list(board.egos) + [{"id": -1, "step": env_steps, "ego": snapshot(learner.ego),
                                "critic": snapshot(learner.critic),
                                "opponent": snapshot(learner.opponent)}]
    opps = list(board.opponents) + [{"id": -1, "step": env_steps,
                                     "state": snapshot(learner.opponent)}]
    opp_fns = [None] + [opponent_policy(learner, o["state"]) for o in opps]
    matrix, reach = [], []
    for e in egos:
        actor = copy.deepcopy(learner.ego)
        actor.load_state_dict(e["ego"])
        safe, reached = evaluate_outcomes(scenario, game_cfg, torch_policy(actor), opp_fns,
                                          eval_starts, lb.eval_steps,
                                          progress_steps=lb.progress_steps)
        matrix.append(safe)
        reach.append(reached)
    matrix, reach = np.array(matrix), np.array(reach)  # (egos, 1 + opponents)
    strongest = int(np.argmin(matrix[:, 1:].mean(axis=0)))
    worst, mean = matrix.min(axis=1), matrix.mean(axis=1)
    r_worst, r_mean = reach.min(axis=1), reach.mean(axis=1)
    keys = [lb.ego_key(float(worst[i]), float(mean[i]), float(r_worst[i]), float(r_mean[i]),
                       float(worst.max())) for i in range(len(egos))]
    best = max(range(len(egos)), key=lambda i: (keys[i], i))  # ties: the latest, as before
    chosen = egos[best]
    learner.ego.load_state_dict(chosen["ego"])
    learner.critic.load_state_dict(chosen["critic"])
    learner.opponent.load_state_dict(opps[strongest]["state"])
    return {"ego_step": int(chosen["step"]), "ego_worst_safe": float(worst[best]),
            "ego_mean_safe": float(mean[best]), "ego_worst_reached": float(r_worst[best]),
            "ego_mean_reached": float(r_mean[best]), "ego_rule": lb.ego_rule,
            "opponent_step": int(opps[strongest]["step"]),
            "opponent_mean_safe": float(matrix[:, 1 + strongest].mean()),
            "matrix": matrix.tolist(), "reached_matrix": reach.tolist(),
            "ego_steps": [int(e["step"]) for e in egos],
            "opponent_steps": [0] + [int(o["step"]) for o in opps]}

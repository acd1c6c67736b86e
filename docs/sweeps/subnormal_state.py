"""How much do subnormal floats slow a long ISAACS run down? (docs/isaacs.md, "Subnormal floats")

Loads a run's resume state (``resume.pt`` of ``dgshield train``), prints the fraction of subnormal
entries in each optimiser's moments and in the weights, then times the three gradient steps
(critic, opponent, ego) and the critic's AdamW step alone on one fixed batch, with subnormals
kept and flushed to zero, interleaved three times (median of 100 calls each, one torch thread).
Each timing starts from a fresh copy of the loaded learner.

    taskset -c 0 python docs/sweeps/subnormal_state.py runs/18d-authors-full/resume.pt
"""

import argparse
import copy

import numpy as np
import torch

import games
from dgshield.bench._timing import latency
from dgshield.bench.trainer import random_batch
from learned_values.isaacs.config import config_from_dict
from learned_values.isaacs.replay import Batch
from learned_values.isaacs.trainer import Learner, normalizer_from_starts

TINY = torch.finfo(torch.float32).tiny


def _subnormal(tensors) -> float:
    n = s = 0
    for v in tensors:
        n += v.numel()
        s += int(((v != 0) & (v.abs() < TINY)).sum())
    return s / max(n, 1)


def _median_ms(fn) -> float:
    return latency(fn, repeat=100, warmup=10)["p50"] / 1e3


def _timings(learner: Learner, batch: Batch) -> dict:
    lrn = copy.deepcopy(learner)
    row = {"critic_step": _median_ms(lambda: lrn.critic_step(batch)),
           "opponent_step": _median_ms(lambda: lrn.opponent_step(batch)),
           "ego_step": _median_ms(lambda: lrn.ego_step(batch))}
    lrn.critic_opt.zero_grad()
    lrn.critic(batch.obs, batch.u_ego, batch.u_opponent).sum().backward()
    row["critic_adamw_step"] = _median_ms(lrn.critic_opt.step)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("resume", help="a run's resume.pt")
    parser.add_argument("--no-timing", action="store_true", help="only the fractions")
    args = parser.parse_args()
    torch.set_num_threads(1)
    state = torch.load(args.resume, weights_only=False)
    cfg = config_from_dict(state["config"])
    scenario = games.scenario(cfg.game.scenario)
    learner = Learner(scenario, cfg, *normalizer_from_starts(scenario, cfg, 2000))
    learner.load_state_dict(state["learner"])
    steps = state["counters"] if "counters" in state else {}
    print(f"resume state: {args.resume}; counters {steps}; optimizer {cfg.sac.optimizer}")
    for name in ("critic_opt", "opponent_opt", "ego_opt"):
        opt = getattr(learner, name)
        moments = [st[k] for st in opt.state.values() for k in ("exp_avg", "exp_avg_sq")]
        print(f"{name}: subnormal fraction of the moments {_subnormal(moments):.4f}")
    for name in ("critic", "ego", "opponent"):
        print(f"{name}: subnormal fraction of the weights "
              f"{_subnormal(getattr(learner, name).parameters()):.4f}")
    if args.no_timing:
        return
    if cfg.network.actor_hidden[0] != 256 or cfg.network.critic_hidden[0] != 128:
        raise SystemExit("the fixed batch is for the authors' sizes (18-D deception game)")
    batch = Batch(*random_batch(np.random.default_rng(0)))
    for repeat in range(3):
        for flush in (False, True):
            torch.set_flush_denormal(flush)
            row = _timings(learner, batch)
            print(f"repeat {repeat} flush={flush!s:5}: " +
                  "  ".join(f"{k} {v:.2f} ms" for k, v in row.items()))
    torch.set_flush_denormal(False)


if __name__ == "__main__":
    main()

"""``dgshield bench trainer``: the ISAACS trainer's update speed and the full training run.

Rows
----
* ``sac-update`` (ms): one full update of the library's trainer on crossing-18d at the authors'
  sizes (actors 18 -> 3 x 256, twin critic 22 -> 3 x 128, batch 128): a critic step (target with
  both actors sampled at the next state, Polyak update), an opponent-actor step and an ego-actor
  step with their temperature steps. ``baseline``: the same update written below in bare torch
  (two ``nn.Sequential`` critics, two actors, ``loss.backward()``), measured in the same run.
  Target: ``ratio_to_baseline <= 1.3``.
* ``adamw-actor-step`` (ms): one AdamW step of an actor of the authors' size (18 -> 3 x 256 -> 4)
  with the trainer's configured kernel (``sac.optimizer``, fused by default) against
  ``baseline`` = the ``foreach`` kernel that the runs before it used, same gradients, same run.
  The optimiser steps were 31 % of a training round in a profile of the 7 M-step run.
* ``sac-update-2-threads`` (ms): the ``sac-update`` update with two torch threads (``dgshield
  train --threads 2``) against ``baseline`` = the same update with one thread, same run: how much
  the second core of a 2-core machine buys the trainer. Not measured when the process may run on
  one CPU only (``--cpu K``, ``taskset``): both threads would share that core, so the row says
  ``skipped`` with the affinity instead of a number.
* ``adamw-subnormal-state`` (ms): the same actor's AdamW step (configured kernel) when half of
  its moment entries are subnormal floats and their gradients zero (dead ReLU units: the state a
  long run reaches; 34 % of the critic's entries after 1.3 M steps of crossing-18d), with subnormals
  flushed to zero as ``Trainer.run`` trains, against ``baseline`` = the same step without
  flushing, same run.
* ``env-steps-18d`` (steps/s): lock-step environment steps of the deception game (64
  environments, projection + belief update + resets) with both actors acting.
* ``learned-decision-batch1`` (us): one value-monitor decision of the bundled crossing-18d
  Deception Game networks at batch 1 from a ``JointState`` (``q_value(z, u_nom)`` + ``control(z)``:
  opponent actor, twin critic and ego actor in numpy float32), against ``baseline`` = the anchor's
  bare numpy float32 critic 18 -> 256 -> 256 -> 1 plus policy 18 -> 256 -> 256 -> 2 (A1), same run.
  Target (performance_anchors T1): ``p50 <= 15``.
* ``train-18d-full`` (s): wall time of the bundled crossing-18d Deception Game training, all three
  phases, read from the checkpoint's metadata (it records the ``dgshield train`` run that made it;
  the benchmark does not retrain). Target: ``value < 7200``; the row carries the environment steps
  and updates per second of that run.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from ._targets import target
from ._timing import environment, latency, usable_cpus

BATCH = 128
OBS, M_E, M_O = 18, 2, 2


def _mlp(sizes):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class BareSAC:
    """A plain two-player SAC update of the same sizes (the baseline)."""

    def __init__(self, gamma=0.99, tau=0.005, alpha=0.005):
        self.q1, self.q2 = _mlp([OBS + M_E + M_O, 128, 128, 128, 1]), _mlp(
            [OBS + M_E + M_O, 128, 128, 128, 1])
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.pi_e, self.pi_o = _mlp([OBS, 256, 256, 256, 2 * M_E]), _mlp([OBS, 256, 256, 256,
                                                                          2 * M_O])
        self.opt_q = torch.optim.AdamW(list(self.q1.parameters()) + list(self.q2.parameters()),
                                       lr=3e-4)
        self.opt_e = torch.optim.AdamW(self.pi_e.parameters(), lr=1e-4)
        self.opt_o = torch.optim.AdamW(self.pi_o.parameters(), lr=1e-4)
        self.log_alpha_e = torch.tensor(math.log(alpha), requires_grad=True)
        self.log_alpha_o = torch.tensor(math.log(alpha), requires_grad=True)
        self.opt_ae = torch.optim.Adam([self.log_alpha_e], lr=1e-5)
        self.opt_ao = torch.optim.Adam([self.log_alpha_o], lr=1e-5)
        self.gamma, self.tau = gamma, tau

    @staticmethod
    def _sample(net, obs):
        out = net(obs)
        mu, log_std = out[:, :2], out[:, 2:].clamp(-10, 1)
        std = log_std.exp()
        pre = mu + std * torch.randn_like(mu)
        a = torch.tanh(pre)
        logp = (-0.5 * ((pre - mu) / std) ** 2 - log_std - 0.919).sum(-1) - torch.log(
            1 - a.pow(2) + 1e-6).sum(-1)
        return a, logp

    def _q(self, q, obs, u_e, u_o):
        return q(torch.cat([obs, u_e, u_o], -1)).squeeze(-1)

    def update(self, obs, u_e, u_o, g, obs2, done):
        with torch.no_grad():
            a_e, _ = self._sample(self.pi_e, obs2)
            a_o, _ = self._sample(self.pi_o, obs2)
            q_t = torch.minimum(self._q(self.q1_t, obs2, a_e, a_o),
                                self._q(self.q2_t, obs2, a_e, a_o))
            y = torch.where(done > 0.5, g, (1 - self.gamma) * g + self.gamma * torch.minimum(g,
                                                                                         q_t))
        loss = ((self._q(self.q1, obs, u_e, u_o) - y) ** 2).mean() + (
            (self._q(self.q2, obs, u_e, u_o) - y) ** 2).mean()
        self.opt_q.zero_grad()
        loss.backward()
        self.opt_q.step()
        for net, opt, la, opt_a, sign in ((self.pi_o, self.opt_o, self.log_alpha_o, self.opt_ao,
                                           1.0), (self.pi_e, self.opt_e, self.log_alpha_e,
                                                  self.opt_ae, -1.0)):
            a, logp = self._sample(net, obs)
            args = (obs, u_e, a) if sign > 0 else (obs, a, u_o)
            q1, q2 = self._q(self.q1, *args), self._q(self.q2, *args)
            q = torch.maximum(q1, q2) if sign > 0 else torch.minimum(q1, q2)
            actor_loss = (la.detach().exp() * logp + sign * q).mean()
            opt.zero_grad()
            actor_loss.backward()
            opt.step()
            alpha_loss = -(la * (logp.detach() - 2)).mean()
            opt_a.zero_grad()
            alpha_loss.backward()
            opt_a.step()
        with torch.no_grad():
            for net, tgt in ((self.q1, self.q1_t), (self.q2, self.q2_t)):
                for p, pt in zip(net.parameters(), tgt.parameters(), strict=True):
                    pt.lerp_(p, self.tau)


def random_batch(rng):
    t = lambda *s: torch.from_numpy(rng.standard_normal(s).astype(np.float32))  # noqa: E731
    return (t(BATCH, OBS), t(BATCH, M_E).clamp(-1, 1), t(BATCH, M_O).clamp(-1, 1), t(BATCH),
            t(BATCH, OBS), torch.zeros(BATCH))


def _bundled_run() -> dict:
    from learned_values.isaacs.checkpoint import read_metadata
    from learned_values.isaacs.policies import checkpoint_path

    path = checkpoint_path("crossing-18d", "deception")
    if not path.exists():
        return {"name": "train-18d-full", "unit": "s", "value": None,
                "note": "no bundled crossing-18d checkpoint"}
    meta = read_metadata(path)
    wall = float(meta["extra"].get("wall_time_s", float("nan")))
    steps = meta["steps"]
    return {"name": "train-18d-full", "unit": "s", "value": wall,
            **target("value < 7200 s", ("value", "<", 7200)),
            "env_steps": steps["env_steps"], "critic_updates": steps["critic_steps"],
            "env_steps_per_s": steps["env_steps"] / wall,
            "critic_updates_per_s": steps["critic_steps"] / wall,
            "source": f"metadata of {path} (recorded by dgshield train; DGSHIELD_CHECKPOINTS "
                      f"selects another checkpoint)"}


def _actor_adamw(sac) -> torch.optim.Optimizer:
    """The trainer's AdamW (``sac``'s kernel) on an actor of the authors' size, gradients set."""
    from learned_values.isaacs.sac import _adamw

    torch.manual_seed(0)
    net = _mlp([OBS, 256, 256, 256, 2 * M_E])
    for p in net.parameters():
        p.grad = torch.randn_like(p)
    return _adamw(net, 1e-4, sac)


def adamw_row(repeat: int, sac) -> dict:
    ours, theirs = _actor_adamw(sac).step, _actor_adamw(replace(sac, optimizer="foreach")).step
    base = latency(theirs, repeat=repeat, warmup=20)
    mine = latency(ours, repeat=repeat, warmup=20)
    return {"name": "adamw-actor-step", "unit": "ms", "p50": mine["p50"] / 1e3,
            "p99": mine["p99"] / 1e3, "baseline": base["p50"] / 1e3,
            "ratio_to_baseline": mine["p50"] / base["p50"], "kernel": sac.optimizer,
            "baseline_kernel": "foreach"}


def subnormal_row(repeat: int, sac) -> dict:
    def stepper():
        opt = _actor_adamw(sac)
        opt.step()  # creates the moments
        for p in (p for group in opt.param_groups for p in group["params"]):
            dead = torch.rand(p.shape, generator=torch.Generator().manual_seed(p.numel())) < 0.5
            p.grad[dead] = 0.0
            opt.state[p]["exp_avg"][dead] = 1e-41
            opt.state[p]["exp_avg_sq"][dead] = 1e-40
        return opt.step

    torch.set_flush_denormal(False)
    base = latency(stepper(), repeat=repeat, warmup=5)
    supported = torch.set_flush_denormal(True)
    try:
        mine = latency(stepper(), repeat=repeat, warmup=5)
    finally:
        torch.set_flush_denormal(False)
    return {"name": "adamw-subnormal-state", "unit": "ms", "p50": mine["p50"] / 1e3,
            "p99": mine["p99"] / 1e3, "baseline": base["p50"] / 1e3,
            "ratio_to_baseline": mine["p50"] / base["p50"], "kernel": sac.optimizer,
            "flush_supported": bool(supported)}


def _decision_rows(repeat: int) -> list[dict]:
    import games
    from learned_values.isaacs.policies import checkpoint_path, load

    if not checkpoint_path("crossing-18d", "deception").exists():
        return []
    scenario = games.scenario("crossing-18d")
    dg = load("crossing-18d/deception-game")
    z = scenario.sample_initial(0, range(1))
    u = dg.control(z)
    rng = np.random.default_rng(0)
    w = [rng.standard_normal(s).astype(np.float32) * 0.1 for s in
         ((18, 256), (256, 256), (256, 1), (18, 256), (256, 256), (256, 2))]
    b = [np.zeros(s.shape[1], np.float32) for s in w]
    x = rng.standard_normal((1, 18)).astype(np.float32)

    def bare():
        h = np.maximum(np.maximum(x @ w[0] + b[0], 0) @ w[1] + b[1], 0) @ w[2] + b[2]
        p = np.maximum(np.maximum(x @ w[3] + b[3], 0) @ w[4] + b[4], 0) @ w[5] + b[5]
        return float(h[0, 0]), np.tanh(p)

    def ours():
        return dg.q_value(z, u), dg.control(z)

    base = latency(bare, repeat=repeat)
    mine = latency(ours, repeat=repeat)
    return [{"name": "learned-decision-batch1", "unit": "us", "p50": mine["p50"],
             "p99": mine["p99"], "baseline": base["p50"],
             "ratio_to_baseline": mine["p50"] / base["p50"],
             **target("p50 <= 15 us", ("p50", "<=", 15))}]


def two_threads_row(update, repeat: int) -> dict:
    """``sac-update-2-threads``: ``update`` with two torch threads against one, same run; skipped
    (no number) when the process may use one CPU only, where two threads would share it."""
    row = {"name": "sac-update-2-threads", "unit": "ms"}
    if usable_cpus() < 2:
        return row | {"skipped": "the process may run on one CPU only (--cpu / taskset): two "
                                 "threads would share it"}
    torch.set_num_threads(2)
    try:
        two = latency(update, repeat=repeat, warmup=10)
    finally:
        torch.set_num_threads(1)
    one = latency(update, repeat=repeat, warmup=5)
    return row | {"p50": two["p50"] / 1e3, "p99": two["p99"] / 1e3, "baseline": one["p50"] / 1e3,
                  "ratio_to_baseline": two["p50"] / one["p50"], "torch_threads": 2,
                  "baseline_torch_threads": 1}


def run(quick: bool = False) -> list[dict]:
    import games
    from learned_values.isaacs import preset
    from learned_values.isaacs.replay import Batch
    from learned_values.isaacs.trainer import Learner, normalizer_from_starts
    from learned_values.isaacs.vec_env import VecEnv

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        repeat = 30 if quick else 300
        scenario = games.scenario("crossing-18d")
        cfg = preset("crossing-18d", "deception", "full")
        learner = Learner(scenario, cfg, *normalizer_from_starts(scenario, cfg, 2000))
        rng = np.random.default_rng(0)
        raw = random_batch(rng)
        batch = Batch(*raw)
        bare = BareSAC()

        def ours():
            learner.critic_step(batch)
            learner.opponent_step(batch)
            learner.ego_step(batch)

        base = latency(lambda: bare.update(*raw), repeat=repeat, warmup=10)
        mine = latency(ours, repeat=repeat, warmup=10)
        base = latency(lambda: bare.update(*raw), repeat=repeat, warmup=5)  # interleaved again
        threads_row = two_threads_row(ours, repeat)
        adamw = adamw_row(repeat * 3, cfg.sac)
        subnormal = subnormal_row(repeat, cfg.sac)
        env = VecEnv(scenario, cfg.game, 64, seed=0)
        obs = torch.from_numpy(env.obs.astype(np.float32))
        steps = 50 if quick else 400
        t0 = time.perf_counter()
        for _ in range(steps):
            with torch.no_grad():
                u_e = learner.ego.sample(obs)[0].numpy().astype(np.float64)
                u_o = learner.opponent.sample(obs)[0].numpy().astype(np.float64)
            obs = torch.from_numpy(env.step(u_e, u_o).obs.astype(np.float32))
        env_rate = steps * 64 / (time.perf_counter() - t0)
        decision = _decision_rows(500 if quick else 5000)
    finally:
        torch.set_num_threads(threads)
    info = environment() | {"torch": torch.__version__, "torch_threads": 1}
    return [
        {"name": "sac-update", "unit": "ms", "p50": mine["p50"] / 1e3, "p99": mine["p99"] / 1e3,
         "baseline": base["p50"] / 1e3, "ratio_to_baseline": mine["p50"] / base["p50"],
         "updates_per_s": 1e6 / mine["p50"],
         **target("ratio_to_baseline <= 1.3", ("ratio_to_baseline", "<=", 1.3)), **info},
        info | threads_row,
        adamw | info,
        subnormal | info,
        {"name": "env-steps-18d", "unit": "steps/s", "value": env_rate, "num_envs": 64, **info},
        *[row | info for row in decision],
        _bundled_run() | info,
    ]

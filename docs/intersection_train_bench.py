"""Throughput of the ISAACS trainer on intersection-neural (mode networks, neural predictor).

Runs ``preset("intersection-neural")`` (budget ``full``: 64 environments, 2000 environment steps
and 200 critic updates per round, the preset's network sizes and leaderboard) on a schedule cut
to ``--steps`` environment steps per phase (warm-up and minimum replay cut to one round), and
reports from the run's ``log.jsonl`` the environment steps and critic updates per second of each
phase (its rounds only) and the wall time of the leaderboard checks; then what the preset's
schedule would take at those rates. A throughput measurement, not a training: the networks it
writes are not meant for use.

    OMP_NUM_THREADS=1 nice -n 10 taskset -c 1 python docs/intersection_train_bench.py \\
        --steps 8000 --json docs/results/intersection/train_bench.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import games
from learned_values.isaacs import preset
from learned_values.isaacs.trainer import Trainer
from learned_values.predictor import load_updater
from learned_values.predictor.updater import bundled_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=8000, help="env steps per phase")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    scenario = games.scenario("intersection-neural", updater=load_updater())
    full = preset("intersection-neural")
    per_round = full.phases[0].steps_per_round
    phases = tuple(dataclasses.replace(p, env_steps=args.steps, warmup_steps=per_round,
                                       min_replay=per_round) for p in full.phases)
    cfg = dataclasses.replace(full, phases=phases)
    with tempfile.TemporaryDirectory() as out:
        tic = time.perf_counter()
        trainer = Trainer(scenario, cfg, out, progress=False, tensorboard=False)
        setup_s = time.perf_counter() - tic
        result = trainer.run()
        total_s = time.perf_counter() - tic
        rows = [json.loads(line) for line in (Path(out) / "log.jsonl").read_text().splitlines()]
    report = {"scenario": scenario.name, "predictor": str(bundled_path()),
              "steps_per_phase": args.steps, "num_envs": cfg.num_envs,
              "steps_per_round": per_round, "updates_per_round": phases[0].updates_per_round,
              "setup_s": round(setup_s, 2), "total_s": round(total_s, 2),
              "env_steps": result.env_steps, "critic_steps": result.critic_steps,
              "load_average": os.getloadavg(), "phases": []}
    previous = {"wall_time_s": 0.0, "env_steps": 0, "critic_steps": 0}
    check_s = 0.0
    for p, phase in enumerate(cfg.phases):
        rounds = [r for r in rows if r["phase"] == p and r["kind"] == "round"]
        checks = [r for r in rows if r["phase"] == p and r["kind"] in ("check", "phase_end")]
        # a round's row follows its collection and updates; the time between two consecutive
        # round rows with no check between them is one round's cost
        spans = []
        for a, b in zip(rows, rows[1:], strict=False):
            if a["kind"] == b["kind"] == "round" and a["phase"] == b["phase"] == p:
                spans.append((b["wall_time_s"] - a["wall_time_s"], b["env_steps"] - a["env_steps"],
                              b["critic_steps"] - a["critic_steps"]))
        t = sum(s[0] for s in spans)
        entry = {"kind": phase.kind, "rounds": len(rounds), "timed_rounds": len(spans),
                 "env_steps_per_s": round(sum(s[1] for s in spans) / t, 1) if t else None,
                 "critic_steps_per_s": round(sum(s[2] for s in spans) / t, 1) if t else None,
                 "checks": len(checks)}
        report["phases"].append(entry)
        for c in checks:  # a check's time: from the row before it
            before = [r for r in rows if r["wall_time_s"] <= c["wall_time_s"] and r is not c]
            last = before[-1] if before else previous
            check_s = max(check_s, c["wall_time_s"] - last["wall_time_s"])
    report["slowest_check_s"] = round(check_s, 2)
    rates = [e["env_steps_per_s"] for e in report["phases"]]
    if all(rates):
        est = sum(p.env_steps / r for p, r in zip(full.phases, rates, strict=True))
        n_checks = sum(p.env_steps // (p.steps_per_round * full.leaderboard.check_every_rounds)
                       for p in full.phases) + len(full.phases) + 1
        report["preset_estimate_s"] = round(est + n_checks * check_s, 0)
        report["preset_env_steps"] = full.total_env_steps
    print(json.dumps(report, indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()

r"""ISAACS training: the phases, the leaderboard checks, resumable runs and their logs.

The learner (the SAC updates and the Bellman backup of the game) is ``sac.Learner``; the
leaderboard (which opponents are kept, which ego is shipped) is ``leaderboard``.

Phases (``PhaseConfig.kind``): ``pretrain-static`` (mode family only: the ego actor and the
critic's static part on the game without the opponent, ``families.ego_only_margins``; its
environments run with those margins and the replay is emptied at its end),
``pretrain-ego`` (ego vs a uniformly random opponent),
``pretrain-opponent`` (best response to the frozen ego; its warm-up samples the *opponent's* box),
``joint`` (both learn, the ego only every ``ego_round_period`` rounds; data are collected against
the strongest stored opponent of the leaderboard).

Resuming: a run's directory holds ``resume.pt`` (saved at every leaderboard check and phase end);
a trainer built on it goes on where it stopped when its config is the saved one, or the saved one
with only a longer last phase (``dgshield train --joint-steps``): a finished run is then trained
on in its last phase and selects its ego again at the new end (an ``"extend"`` log row says from
and to how many steps).
"""


from __future__ import annotations

import copy
import json
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from games.scenario import Scenario

from .checkpoint import save_artifact
from .config import PhaseConfig, TrainConfig, config_from_dict, config_to_dict
from .families import ego_only_margins, learning_dynamics, opponent_sample, with_failure_variant
from .leaderboard import (
    Board,
    opponent_policy,
    select,
    torch_opponent_policy,
    torch_policy,
    update_board,
)
from .replay import ReplayBuffer
from .sac import Learner, flush_denormal_enabled, normalizer_from_starts
from .vec_env import VecEnv, evaluate_outcomes, sample_starts

__all__ = ["Learner", "Trainer", "TrainResult", "normalizer_from_starts"]

RESUME_FILE = "resume.pt"
LOG_FILE = "log.jsonl"
ARTIFACT_FILE = "model.safetensors"

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    artifact: Path
    env_steps: int
    critic_steps: int
    ego_steps: int
    opponent_steps: int
    wall_time_s: float
    selection: dict


class Trainer:
    """Runs (and resumes) a whole training; see the module docstring."""

    def __init__(self, scenario: Scenario, cfg: TrainConfig, out_dir, *, progress: bool = True,
                 tensorboard: bool = True, extra: dict | None = None):
        """``extra``: recorded in the checkpoint's metadata ``extra`` (e.g. the predictor file
        of the learning dynamics); JSON-ready."""
        if scenario.name != cfg.game.scenario:
            raise ValueError(f"scenario: expected {cfg.game.scenario!r} (the config's), got "
                             f"{scenario.name!r}")
        own = tuple(float(f.threshold) for f in scenario.hypotheses.families)
        if cfg.game.thresholds and not np.allclose(own, cfg.game.thresholds, rtol=0, atol=1e-12):
            raise ValueError(f"scenario: expected belief thresholds {cfg.game.thresholds} (the "
                             f"config's; build it with Scenario.with_thresholds), got {own}")
        if cfg.game.failure_variant is not None:
            scenario = with_failure_variant(scenario, cfg.game.failure_variant)
        self.scenario, self.cfg = scenario, cfg
        self.extra = dict(extra or {})
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        torch.set_num_threads(int(cfg.torch_threads))
        torch.manual_seed(int(cfg.seed))
        centre, scale = normalizer_from_starts(scenario, cfg)
        self.learner = Learner(scenario, cfg, centre, scale)
        self.collector = copy.deepcopy(self.learner.opponent)  # data-collection opponent
        kinds = [p.kind for p in cfg.phases]
        self._ego_only = None
        if "pretrain-static" in kinds:
            if self.learner.family != "mode":
                raise ValueError(f"phases: expected no 'pretrain-static' phase on the "
                                 f"{self.learner.family!r} network family (it trains the mode "
                                 f"critic's static part), got {kinds}")
            if kinds.index("pretrain-static") != 0 or kinds.count("pretrain-static") != 1:
                raise ValueError(f"phases: expected one 'pretrain-static' phase, first, got "
                                 f"{kinds}")
            self._ego_only = ego_only_margins(scenario)
        self.env = VecEnv(scenario, cfg.game, cfg.num_envs, cfg.seed,
                          margins=self._ego_only)
        self.replay = ReplayBuffer(cfg.replay_capacity, self.learner.obs_dim,
                                   scenario.dynamics.ego.control_dim,
                                   scenario.dynamics.opponent.control_dim)
        self.rng = np.random.default_rng([int(cfg.seed), 11])
        self.eval_starts = sample_starts(scenario, cfg.game.distributions,
                                         np.random.default_rng([int(cfg.seed), 5]),
                                         cfg.leaderboard.eval_states)
        self.board = Board()
        self.phase = 0
        self.phase_steps = 0
        self.phase_rounds = 0
        self.env_steps = 0
        self.wall_time_s = 0.0
        self._writer = None
        self._tensorboard = tensorboard
        self._tic = None  # start of the timed segment of this process (None: not running)
        self._resume_log_bytes = None
        self._extension = None  # (old, new) env steps of a lengthened last phase (_resume)
        self.obs = self.env.obs
        if (self.out / RESUME_FILE).exists():
            self._resume()
        self._set_margins()

    def _set_margins(self) -> None:
        """The environments' margins for the current phase (ego-only in ``pretrain-static``)."""
        static = (self.phase < len(self.cfg.phases)
                  and self.cfg.phases[self.phase].kind == "pretrain-static")
        self.env.margins = self._ego_only if static else self.scenario.margins

    def _end_static_phase(self) -> None:
        """After ``pretrain-static``: the full game's margins, fresh starts, an empty replay
        (its transitions carry the ego-only margins and terminals)."""
        self.env.margins = self.scenario.margins
        fresh = sample_starts(self.scenario, self.cfg.game.distributions, self.env.rng,
                              self.cfg.num_envs)
        self.env.z = fresh
        self.env.steps[:] = 0
        self.obs = self.env.obs
        self.replay.clear()

    # --- wall time ----------------------------------------------------------------------------
    def _elapsed(self) -> float:
        """Training wall time so far: the banked time of earlier segments (and processes, on
        resume) plus the running segment."""
        live = 0.0 if self._tic is None else time.perf_counter() - self._tic
        return self.wall_time_s + live

    def _bank_time(self) -> None:
        self.wall_time_s = self._elapsed()
        self._tic = time.perf_counter()

    # --- logging ------------------------------------------------------------------------------
    def _log(self, kind: str, **values) -> None:
        row = {"kind": kind, "phase": self.phase, "env_steps": self.env_steps,
               "critic_steps": self.learner.critic_steps, "wall_time_s": round(
                   self._elapsed(), 2), **values}
        with open(self.out / LOG_FILE, "a") as fh:
            fh.write(json.dumps(row) + "\n")
        writer = self._tb()
        if writer is not None:
            for key, value in values.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    writer.add_scalar(f"{kind}/{key}", value, self.env_steps)

    def _tb(self):
        if not self._tensorboard:
            return None
        if self._writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional: the JSONL log has every scalar
                self._tensorboard = False
                return None
            self._writer = SummaryWriter(str(self.out / "tensorboard"))
        return self._writer

    # --- data collection ------------------------------------------------------------------------
    def _random(self, box, n: int) -> np.ndarray:
        lo, hi = box
        return lo + (hi - lo) * self.rng.random((n, lo.size))

    @torch.no_grad()
    def _actions(self, phase: PhaseConfig):
        n = self.cfg.num_envs
        obs_t = torch.from_numpy(self.obs.astype(np.float32))
        warm = self.phase_steps < phase.warmup_steps
        lrn = self.learner
        if phase.kind in ("pretrain-static", "pretrain-ego"):
            u_e = self._random(lrn.ego_box, n) if warm else lrn.ego.sample(obs_t)[0].numpy()
            u_o = self._random(lrn.opponent_box, n)
        elif phase.kind == "pretrain-opponent":
            u_e = lrn.ego.deterministic(obs_t)
            u_o = (self._random(lrn.opponent_box, n) if warm
                   else opponent_sample(lrn.opponent, obs_t, u_e)[0].numpy())
            u_e = u_e.numpy()
        else:
            u_e = lrn.ego.sample(obs_t)[0]
            u_o = opponent_sample(self.collector, obs_t, u_e)[0].numpy()
            u_e = u_e.numpy()
        return u_e.astype(np.float64), u_o.astype(np.float64)

    def _collect(self, phase: PhaseConfig, steps: int) -> None:
        for _ in range(max(1, steps // self.cfg.num_envs)):
            u_e, u_o = self._actions(phase)
            res = self.env.step(u_e, u_o)
            self.replay.add(self.obs, u_e, u_o, res.margin_next, res.obs_next, res.terminal,
                            res.target_next)
            self.obs = res.obs
            self.env_steps += self.cfg.num_envs
            self.phase_steps += self.cfg.num_envs

    # --- optimisation ----------------------------------------------------------------------------
    def _round(self, phase: PhaseConfig) -> dict:
        lrn, sac = self.learner, self.cfg.sac
        next_opp = "random" if phase.kind == "pretrain-ego" else "policy"
        next_ego = "deterministic" if phase.kind == "pretrain-opponent" else "policy"
        ego_now = phase.ego_learns and self.phase_rounds % phase.ego_round_period == 0
        stats = {"critic_loss": 0.0, "ego_loss": math.nan, "ego_entropy": math.nan,
                 "opponent_loss": math.nan, "opponent_entropy": math.nan}
        ego_sum, opp_sum, n_e, n_o = np.zeros(2), np.zeros(2), 0, 0
        static = phase.kind == "pretrain-static"
        for k in range(phase.updates_per_round):
            batch = self.replay.sample(self.rng, sac.batch_size)
            if static:
                stats["critic_loss"] += lrn.static_critic_step(batch)
            else:
                stats["critic_loss"] += lrn.critic_step(batch, next_opp, next_ego)
            if k % phase.actor_period == 0:
                if phase.opponent_learns:
                    opp_sum += lrn.opponent_step(batch)
                    n_o += 1
                if ego_now:
                    ego_sum += lrn.static_ego_step(batch) if static else lrn.ego_step(batch)
                    n_e += 1
        stats["critic_loss"] /= phase.updates_per_round
        if n_e:
            stats["ego_loss"], stats["ego_entropy"] = (ego_sum / n_e).tolist()
        if n_o:
            stats["opponent_loss"], stats["opponent_entropy"] = (opp_sum / n_o).tolist()
        stats["alpha_ego"] = float(lrn.log_alpha_ego.detach().exp())
        stats["alpha_opponent"] = float(lrn.log_alpha_opponent.detach().exp())
        return stats

    # --- leaderboard ---------------------------------------------------------------------------
    def _opponent_fn(self, state: dict):
        return opponent_policy(self.learner, state)

    def _check(self, phase: PhaseConfig) -> dict:
        lrn, board, lb = self.learner, self.board, self.cfg.leaderboard
        ego_fn = torch_policy(lrn.ego)
        stored = [self._opponent_fn(o["state"]) for o in board.opponents]
        opponents = [None, *stored, torch_opponent_policy(lrn.opponent)]
        safe, reached = evaluate_outcomes(self.scenario, self.cfg.game, ego_fn, opponents,
                                          self.eval_starts, lb.eval_steps,
                                          progress_steps=lb.progress_steps)
        zero_rate, current_rate = safe[0], safe[-1]
        worst = float(safe.min())
        result = {"safe_vs_zero": float(zero_rate), "safe_vs_current": float(current_rate),
                  "safe_worst": worst, "safe_mean": float(safe.mean()),
                  "reached_worst": float(reached.min()), "reached_mean": float(reached.mean())}
        if phase.kind != "joint":
            return result
        result.update(update_board(self.board, lb, lrn, self.env_steps, safe, reached))
        strongest = min(self.board.opponents, key=lambda o: o["safe_rate"])
        self.collector.load_state_dict(strongest["state"])
        return result

    def _select(self) -> dict:
        """Every stored ego (and the current one) against every stored opponent (and the
        current one, and the zero opponent); see ``leaderboard.select``."""
        return select(self.scenario, self.cfg.game, self.cfg.leaderboard, self.learner,
                      self.board, self.env_steps, self.eval_starts)

    # --- resume --------------------------------------------------------------------------------
    def _save_resume(self) -> None:
        state = {
            "config": config_to_dict(self.cfg), "learner": self.learner.state_dict(),
            "collector": self.collector.state_dict(), "replay": self.replay.state_dict(),
            "env": self.env.state_dict(), "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "board": self.board.__dict__,
            "counters": (self.phase, self.phase_steps, self.phase_rounds, self.env_steps,
                         self.wall_time_s), "obs": self.obs,
            # the log's length at this state: a resume drops the rows written after it (a run
            # killed between checkpoints would otherwise log those rounds twice)
            "log_bytes": self._log_bytes(),
            "learning_dynamics": self._learning_dynamics(),
        }
        tmp = self.out / (RESUME_FILE + ".tmp")
        torch.save(state, tmp)
        tmp.replace(self.out / RESUME_FILE)

    def _resume(self) -> None:
        state = torch.load(self.out / RESUME_FILE, weights_only=False)
        # read through config_from_dict: a state saved before a config field existed gets the
        # value that run used (e.g. sac.optimizer "foreach"). The thread count is how the run is
        # executed, not what it computes: a run may resume with another one.
        saved = config_to_dict(config_from_dict(state["config"]))
        saved["torch_threads"] = self.cfg.torch_threads
        extension = _extension(saved, config_to_dict(self.cfg))
        if saved != config_to_dict(self.cfg) and extension is None:
            raise ValueError(f"{self.out / RESUME_FILE}: expected a run of the same config (or "
                             f"the same with a longer last phase), got a different one (use a new "
                             f"--out directory)")
        saved_dynamics = state.get("learning_dynamics")  # None: a flat run, or one before it
        if saved_dynamics != self._learning_dynamics():
            raise ValueError(f"{self.out / RESUME_FILE}: expected a run with the learning "
                             f"dynamics {self._learning_dynamics()}, got {saved_dynamics} (the "
                             f"scenario's belief updater differs; use a new --out directory)")
        self.learner.load_state_dict(state["learner"])
        self.collector.load_state_dict(state["collector"])
        self.replay.load_state_dict(state["replay"])
        self.env.load_state_dict(state["env"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.board = Board(**state["board"])
        (self.phase, self.phase_steps, self.phase_rounds, self.env_steps,
         self.wall_time_s) = state["counters"]
        if extension is not None and self.phase == len(self.cfg.phases):
            # a finished run whose last phase is now longer: back into that phase, its steps
            # done (the round counter restarts: the next leaderboard check comes a full
            # check_every_rounds later); the final selection is made again at the new end
            self.phase, self.phase_steps, self.phase_rounds = (
                len(self.cfg.phases) - 1, extension[0], 0)
        self._extension = extension
        self.obs = state["obs"]
        # the log is cut back to this state only when training goes on (run), so that reading a
        # run's state (a snapshot of a run still training) leaves its files alone
        self._resume_log_bytes = state.get("log_bytes")  # states saved before it: kept as is

    def _learning_dynamics(self) -> dict | None:
        """The belief updater's identity on the mode family (``families.learning_dynamics``),
        None on the flat one (whose resume states never recorded it)."""
        if self.learner.family != "mode":
            return None
        return learning_dynamics(self.scenario)

    def _log_bytes(self) -> int:
        log = self.out / LOG_FILE
        return log.stat().st_size if log.exists() else 0

    def _truncate_log(self, size: int | None) -> None:
        log = self.out / LOG_FILE
        if size is None or not log.exists() or log.stat().st_size <= size:
            return
        with open(log, "r+b") as fh:
            fh.truncate(size)

    # --- snapshot -------------------------------------------------------------------------------
    def snapshot(self, path) -> Path:
        """Write the learner's current networks (not the leaderboard's selection, which only the
        end of the run makes) as a checked checkpoint at ``path``, to look at a long run while it
        trains or after it stopped; metadata ``extra`` says it is a snapshot and where."""
        steps = self._steps()
        extra = {**self.extra, "snapshot": True, "phase": self.phase,
                 "phase_steps": self.phase_steps,
                 "wall_time_s": self.wall_time_s}
        return save_artifact(path, self.scenario, self.cfg, self.learner.ego,
                             self.learner.opponent, self.learner.critic, steps=steps, extra=extra)

    def _steps(self) -> dict:
        lrn = self.learner
        return {"env_steps": self.env_steps, "critic_steps": lrn.critic_steps,
                "ego_steps": lrn.ego_steps, "opponent_steps": lrn.opponent_steps}

    # --- the run ---------------------------------------------------------------------------------
    def run(self, *, stop_after_rounds: int | None = None) -> TrainResult | None:
        """Train to the end of the schedule (or stop after ``stop_after_rounds`` rounds, saving
        the resume state, and return None)."""
        bar = _progress(self.cfg.total_env_steps, self.env_steps, self.progress)
        rounds_here = 0
        self._truncate_log(self._resume_log_bytes)
        self._resume_log_bytes = None
        if self._extension is not None:
            self._log("extend", last_phase_steps_from=self._extension[0],
                      last_phase_steps_to=self._extension[1])
            self._extension = None
        flushed = flush_denormal_enabled()
        torch.set_flush_denormal(True)  # see the module docstring ("Subnormal floats")
        self._tic = time.perf_counter()
        try:
            while self.phase < len(self.cfg.phases):
                phase = self.cfg.phases[self.phase]
                lb = self.cfg.leaderboard
                if self.phase_steps == 0 and phase.kind == "joint":
                    self._log("check", **self._check(phase))  # check once before joint training
                while self.phase_steps < phase.env_steps:
                    before = self.env_steps
                    self._collect(phase, phase.steps_per_round)
                    if len(self.replay) >= max(phase.min_replay, self.cfg.sac.batch_size):
                        stats = self._round(phase)
                        self.phase_rounds += 1
                        self._log("round", **stats)
                        if self.phase_rounds % lb.check_every_rounds == 0:
                            self._log("check", **self._check(phase))
                            self._bank_time()
                            self._save_resume()
                    bar.update(self.env_steps - before)
                    rounds_here += 1
                    if stop_after_rounds is not None and rounds_here >= stop_after_rounds:
                        self._bank_time()
                        self._save_resume()
                        return None
                self._log("phase_end", **self._check(phase))
                if phase.kind == "pretrain-static":
                    self._end_static_phase()
                self.phase += 1
                self.phase_steps = 0
                self.phase_rounds = 0
                self._bank_time()
                self._save_resume()
            selection = self._select()
            self._log("selection", ego_worst_safe=selection["ego_worst_safe"],
                      ego_mean_safe=selection["ego_mean_safe"],
                      opponent_mean_safe=selection["opponent_mean_safe"])
            self._bank_time()
            lrn = self.learner
            steps = self._steps()
            path = save_artifact(self.out / ARTIFACT_FILE, self.scenario, self.cfg, lrn.ego,
                                 lrn.opponent, lrn.critic, steps=steps,
                                 extra={**self.extra, "selection": selection,
                                        "wall_time_s": self.wall_time_s})
            return TrainResult(path, self.env_steps, lrn.critic_steps, lrn.ego_steps,
                               lrn.opponent_steps, self.wall_time_s, selection)
        finally:
            torch.set_flush_denormal(flushed)
            self._tic = None
            bar.close()
            if self._writer is not None:
                self._writer.flush()


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


class _LoggedProgress(_NoBar):
    """Progress where standard error is not a terminal (a log file, a pipe): an INFO record on
    this module's logger each time another tenth of the schedule's environment steps is done."""

    def __init__(self, total: int, done: int):
        self.total, self.done = max(int(total), 1), int(done)
        self._tenths = self._tenth()

    def _tenth(self) -> int:
        return min(self.done, self.total) * 10 // self.total

    def update(self, n):
        self.done += int(n)
        if self._tenth() > self._tenths:
            self._tenths = self._tenth()
            logger.info("training: %d %% of the schedule (%d/%d environment steps)",
                        100 * min(self.done, self.total) // self.total, self.done, self.total)


def _extension(saved: dict, wanted: dict) -> tuple[int, int] | None:
    """``(saved, wanted)`` env steps of the last phase when ``wanted`` is the saved config with
    only a longer last phase (a run continued for longer), else None."""
    a, b = json.loads(json.dumps(saved)), json.loads(json.dumps(wanted))  # lists, not tuples
    if not a["phases"] or len(a["phases"]) != len(b["phases"]):
        return None
    old, new = a["phases"][-1]["env_steps"], b["phases"][-1]["env_steps"]
    a["phases"][-1]["env_steps"] = b["phases"][-1]["env_steps"] = 0
    if a != b or not new > old:
        return None
    return int(old), int(new)


def _progress(total: int, done: int, enabled: bool):
    """A tqdm bar on a terminal, a log record per tenth elsewhere, nothing when not enabled."""
    if not enabled:
        return _NoBar()
    if not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
        return _LoggedProgress(total, done)
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="step", unit_scale=True, dynamic_ncols=True,
                mininterval=5.0)

"""Configuration of the ISAACS trainer: one frozen, keyword-only dataclass per concern and phase.

* ``NetworkConfig``: the actor and critic sizes (defaults: the authors' 3 x 256 actors and
  3 x 128 twin critic).
* ``SACConfig``: the optimisation constants shared by every phase (learning rates, discount,
  Polyak rate, batch, entropy temperature).
* ``PhaseConfig``: one phase of the schedule (which players learn, against which data-collection
  opponent, for how many environment steps, with which update cadence).
* ``GameConfig``: which game is played on a scenario: ``"deception"`` (belief-space observation,
  opponent projected onto the inferred bound) or ``"robust"`` (physical state only, opponent in its
  full physical box).
* ``TrainConfig``: everything above plus the environments, replay, leaderboard and seed.

``preset(scenario, game, budget)`` returns the configurations used for the bundled checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Literal, get_args

__all__ = ["NetworkConfig", "SACConfig", "PhaseConfig", "GameConfig", "LeaderboardConfig",
           "TrainConfig", "preset", "PRESET_NAMES", "GAMES", "config_to_dict",
           "config_from_dict"]

Game = Literal["deception", "robust"]
GAMES = get_args(Game)
Mode = Literal["avoid", "reach-avoid"]
MODES = get_args(Mode)
PHASE_KINDS = ("pretrain-static", "pretrain-ego", "pretrain-opponent", "joint")
EgoRule = Literal["safe", "safe-progress"]
EGO_RULES = get_args(EgoRule)


def _positive(name: str, value, *, allow_zero: bool = False) -> None:
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        raise ValueError(f"{name}: expected {'>= 0' if allow_zero else '> 0'}, got {value}")


@dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """Sizes of the networks."""

    actor_hidden: tuple[int, ...] = (256, 256, 256)  # hidden widths of each actor's trunk
    critic_hidden: tuple[int, ...] = (128, 128, 128)  # hidden widths of each twin critic
    log_std_bounds: tuple[float, float] = (-10.0, 1.0)  # clamp of the actors' log sigma
    # the "mode" family only (families.py; intersection-neural): the width of the encoders'
    # MLPs and the hidden widths of every head (mode_networks.py's defaults)
    mode_hidden: int = 128
    mode_head: tuple[int, ...] = (128,)

    def __post_init__(self):
        if int(self.mode_hidden) < 1 or any(int(w) < 1 for w in self.mode_head):
            raise ValueError(f"mode_hidden / mode_head: expected positive widths, got "
                             f"{self.mode_hidden}, {self.mode_head}")
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            if not widths or any(int(w) < 1 for w in widths):
                raise ValueError(f"{name}: expected positive widths, got {widths}")
        lo, hi = self.log_std_bounds
        if not lo < hi:
            raise ValueError(f"log_std_bounds: expected lower < upper, got {self.log_std_bounds}")


Optimizer = Literal["fused", "foreach"]
OPTIMIZERS = get_args(Optimizer)

@dataclass(frozen=True, kw_only=True)
class SACConfig:
    """Optimisation constants (the authors' values unless noted)."""

    gamma: float = 0.999  # discount of the safety Bellman backup
    tau: float = 0.005  # Polyak rate of the target critic
    target_period: int = 2  # critic steps between target updates
    batch_size: int = 128
    critic_lr: float = 1e-4
    actor_lr: float = 1e-4
    alpha_lr: float = 1e-5
    weight_decay: float = 0.01  # AdamW weight decay of the networks (not of log alpha here)
    initial_alpha: float = 0.005  # initial entropy temperature; alpha is never raised above it
    learn_alpha: bool = True
    grad_clip: float | None = None  # optional gradient-norm clip
    # AdamW kernel: "fused" (one pass per tensor; needs torch >= 2.4 on CPU) or "foreach" (what
    # every run before this field ran; a recorded config without it reads as "foreach")
    optimizer: Optimizer = "fused"

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma: expected 0 < gamma < 1, got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau: expected 0 < tau <= 1, got {self.tau}")
        for name in ("target_period", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("critic_lr", "actor_lr", "initial_alpha"):
            _positive(name, getattr(self, name))
        _positive("alpha_lr", self.alpha_lr, allow_zero=True)
        _positive("weight_decay", self.weight_decay, allow_zero=True)
        if self.grad_clip is not None:
            _positive("grad_clip", self.grad_clip)


@dataclass(frozen=True, kw_only=True)
class PhaseConfig:
    """One phase of the ISAACS schedule.

    kind: ``"pretrain-static"`` (the mode family only, the paper's appendix: the ego actor and
    the critic's *static* part ``Q_s`` learn the game without the opponent: the failure margin
    is the road term alone, so a collision neither fails nor ends an episode; the replay is
    emptied at the phase's end), ``"pretrain-ego"`` (ego learns against a uniformly random
    opponent drawn from the
    opponent's physical box, then projected by the environment as usual), ``"pretrain-opponent"``
    (the opponent learns a best response to the frozen ego) or ``"joint"`` (both learn; data is
    collected against the strongest stored opponent of the leaderboard).
    """

    kind: str
    env_steps: int  # environment steps of this phase, over all environments
    warmup_steps: int = 0  # steps with random actions for the learning player(s) at the start
    steps_per_round: int = 2000  # environment steps between optimisation rounds
    updates_per_round: int = 200  # critic steps per round
    actor_period: int = 2  # an actor steps every this many critic steps
    ego_round_period: int = 1  # the ego actor learns only every this many rounds (joint: 5)
    min_replay: int = 10_000  # transitions in the replay before the first round

    def __post_init__(self):
        if self.kind not in PHASE_KINDS:
            raise ValueError(f"kind: expected one of {PHASE_KINDS}, got {self.kind!r}")
        for name in ("steps_per_round", "updates_per_round", "actor_period", "ego_round_period"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("env_steps", "warmup_steps", "min_replay"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")

    @property
    def ego_learns(self) -> bool:
        return self.kind in ("pretrain-static", "pretrain-ego", "joint")

    @property
    def opponent_learns(self) -> bool:
        return self.kind in ("pretrain-opponent", "joint")


@dataclass(frozen=True, kw_only=True)
class GameConfig:
    """Which game is trained on the scenario (see the module docstring)."""

    scenario: str
    game: Game = "deception"
    distributions: tuple[tuple[str, float], ...] = ()  # training starts: (name, weight); () = the
    # scenario's default distribution
    timeout_steps: int = 200  # episode length; a time-out is a truncation (bootstrapped)
    mode: Mode = "avoid"  # "avoid" (the authors' safety game) or "reach-avoid" (target margin l)
    target_clip: float = 2.0  # reach-avoid: l is clipped to [-target_floor, target_clip]
    target_floor: float | None = None  # reach-avoid: the lower clip (None: target_clip). A small
    # floor keeps the discount's pull (1 - gamma) l on the approach below the value of reaching
    # the target; the sign of l, hence the exact reach-avoid set, is unchanged (docs/isaacs.md)
    floor_anchor_only: bool = False  # reach-avoid: the floor clips l only in the (1 - gamma)
    # anchor; the max(l', Q') term and failure terminals use [-target_clip, target_clip], so a
    # future collision stays below a safe stop that never reaches the target (docs/isaacs.md)
    thresholds: tuple[float, ...] = ()  # the hypothesis families' belief thresholds epsilon, in
    # the scenario's family order (e.g. dgshield calibrate's); () = the scenario's own
    failure_variant: str | None = None  # a stricter failure set the value is trained for, named
    # by the scenario's margins (``margins.variant(name)``, e.g. intersection-neural's
    # "own-lane"); its failure never exceeds the scenario's, so the value is conservative on it.
    # None: the scenario's failure

    def __post_init__(self):
        if self.game not in GAMES:
            raise ValueError(f"game: expected one of {GAMES}, got {self.game!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if not self.target_clip > 0:
            raise ValueError(f"target_clip: expected > 0, got {self.target_clip}")
        if self.target_floor is not None and not self.target_floor > 0:
            raise ValueError(f"target_floor: expected > 0 or None, got {self.target_floor}")
        if int(self.timeout_steps) < 1:
            raise ValueError(f"timeout_steps: expected >= 1, got {self.timeout_steps}")
        for eps in self.thresholds:
            if not 0.0 < float(eps) < 1.0:
                raise ValueError(f"thresholds: expected each in (0, 1), got {self.thresholds}")
        for name, weight in self.distributions:
            if not weight > 0:
                raise ValueError(f"distributions: expected positive weights, got {name}: {weight}")

    @property
    def target_range(self) -> tuple[float, float]:
        """``(low, high)`` of the clipped target margin (reach-avoid)."""
        floor = self.target_clip if self.target_floor is None else self.target_floor
        return -float(floor), float(self.target_clip)

    @property
    def reach_range(self) -> tuple[float, float]:
        """``(low, high)`` of the target margin inside ``max(l', Q')`` and in terminal targets."""
        if self.floor_anchor_only:
            return -float(self.target_clip), float(self.target_clip)
        return self.target_range

    @property
    def projected(self) -> bool:
        return self.game == "deception"

    @property
    def uses_belief(self) -> bool:
        return self.game == "deception"


@dataclass(frozen=True, kw_only=True)
class LeaderboardConfig:
    """Checks of the current ego against stored opponents (batched rollouts)."""

    check_every_rounds: int = 25  # rounds between checks (the authors' 25)
    eval_states: int = 400  # fixed starts of every check
    eval_steps: int = 200  # rollout length of a check
    keep_opponents: int = 10  # stored opponents (plus the zero opponent)
    keep_egos: int = 10  # stored egos (ranked by ``ego_rule``)
    # how egos are ranked (kept during the joint phase, and chosen at the end): "safe" (worst-case,
    # then mean, safe rate: what every run before this field used; a time-out counts as safe) or
    # "safe-progress" (egos whose worst-case failure rate is at most ``max_failure`` above the
    # best worst-case failure rate among the egos compared first, ranked by their worst-case,
    # then mean, rate of reaching the target within ``progress_steps``; the others after them,
    # by worst-case safe rate). See docs/isaacs.md, "Selection".
    ego_rule: EgoRule = "safe"
    max_failure: float = 0.03
    progress_steps: int | None = None  # None: eval_steps

    def __post_init__(self):
        for name in ("check_every_rounds", "eval_states", "eval_steps", "keep_opponents",
                     "keep_egos"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.ego_rule not in EGO_RULES:
            raise ValueError(f"ego_rule: expected one of {EGO_RULES}, got {self.ego_rule!r}")
        if not 0.0 <= self.max_failure < 1.0:
            raise ValueError(f"max_failure: expected 0 <= max_failure < 1, got "
                             f"{self.max_failure}")
        if self.progress_steps is not None and not 1 <= int(self.progress_steps) <= int(
                self.eval_steps):
            raise ValueError(f"progress_steps: expected None or 1..eval_steps "
                             f"({self.eval_steps}), got {self.progress_steps}")

    def ego_key(self, worst_safe: float, mean_safe: float, worst_reached: float,
                mean_reached: float, best_worst_safe: float | None = None) -> tuple:
        """Sort key of an ego under ``ego_rule`` (larger is better); ``best_worst_safe``: the
        best worst-case safe rate among the egos being compared (default: this ego's)."""
        if self.ego_rule == "safe":
            return (worst_safe, mean_safe)
        best = worst_safe if best_worst_safe is None else best_worst_safe
        if worst_safe >= best - self.max_failure - 1e-12:
            return (1, worst_reached, mean_reached, worst_safe)
        return (0, worst_safe, mean_safe, worst_reached)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """A whole training run."""

    game: GameConfig
    phases: tuple[PhaseConfig, ...]
    network: NetworkConfig = field(default_factory=NetworkConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    leaderboard: LeaderboardConfig = field(default_factory=LeaderboardConfig)
    num_envs: int = 16  # environments stepped in lock-step
    replay_capacity: int = 200_000
    seed: int = 0
    torch_threads: int = 1

    def __post_init__(self):
        if not self.phases:
            raise ValueError("phases: expected at least one phase")
        for name in ("num_envs", "replay_capacity", "torch_threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.replay_capacity < self.sac.batch_size:
            raise ValueError(f"replay_capacity: expected >= batch_size {self.sac.batch_size}, "
                             f"got {self.replay_capacity}")

    @property
    def total_env_steps(self) -> int:
        return sum(p.env_steps for p in self.phases)


# --- presets ------------------------------------------------------------------------------------

PRESET_NAMES = ("full", "authors", "smoke")
MODE_SCENARIOS = ("intersection-neural", "intersection-neural-free")  # the mode-network presets


def _phases(pre_ego: int, pre_opp: int, joint: int, *, per_round: int, updates: int,
            warmup: int, min_replay: int, ego_round_period: int = 5) -> tuple[PhaseConfig, ...]:
    common = dict(steps_per_round=per_round, updates_per_round=updates, min_replay=min_replay)
    return (
        PhaseConfig(kind="pretrain-ego", env_steps=pre_ego, warmup_steps=warmup, **common),
        PhaseConfig(kind="pretrain-opponent", env_steps=pre_opp, warmup_steps=warmup, **common),
        PhaseConfig(kind="joint", env_steps=joint, ego_round_period=ego_round_period, **common),
    )


def preset(scenario: str, game: str = "deception", budget: str = "full", *,
           seed: int = 0, mode: str | None = None,
           floor_anchor_only: bool = False, selection: str | None = None,
           thresholds: tuple[float, ...] = (),
           failure_variant: str | None = None) -> TrainConfig:
    """The configuration of a bundled checkpoint (``budget="full"``) or of a smoke test.

    crossing-18d / full: the authors' phases scaled to this CPU (see docs/isaacs.md for the
    measured throughput that sets the step counts); crossing-5d / full: a shorter schedule;
    intersection-neural(-free) / full (deception only, the mode networks): a static pretraining
    phase, then 0.1 M + 0.1 M + 0.4 M steps (docs/intersection.md part 5: about 1.9 h on one
    shared core at the measured rate).
    ``budget="authors"``: the authors' step counts (1 M + 1 M + 5 M environment steps, facts
    section 3.3) with everything else as ``"full"``.
    ``mode`` overrides the scenario's objective (crossing-18d: "avoid", the authors' game;
    crossing-5d: "reach-avoid"); a reach-avoid game gets the target floor 0.05 (see the trainer's
    module docstring); ``floor_anchor_only`` limits that floor to the discount's anchor term.
    ``thresholds`` trains for other belief thresholds than the scenario's (the trainer builds the
    scenario with them: ``Scenario.with_thresholds``). ``failure_variant`` trains the value for a
    stricter failure set the scenario's margins name (``GameConfig.failure_variant``).
    """
    if budget not in PRESET_NAMES:
        raise ValueError(f"budget: expected one of {PRESET_NAMES}, got {budget!r}")
    if mode is not None and mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES} or None, got {mode!r}")
    if scenario == "crossing-18d":
        dists = (("training", 0.5), ("demo", 0.5))
        game_cfg = GameConfig(scenario=scenario, game=game, distributions=dists,
                              timeout_steps=200)
        # Sized to this shared 2-core machine (docs/isaacs.md): the authors ran 1 M + 1 M + 5 M
        # steps on a GPU. The belief-less robust game (7D) is the baseline: a shorter schedule.
        pre, joint = (300_000, 1_400_000) if game == "deception" else (200_000, 600_000)
        phases = _phases(pre, pre, joint, per_round=2000, updates=200,
                         warmup=50_000, min_replay=50_000)
        board = LeaderboardConfig(check_every_rounds=50, eval_states=400, eval_steps=200)
    elif scenario in MODE_SCENARIOS:
        # intersection-neural (lane discipline) or -free: the mode networks (families.py), the
        # avoid game of crossing-18d (failure = road or collision; reaching y >= 14 m ends the
        # episode as safe); episodes of the scenario's 15 s. Sized for <= 3 h on one core at
        # the env-step rate measured in docs/intersection.md ("Training ISAACS on this
        # scenario"): 0.1 M + 0.1 M + 0.4 M steps.
        if game != "deception":
            raise ValueError(f"game: expected 'deception' on {scenario} (the mode networks; no "
                             f"robust preset exists for it), got {game!r}")
        game_cfg = GameConfig(scenario=scenario, game=game, timeout_steps=150)
        static = PhaseConfig(kind="pretrain-static", env_steps=50_000, warmup_steps=10_000,
                             steps_per_round=2000, updates_per_round=200, min_replay=10_000)
        phases = (static, *_phases(100_000, 100_000, 400_000, per_round=2000, updates=200,
                                   warmup=20_000, min_replay=20_000))
        # 5 + 5 kept (not 10 + 10): a check rolls out 200 starts x (2 + stored opponents) x 150
        # steps through the predictor, the final selection every stored ego against them
        board = LeaderboardConfig(check_every_rounds=50, eval_states=200, eval_steps=150,
                                  keep_opponents=5, keep_egos=5)
    elif scenario == "crossing-5d":
        # reach-avoid, like the exact grid solution it is checked against
        game_cfg = GameConfig(scenario=scenario, game=game, timeout_steps=150, mode="reach-avoid",
                              target_floor=0.05, floor_anchor_only=True)
        phases = _phases(150_000, 150_000, 1_500_000, per_round=2000, updates=200,
                         warmup=20_000, min_replay=20_000)
        board = LeaderboardConfig(check_every_rounds=50, eval_states=400, eval_steps=150)
    else:
        known = ("crossing-18d", "crossing-5d", *MODE_SCENARIOS)
        raise ValueError(f"scenario: expected one of {known}, got {scenario!r}")
    if mode is not None and mode != game_cfg.mode:
        game_cfg = dataclasses.replace(game_cfg, mode=mode,
                                       target_floor=0.05 if mode == "reach-avoid" else None)
    if floor_anchor_only:
        game_cfg = dataclasses.replace(game_cfg, floor_anchor_only=True)
    if thresholds:
        game_cfg = dataclasses.replace(game_cfg, thresholds=tuple(float(t) for t in thresholds))
    if failure_variant is not None:
        game_cfg = dataclasses.replace(game_cfg, failure_variant=str(failure_variant))
    cfg = TrainConfig(game=game_cfg, phases=phases, leaderboard=board, num_envs=64,
                      replay_capacity=300_000, seed=seed,
                      sac=SACConfig(gamma=0.99, critic_lr=3e-4, actor_lr=1e-4))
    # the mode family's static pretraining phase (first), kept (scaled for smoke) by the budgets
    static = [p for p in cfg.phases if p.kind == "pretrain-static"]
    adversarial = [p for p in cfg.phases if p.kind != "pretrain-static"]
    if budget == "authors":
        cfg = dataclasses.replace(cfg, phases=(*static, *_phases(
            1_000_000, 1_000_000, 5_000_000, per_round=2000, updates=200,
            warmup=adversarial[0].warmup_steps, min_replay=adversarial[0].min_replay)))
    if budget == "smoke":
        small = _phases(1000, 1000, 2000, per_round=200, updates=10, warmup=200, min_replay=256)
        if static:
            small = (PhaseConfig(kind="pretrain-static", env_steps=1000, warmup_steps=200,
                                 steps_per_round=200, updates_per_round=10, min_replay=256),
                     *small)
        cfg = dataclasses.replace(
            cfg, phases=small, num_envs=8, replay_capacity=10_000,
            leaderboard=LeaderboardConfig(check_every_rounds=5, eval_states=16, eval_steps=20,
                                          keep_opponents=3, keep_egos=3))
    if selection is not None:
        lb = cfg.leaderboard
        progress = min(100, lb.eval_steps) if scenario == "crossing-18d" else None
        cfg = dataclasses.replace(cfg, leaderboard=dataclasses.replace(
            lb, ego_rule=selection, progress_steps=progress if selection != "safe" else None))
    return cfg


# --- (de)serialisation ------------------------------------------------------------------------

def config_to_dict(cfg: TrainConfig) -> dict:
    return dataclasses.asdict(cfg)


def _tuples(value):
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def config_from_dict(data: dict) -> TrainConfig:
    """Inverse of ``config_to_dict`` (JSON lists become tuples)."""
    if isinstance(data, str):
        data = json.loads(data)
    d = dict(data)
    game = GameConfig(**{k: _tuples(v) for k, v in d.pop("game").items()})
    phases = tuple(PhaseConfig(**p) for p in d.pop("phases"))
    network = NetworkConfig(**{k: _tuples(v) for k, v in d.pop("network").items()})
    sac = SACConfig(**{"optimizer": "foreach", **d.pop("sac")})  # older records: foreach
    board = LeaderboardConfig(**d.pop("leaderboard"))
    return TrainConfig(game=game, phases=phases, network=network, sac=sac, leaderboard=board, **d)

"""Loaded networks as the shield's value function, fallback policy and adversary, and as the
ego policies and opponents of the paper's comparison.

``LearnedGame(artifact, scenario)`` implements, batched on ``games.JointState`` with numpy float64
at the boundary (numpy inference, no torch on the hot path):

* ``value(z) = min_i Q_i(o, pi_e(o), pi_o(o))`` and ``q_value(z, u_e) = min_i Q_i(o, u_e, pi_o(o))``
  with ``o`` the network observation of z (>= 0 safe; the twins' minimum is the pessimistic
  estimate for the ego), ``q_value_and_gradient`` (dQ/du_e by hand-written back-propagation);
* ``control(z) = pi_e(o)`` (deterministic mean: the fallback / Deception Game policy);
* ``action(z, u_e) = pi_o(o)``: the imagined adversary's *raw* action in the opponent's physical
  box (the authors' opponent does not see u_e); the joint dynamics project it onto the inferred
  bound when the opponent is modelled.

The paper's baselines reuse these networks (``authors_code_facts.md`` section 5):

* MAP: the belief policy on a belief made one-hot at the most likely hypothesis of each family;
* contingency: in each family, the hypotheses at or below their threshold are dropped and the
  rest renormalised when at least ``min_pruned`` of them are (type: 1; goal: 5, the authors'
  "more than 4"); if any family was pruned the belief policy runs on that belief, otherwise the
  robust (belief-less) policy drives;
* robust: the policy of the belief-less game on the physical state.

Bundled checkpoints live in ``learned_values/data/isaacs/<scenario>-<game>.safetensors``;
``load("crossing-18d/deception-game")`` returns the ``LearnedGame``. To evaluate a checkpoint of
one's own under a bundled name (everything that loads by name: the registry's egos, opponents and
value source, ``dgshield table2``, the benchmarks), set ``DGSHIELD_CHECKPOINTS`` to
``NAME=PATH`` entries separated by ``os.pathsep``, e.g.
``crossing-18d/deception-game=runs/18d/model.safetensors`` (``dgshield table2 --checkpoint``
does this); the file's metadata is checked as for the bundled one, and worker processes inherit it.
The bundled crossing-18d Deception Game checkpoint is for the scenario's default (calibrated)
thresholds; the one trained for the paper's designer epsilon is
``docs/results/designer_eps_18d/model.safetensors`` (``--thresholds 0.2,0.05 --checkpoint
crossing-18d/deception-game=docs/results/designer_eps_18d/model.safetensors``).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from games.joint import JointState
from games.scenario import Scenario

from .checkpoint import Artifact, load_artifact
from .vec_env import observe

__all__ = ["LearnedGame", "load", "bundled_path", "checkpoint_path", "checkpoint_overrides",
           "CHECKPOINTS_ENV", "available", "map_belief",
           "contingency_belief", "LearnedEgo", "ContingencyEgo", "LearnedOpponent",
           "GAME_ALIASES"]

DATA = Path(__file__).resolve().parent.parent / "data" / "isaacs"
GAME_ALIASES = {"deception-game": "deception", "deception": "deception", "robust": "robust"}


CHECKPOINTS_ENV = "DGSHIELD_CHECKPOINTS"


def bundled_path(scenario: str, game: str) -> Path:
    return DATA / f"{scenario}-{GAME_ALIASES.get(game, game)}.safetensors"


def _canonical(name: str) -> str:
    """``"<scenario>/<game>"`` with the game alias resolved (``deception-game`` -> ``deception``);
    ValueError for anything else."""
    if name.count("/") != 1:
        raise ValueError(f"name: expected '<scenario>/<game>', got {name!r}")
    scen, game = name.split("/")
    if not scen or game not in GAME_ALIASES:
        raise ValueError(f"game: expected '<scenario>/<game>' with game one of "
                         f"{sorted(GAME_ALIASES)}, got {name!r}")
    return f"{scen}/{GAME_ALIASES[game]}"


def checkpoint_overrides(text: str | None = None) -> dict[str, Path]:
    """The ``NAME=PATH`` entries of ``text`` (default: the ``DGSHIELD_CHECKPOINTS`` environment
    variable), keyed by canonical name; ValueError on a malformed entry, a repeated name or a
    path that is not a ``.safetensors`` file."""
    text = os.environ.get(CHECKPOINTS_ENV, "") if text is None else text
    out: dict[str, Path] = {}
    for entry in filter(None, (e.strip() for e in text.split(os.pathsep))):
        name, sep, path = entry.partition("=")
        if not sep or not path:
            raise ValueError(f"{CHECKPOINTS_ENV}: expected NAME=PATH entries separated by "
                             f"{os.pathsep!r}, got {entry!r}")
        key = _canonical(name.strip())
        file = Path(path.strip()).expanduser().resolve()
        if key in out:
            raise ValueError(f"{CHECKPOINTS_ENV}: expected each name once, got {name!r} twice")
        if file.suffix != ".safetensors" or not file.is_file():
            raise ValueError(f"{CHECKPOINTS_ENV}: expected an existing .safetensors file for "
                             f"{name!r}, got {str(file)!r}")
        out[key] = file
    return out


def checkpoint_path(scenario: str, game: str) -> Path:
    """The checkpoint that ``load(f"{scenario}/{game}")`` reads: the ``DGSHIELD_CHECKPOINTS``
    override if there is one, else the bundled file (which may not exist)."""
    key = _canonical(f"{scenario}/{game}")
    return checkpoint_overrides().get(key, bundled_path(scenario, game))


def available() -> tuple[str, ...]:
    """Names ``scenario/game`` of the bundled checkpoints."""
    out = []
    for p in sorted(DATA.glob("*.safetensors")):
        stem = p.stem
        for game in ("deception", "robust"):
            if stem.endswith("-" + game):
                label = "deception-game" if game == "deception" else game
                out.append(f"{stem[:-len(game) - 1]}/{label}")
    return tuple(out)


@dataclass(frozen=True)
class NetworkDescription:
    """A trained game's networks as plain arrays: each network a list of ``(W (in, out), b)``
    layers with ReLU between them and the input normalisation folded into the first; the actors'
    output layers cut to the mean, squashed as ``mid + half_range * tanh``; the critic twins'
    input is ``[observation, u_ego, u_opponent]``; the observation is the physical state followed
    by ``belief[observation_index]``."""

    opponent_layers: list
    critic_layers: tuple
    ego_layers: list
    state_dim: int
    observation_index: np.ndarray
    ego_mid: np.ndarray
    ego_half_range: np.ndarray
    ego_lower: np.ndarray
    ego_upper: np.ndarray
    opponent_mid: np.ndarray
    opponent_half_range: np.ndarray
    opponent_lower: np.ndarray
    opponent_upper: np.ndarray


class LearnedGame:
    """A trained game's networks on one scenario (see the module docstring)."""

    def __init__(self, artifact: Artifact, scenario: Scenario):
        self.artifact, self.scenario = artifact, scenario
        self.game = artifact.game
        self._ego, self._opp, self._critic = (artifact.ego_np, artifact.opponent_np,
                                              artifact.critic_np)
        ego, opp = scenario.dynamics.ego, scenario.dynamics.opponent
        self._ego_box = (ego.control_lower, ego.control_upper)
        self._opp_box = (opp.control_lower, opp.control_upper)
        self._belief_index = np.array(scenario.observation_belief_index, dtype=np.int64)
        self._opp_memo = None
        self._provenance = None

    @property
    def metadata(self) -> dict:
        return self.artifact.metadata

    @property
    def networks(self) -> tuple:
        """``(ego actor, opponent actor, twin critic)``: the numpy networks (``networks.py``)."""
        return self._ego, self._opp, self._critic

    @property
    def shield_record(self) -> dict | None:
        """The checkpoint's calibrated shield configuration and its calibration record
        (``{"config": ..., "calibration": ...}``, see ``checkpoint.write_shield_metadata``), or
        None for a checkpoint that was never calibrated."""
        return self.metadata.get("shield")

    def provenance(self) -> dict:
        """``{"path", "sha256"}`` of the checkpoint file (hashed once)."""
        if self._provenance is None:
            from .checkpoint import content_hash

            path = self.artifact.path
            self._provenance = {"path": str(path), "sha256": content_hash(path)}
        return dict(self._provenance)

    def observation(self, z: JointState) -> np.ndarray:
        return observe(self.scenario, self.game, z)

    def _obs(self, z: JointState) -> np.ndarray:
        obs = np.asarray(self.observation(z), dtype=np.float64)
        if obs.ndim != 2:
            raise ValueError(f"z: expected a batch of states (N, n), got observation shape "
                             f"{obs.shape}")
        return obs

    def _opponent(self, obs: np.ndarray) -> np.ndarray:
        """The opponent actor's action on ``obs`` (clipped to its box), read-only. The last batch
        is remembered: evaluating a shield against this same game as the opponent (the modelled
        adversary) asks for it twice per step, once as the imagined adversary of ``q_value`` and
        once as the opponent's move (``action``), on equal observations."""
        memo = self._opp_memo
        if memo is not None and memo[0].shape == obs.shape and np.array_equal(memo[0], obs):
            return memo[1]
        out = np.clip(self._opp(obs), *self._opp_box)
        out.setflags(write=False)
        self._opp_memo = (obs.copy(), out)
        return out

    def _controls(self, u_e, n: int) -> np.ndarray:
        u = np.asarray(u_e, dtype=np.float64)
        m = self._ego_box[0].size
        if u.shape != (n, m):
            raise ValueError(f"ego_control: expected shape {(n, m)}, got {u.shape}")
        return u

    # --- policies -----------------------------------------------------------------------------
    def control(self, z: JointState) -> np.ndarray:
        return np.clip(self._ego(self._obs(z)), *self._ego_box)

    def action(self, z: JointState, ego_control: np.ndarray | None = None) -> np.ndarray:
        return self._opponent(self._obs(z)).copy()

    # --- values -------------------------------------------------------------------------------
    def value(self, z: JointState) -> np.ndarray:
        obs = self._obs(z)
        u_e = np.clip(self._ego(obs), *self._ego_box)
        u_o = self._opponent(obs)
        return self._critic.q(obs, u_e, u_o)

    def q_value(self, z: JointState, ego_control: np.ndarray) -> np.ndarray:
        obs = self._obs(z)
        u_e = self._controls(ego_control, obs.shape[0])
        return self._critic.q(obs, u_e, self._opponent(obs))

    # --- batch-1 fast paths (``Shield.filter_single``) ---------------------------------------
    def _obs_single(self, physical: np.ndarray, belief: np.ndarray) -> np.ndarray:
        n, nb = self.scenario.dynamics.state_dim, self.scenario.hypotheses.belief_dim
        if np.shape(physical) != (n,) or np.shape(belief) != (nb,):
            raise ValueError(f"expected one state ({n},) and belief ({nb},), got "
                             f"{np.shape(physical)}, {np.shape(belief)}")
        if self.game == "deception":
            return np.concatenate([physical, belief[self._belief_index]])
        return physical

    def q_value_single(self, physical: np.ndarray, belief: np.ndarray,
                       ego_control: np.ndarray) -> float:
        """``q_value`` for one state ``(n,)``, belief ``(nb,)`` and control ``(m,)``."""
        obs = self._obs_single(physical, belief)
        if np.shape(ego_control) != self._ego_box[0].shape:
            raise ValueError(f"ego_control: expected shape {self._ego_box[0].shape}, got "
                             f"{np.shape(ego_control)}")
        u_o = np.minimum(np.maximum(self._opp.single(obs), self._opp_box[0]), self._opp_box[1])
        return self._critic.q_single(obs, ego_control, u_o)

    def control_single(self, physical: np.ndarray, belief: np.ndarray) -> np.ndarray:
        """``control`` for one state."""
        u = self._ego.single(self._obs_single(physical, belief))
        return np.minimum(np.maximum(u, self._ego_box[0]), self._ego_box[1])

    def network_description(self) -> NetworkDescription:
        """The three networks as folded float32 layers, for compiled evaluators (the shield's
        batch-1 kernels, ``shield.protocols.NetworkGame``)."""
        twins = tuple([(w[k], b[k].ravel()) for w, b in self._critic.folded_layers]
                      for k in range(2))
        obs_index = (self._belief_index if self.game == "deception"
                     else np.zeros(0, dtype=np.int64))
        ego, opp = self._ego, self._opp
        return NetworkDescription(
            opponent_layers=opp.mean_layers(), critic_layers=twins, ego_layers=ego.mean_layers(),
            state_dim=self.scenario.dynamics.state_dim, observation_index=obs_index,
            ego_mid=ego.mid, ego_half_range=ego.half_range, ego_lower=self._ego_box[0],
            ego_upper=self._ego_box[1], opponent_mid=opp.mid, opponent_half_range=opp.half_range,
            opponent_lower=self._opp_box[0], opponent_upper=self._opp_box[1])

    def q_value_and_gradient(self, z: JointState, ego_control: np.ndarray):
        obs = self._obs(z)
        u_e = self._controls(ego_control, obs.shape[0])
        return self._critic.q_and_input_gradient(obs, u_e, self._opponent(obs))


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, scenario_name: str, game: str, stamp: tuple,
                 thresholds: tuple = ()) -> LearnedGame:
    """``stamp``: the file's (mtime_ns, size), so that a rewritten file (e.g. a calibration
    stored in its metadata) is loaded again; ``thresholds``: the scenario's belief thresholds
    when not its own (``Scenario.with_thresholds``)."""
    import games

    scenario = games.scenario(scenario_name)
    if thresholds:
        scenario = scenario.with_thresholds(thresholds)
    return LearnedGame(load_artifact(path, scenario, game=game), scenario)


def _own_thresholds(scenario: Scenario) -> tuple:
    """``scenario``'s belief thresholds, or () when they are its named scenario's defaults."""
    import games

    got = tuple(float(f.threshold) for f in scenario.hypotheses.families)
    default = tuple(float(f.threshold) for f in games.scenario(scenario.name).hypotheses.families)
    return () if got == default else got


def load(name: str, scenario: Scenario | None = None, *,
         thresholds_of: Scenario | None = None) -> LearnedGame:
    """A bundled trained game by name ``"<scenario>/<game>"`` (game: ``deception-game`` or
    ``robust``; the ``DGSHIELD_CHECKPOINTS`` override first, see the module docstring), or a
    checkpoint path with the scenario it is for. ``thresholds_of``: load the named game (cached)
    for that scenario's belief thresholds (a checkpoint trained with ``dgshield train
    --thresholds``; loading refuses a checkpoint made for others)."""
    path = Path(name)
    if path.suffix == ".safetensors":
        if scenario is None:
            raise ValueError("load(path): expected the scenario the checkpoint is for, got None")
        return LearnedGame(load_artifact(path, scenario), scenario)
    scen, game = _canonical(name).split("/")
    file = checkpoint_path(scen, game)
    if not file.exists():
        raise ValueError(f"no bundled checkpoint {name!r}: expected one of {list(available())}")
    if scenario is not None:
        if scenario.name != scen:
            raise ValueError(f"scenario: expected {scen!r}, got {scenario.name!r}")
        return LearnedGame(load_artifact(file, scenario, game=game), scenario)
    stat = file.stat()
    thresholds = () if thresholds_of is None else _own_thresholds(thresholds_of)
    return _load_cached(str(file), scen, game, (stat.st_mtime_ns, stat.st_size), thresholds)


# --- modified beliefs (facts section 5) ----------------------------------------------------------

def map_belief(scenario: Scenario, belief: np.ndarray) -> np.ndarray:
    """Each family's marginal made one-hot at its most likely hypothesis."""
    belief = np.asarray(belief, dtype=np.float64)
    out = np.zeros_like(belief)
    for sl in scenario.hypotheses.slices():
        part = belief[..., sl]
        idx = np.argmax(part, axis=-1)
        np.put_along_axis(out[..., sl], idx[..., None], 1.0, axis=-1)
    return out


def _default_min_pruned(size: int) -> int:
    return 1 if size <= 2 else 5


def contingency_belief(scenario: Scenario, belief: np.ndarray,
                       min_pruned: tuple[int, ...] | None = None):
    """``(belief', pruned)``: per family, drop the hypotheses at or below the threshold and
    renormalise when at least ``min_pruned[f]`` are (and one survives); ``pruned (...)`` is True
    where any family was pruned."""
    belief = np.array(belief, dtype=np.float64, copy=True)
    fams = scenario.hypotheses.families
    if min_pruned is None:
        min_pruned = tuple(_default_min_pruned(f.size) for f in fams)
    if len(min_pruned) != len(fams):
        raise ValueError(f"min_pruned: expected {len(fams)} values, got {len(min_pruned)}")
    pruned_any = np.zeros(belief.shape[:-1], dtype=bool)
    for fam, sl, k in zip(fams, scenario.hypotheses.slices(), min_pruned, strict=True):
        part = belief[..., sl]
        low = part <= fam.threshold
        fire = (low.sum(axis=-1) >= k) & ~low.all(axis=-1)
        kept = np.where(low, 0.0, part)
        kept = kept / np.maximum(kept.sum(axis=-1, keepdims=True), 1e-300)
        belief[..., sl] = np.where(fire[..., None], kept, part)
        pruned_any |= fire
    return belief, pruned_any


# --- ego policies and opponents for games.simulate ----------------------------------------------

@dataclass
class LearnedEgo:
    """An ``EgoPolicy`` driving a learned policy, optionally on a modified belief ("map")."""

    game: LearnedGame
    belief: str = "true"  # "true" or "map"

    def __post_init__(self):
        if self.belief not in ("true", "map"):
            raise ValueError(f"belief: expected 'true' or 'map', got {self.belief!r}")

    def reset(self, scenario, initial, trials, seed) -> None:
        pass

    def act(self, z: JointState, step: int) -> np.ndarray:
        if self.belief == "map":
            z = JointState(z.physical, map_belief(self.game.scenario, z.belief))
        return self.game.control(z)


@dataclass
class ContingencyEgo:
    """Belief policy on the pruned belief where a family was pruned, else the robust policy."""

    belief_game: LearnedGame
    robust_game: LearnedGame
    min_pruned: tuple[int, ...] | None = None

    def reset(self, scenario, initial, trials, seed) -> None:
        pass

    def act(self, z: JointState, step: int) -> np.ndarray:
        b, pruned = contingency_belief(self.belief_game.scenario, z.belief, self.min_pruned)
        u = self.robust_game.control(z)
        if np.any(pruned):
            u_b = self.belief_game.control(JointState(z.physical, b))
            u = np.where(pruned[:, None], u_b, u)
        return u


@dataclass
class LearnedOpponent:
    """An ``Opponent`` playing a learned adversary (deterministic mean, as the authors)."""

    game: LearnedGame
    projected: bool = True

    def reset(self, scenario, initial, trials, seed) -> None:
        pass

    def act(self, z: JointState, ego_control: np.ndarray, step: int) -> np.ndarray:
        return self.game.action(z, ego_control)

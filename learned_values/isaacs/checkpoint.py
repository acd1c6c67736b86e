"""Checkpoints of trained games: the three networks as safetensors plus checked metadata.

A file holds the tensors ``ego.*``, ``opponent.*`` and ``critic.*`` (the modules' state dicts,
normalisation buffers included) and, in the safetensors header, ``format`` and ``metadata`` (JSON):

* ``scenario``, ``game`` (``"deception"`` / ``"robust"``), ``observation_names`` (the layout the
  networks read), ``ego_bounds`` / ``opponent_bounds`` (the action boxes), ``thresholds``
  (epsilon per hypothesis family), ``belief_names``;
* ``config`` (the whole ``TrainConfig``), ``seed``, ``steps`` (environment steps, critic, ego and
  opponent updates), ``versions`` (python, numpy, torch, safetensors, this library) and optional
  ``extra`` (leaderboard selection, wall time);
* optional ``shield``: the shield configuration of this value source and the calibration that
  chose it (``write_shield_metadata``, ``dgshield calibrate-shield``).

``load_artifact(path, scenario)`` rebuilds the networks and refuses a file whose format, scenario,
observation layout, action boxes or thresholds differ from the scenario it is loaded for, with a
ValueError that names the field, what was expected and what the file has.

Mode-network checkpoints (``families``: the deception game on a mode belief, intersection-neural)
carry two more checked fields: ``network_family`` (``"mode"``) and ``learning_dynamics``
(``families.learning_dynamics``: the updater's and predictor's classes and a SHA-256 of the
predictor's weights), so a value trained with one predictor is refused on a scenario built with
another. ``load_mode_artifact(path, scenario)`` rebuilds the mode networks,
``load_mode_game(path, scenario)`` gives them as the shield's ``mode_game.ModeGame``;
``load_artifact`` refuses a mode checkpoint (and ``load_mode_artifact`` a flat one) by name.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from games.scenario import Scenario

from ..safetensors_header import read_json_metadata, unreadable
from .config import TrainConfig, config_from_dict, config_to_dict
from .families import build_networks, family_for, learning_dynamics
from .networks import (
    GaussianActor,
    Normalizer,
    NumpyActor,
    NumpyCritic,
    TwinCritic,
    numpy_actor,
    numpy_critic,
)
from .vec_env import observation_names

__all__ = ["FORMAT", "Artifact", "ModeArtifact", "save_artifact", "load_artifact",
           "load_mode_artifact", "load_mode_game", "expected_metadata", "read_metadata",
           "content_hash", "write_shield_metadata"]

FORMAT = "deception-shield/isaacs-v1"


def _versions() -> dict:
    import safetensors

    try:
        from importlib.metadata import version

        lib = version("deception-shield")
    except Exception:  # noqa: BLE001 - not installed as a distribution (e.g. a source checkout)
        lib = "unknown"
    return {"python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "safetensors": safetensors.__version__,
            "deception-shield": lib}


def expected_metadata(scenario: Scenario, game: str) -> dict:
    """The fields a checkpoint must match to be used on ``scenario`` (see the module docstring)."""
    ego, opp = scenario.dynamics.ego, scenario.dynamics.opponent
    out = {
        "scenario": scenario.name,
        "game": game,
        "observation_names": list(observation_names(scenario, game)),
        "ego_bounds": [ego.control_lower.tolist(), ego.control_upper.tolist()],
        "opponent_bounds": [opp.control_lower.tolist(), opp.control_upper.tolist()],
        "thresholds": {f.name: float(f.threshold) for f in scenario.hypotheses.families},
        "belief_names": list(scenario.hypotheses.belief_names()),
    }
    if family_for(scenario, game) == "mode":
        space = scenario.hypotheses
        out["network_family"] = "mode"
        out["state_names"] = list(scenario.dynamics.state_names)
        out["admissible"] = None if space.admissible is None else type(space.admissible).__name__
        out["learning_dynamics"] = learning_dynamics(scenario)
    return out


def save_artifact(path, scenario: Scenario, cfg: TrainConfig, ego: torch.nn.Module,
                  opponent: torch.nn.Module, critic: torch.nn.Module, *, steps: dict,
                  extra: dict | None = None) -> Path:
    """Write the three networks (either family) and the metadata of the module docstring."""
    from safetensors.torch import save_file

    path = Path(path)
    tensors = {}
    for prefix, module in (("ego", ego), ("opponent", opponent), ("critic", critic)):
        for key, value in module.state_dict().items():
            tensors[f"{prefix}.{key}"] = value.detach().contiguous().clone()
    meta = expected_metadata(scenario, cfg.game.game)
    meta.update({"config": config_to_dict(cfg), "seed": int(cfg.seed), "steps": steps,
                 "versions": _versions(), "extra": extra or {}})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT, "metadata": json.dumps(meta)})
    tmp.replace(path)
    return path


def write_shield_metadata(path, shield: dict) -> Path:
    """Store ``shield`` (``{"config": ShieldConfig.to_dict(), "calibration": {...}}``, written
    by ``dgshield calibrate-shield``) in the checkpoint's metadata; the tensors are unchanged. The
    file is replaced atomically."""
    from safetensors.torch import load_file, save_file

    path = Path(path)
    meta = read_metadata(path)
    if not isinstance(shield, dict) or "config" not in shield:
        raise ValueError(f"shield metadata: expected a mapping with a 'config', got {shield!r}")
    meta["shield"] = shield
    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001 - safetensors raises its own error types
        raise _unreadable(path, err) from None
    import shutil

    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT, "metadata": json.dumps(meta)})
    shutil.copymode(path, tmp)  # the file keeps its permissions
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class Artifact:
    """A loaded checkpoint: metadata, torch modules and their numpy twins."""

    path: Path
    metadata: dict
    config: TrainConfig
    ego: GaussianActor
    opponent: GaussianActor
    critic: TwinCritic
    ego_np: NumpyActor
    opponent_np: NumpyActor
    critic_np: NumpyCritic

    @property
    def game(self) -> str:
        return self.metadata["game"]


def _unreadable(path, err) -> ValueError:
    return unreadable(path, FORMAT, "with its training command", err)


def read_metadata(path) -> dict:
    """The checkpoint's metadata (no tensor is loaded); a clear error for a missing, truncated,
    corrupt or foreign file."""
    return read_json_metadata(path, FORMAT, "with its training command")


def content_hash(path) -> str:
    """SHA-256 of the file's bytes (what a result row records about the checkpoint it used)."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check(meta: dict, expected: dict, path) -> None:
    for key, want in expected.items():
        got = meta.get(key)
        if got != want:
            hint = ("; a checkpoint for other belief thresholds comes from `dgshield train "
                    "--thresholds ...` and is used through DGSHIELD_CHECKPOINTS (see "
                    "learned_values.isaacs.policies)" if key == "thresholds" else "")
            raise ValueError(f"{path}: checkpoint field {key!r} does not match: expected "
                             f"{want!r}, got {got!r}{hint}")


def _parts(path) -> dict:
    from safetensors.torch import load_file

    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001 - safetensors raises its own error types
        raise _unreadable(path, err) from None
    return {p: {k[len(p) + 1:]: v for k, v in tensors.items() if k.startswith(p + ".")}
            for p in ("ego", "opponent", "critic")}


def _load_parts(path, parts: dict, **modules) -> None:
    """Load each module's tensors from ``parts[name]``; a mismatch is the library's error."""
    for name, module in modules.items():
        try:
            module.load_state_dict(parts[name])
        except RuntimeError as err:
            raise ValueError(f"{path}: the {name} tensors do not fit the network of its config: "
                             f"{err}") from None


def load_artifact(path, scenario: Scenario, *, game: str | None = None) -> Artifact:
    """Load and check a checkpoint of the flat networks for ``scenario`` (and ``game`` when
    given); a mode-network checkpoint is refused (``load_mode_artifact``)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"expected a checkpoint at {path}, got no such file")
    meta = read_metadata(path)
    want_game = meta.get("game") if game is None else game
    expected = expected_metadata(scenario, want_game)
    if want_game == "robust":
        # the robust game plays the whole opponent box on the physical state: no belief threshold
        # enters its value, so it serves a scenario built with other thresholds (recorded anyway)
        expected.pop("thresholds")
    if meta.get("network_family", "flat") != "flat":
        raise ValueError(f"{path}: checkpoint field 'network_family' does not match: expected "
                         f"'flat' (load_artifact), got {meta.get('network_family')!r} (load it "
                         f"with load_mode_artifact / load_mode_game)")
    _check(meta, expected, path)
    cfg = config_from_dict(meta["config"])
    parts = _parts(path)
    obs_dim = len(meta["observation_names"])
    centre = parts["ego"]["norm.centre"].numpy()
    scale = parts["ego"]["norm.scale"].numpy()
    ego_m, opp_m = scenario.dynamics.ego, scenario.dynamics.opponent
    net = cfg.network
    ego = GaussianActor(obs_dim, ego_m.control_lower, ego_m.control_upper, net.actor_hidden,
                        Normalizer(centre, scale), net.log_std_bounds)
    opponent = GaussianActor(obs_dim, opp_m.control_lower, opp_m.control_upper,
                             net.actor_hidden, Normalizer(centre, scale), net.log_std_bounds)
    critic = TwinCritic(obs_dim, (ego_m.control_lower, ego_m.control_upper),
                        (opp_m.control_lower, opp_m.control_upper), net.critic_hidden,
                        Normalizer(centre, scale))
    _load_parts(path, parts, ego=ego, opponent=opponent, critic=critic)
    for module in (ego, opponent, critic):
        module.eval()
    return Artifact(path, meta, cfg, ego, opponent, critic, numpy_actor(ego),
                    numpy_actor(opponent), numpy_critic(critic))


@dataclass(frozen=True)
class ModeArtifact:
    """A loaded mode-network checkpoint: metadata, config and the torch modules (``ego`` a
    ``ModeEgoActor``, ``opponent`` the trainer's ``families.ObservedModeAdversary`` around a
    ``ModeAdversary``, ``critic`` a ``TwinModeCritic``)."""

    path: Path
    metadata: dict
    config: TrainConfig
    ego: torch.nn.Module
    opponent: torch.nn.Module
    critic: torch.nn.Module

    @property
    def adversary(self):
        """The bare ``ModeAdversary`` (what ``ModeGame`` takes)."""
        return self.opponent.net


def load_mode_artifact(path, scenario: Scenario) -> ModeArtifact:
    """Load and check a mode-network checkpoint for ``scenario`` (module docstring): scenario,
    layout, bounds, thresholds, network family, admissible set and learning dynamics must match,
    else a ValueError names the field."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"expected a checkpoint at {path}, got no such file")
    meta = read_metadata(path)
    if family_for(scenario, "deception") != "mode":
        raise ValueError(f"scenario: expected one with a mode belief (intersection-neural), got "
                         f"{scenario.name!r}")
    if meta.get("network_family", "flat") != "mode":
        raise ValueError(f"{path}: checkpoint field 'network_family' does not match: expected "
                         f"'mode', got {meta.get('network_family', 'flat')!r} (load it with "
                         f"load_artifact)")
    _check(meta, expected_metadata(scenario, "deception"), path)
    cfg = config_from_dict(meta["config"])
    parts = _parts(path)
    n = scenario.dynamics.state_dim
    try:
        centre = parts["ego"]["inputs.norm.centre"].numpy()
        scale = parts["ego"]["inputs.norm.scale"].numpy()
    except KeyError:
        raise ValueError(f"{path}: expected the mode ego's normaliser tensors "
                         f"(ego.inputs.norm.*), got none") from None
    if centre.shape != (n,):
        raise ValueError(f"{path}: expected a normaliser of the {n} physical states, got shape "
                         f"{tuple(centre.shape)}")
    _, ego, opponent, critic = build_networks(scenario, cfg, centre, scale)
    _load_parts(path, parts, ego=ego, opponent=opponent, critic=critic)
    return ModeArtifact(path, meta, cfg, ego, opponent, critic)


def load_mode_game(path, scenario: Scenario, *, backend: str = "torch"):
    """A trained checkpoint as the shield's value source, fallback and imagined adversary
    (``mode_game.ModeGame`` with ``trained=True``)."""
    from .mode_game import ModeGame

    art = load_mode_artifact(path, scenario)
    return ModeGame(scenario, art.ego, art.adversary, art.critic, trained=True, backend=backend)

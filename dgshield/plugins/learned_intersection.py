"""Learned ISAACS mode networks on intersection-neural: the Deception Game ego, the trained
predictor-steering adversary and the value source.

The checkpoint is ``learned_values/data/isaacs/intersection-neural-deception.safetensors`` (or
the ``DGSHIELD_CHECKPOINTS`` override of ``intersection-neural/deception``), trained by ``dgshield
train --scenario intersection-neural`` (docs/intersection.md, part 5). It is loaded with
``checkpoint.load_mode_artifact``, which refuses a scenario built with other learning dynamics
(the kinematic updater, another predictor), so these names need the scenario that ``dgshield
table3`` builds: ``games.scenario("intersection-neural", updater=load_updater())``. Without the
file every name raises a ValueError saying how to get one.

Names (intersection-neural only; the same names keep their crossing factories elsewhere):

* ego ``deception-game``: the ego actor's deterministic action;
* opponent ``belief-adversary``: the trained adversary's deterministic action (the mean of its
  most probable mixture component), inside the inferred bound by construction: the
  predictor-steering adversary of the paper's third case;
* value source ``deception-game``: the twin critic's minimum, the ego actor as fallback, the
  adversary as the imagined opponent; ``NOMINAL+deception-game`` shields any nominal with it
  (e.g. ``mpc+deception-game``, ``ilqr+deception-game``), and ``mpc-vc``
  (``dgshield.plugins.value_constrained``) constrains its MPC's first control by its critic
  and carries its shield.

The value source's shield is the one stored in the checkpoint's metadata (``dgshield
calibrate-shield --scenario intersection-neural --write``), else ``uncalibrated_config()``: the
value monitor at margin 0 (the rollout monitor would run the predictor inside every imagined
step: 83 ms a decision, docs/intersection.md part 4). No recovery: the scenario has no learned
robust value source.
"""

from __future__ import annotations

from games.scenario import Scenario

from ..registry import ValueSource, register_for_scenarios, shield_config_from_record

SCENARIOS = ("intersection-neural",)
GAME = "deception"


def uncalibrated_config():
    """The shield of a mode checkpoint that was never calibrated: switch on the value monitor at
    margin 0 (rows record ``"uncalibrated default"``)."""
    from shield.core import ShieldConfig

    return ShieldConfig(mode="switch", monitor="value", margin=0.0)


def checkpoint_file(scenario: Scenario):
    from learned_values.isaacs.policies import checkpoint_path

    path = checkpoint_path(scenario.name, GAME)
    if scenario.name not in SCENARIOS or not path.exists():
        raise ValueError(
            f"learned mode networks: expected a trained checkpoint of {scenario.name!r} at "
            f"{path}, got none (train one with dgshield train --scenario intersection-neural "
            f"--out DIR, then copy DIR/model.safetensors there or set DGSHIELD_CHECKPOINTS="
            f"intersection-neural/deception=DIR/model.safetensors)")
    return path


def load(scenario: Scenario):
    """``(ModeGame, ModeArtifact)`` of the checkpoint for ``scenario`` (numpy backend)."""
    from learned_values.isaacs.checkpoint import load_mode_artifact
    from learned_values.isaacs.mode_game import ModeGame

    art = load_mode_artifact(checkpoint_file(scenario), scenario)
    game = ModeGame(scenario, art.ego, art.adversary, art.critic, trained=True, backend="numpy")
    return game, art


def provenance(scenario: Scenario) -> dict:
    from learned_values.isaacs.checkpoint import content_hash

    path = checkpoint_file(scenario)
    return {f"{scenario.name}/{GAME}": {"path": str(path), "sha256": content_hash(path)}}


def _ego(scenario, **kw):
    from learned_values.isaacs.policies import LearnedEgo

    return LearnedEgo(load(scenario)[0], **kw)


def _opponent(scenario, **kw):
    from learned_values.isaacs.policies import LearnedOpponent

    return LearnedOpponent(load(scenario)[0], **kw)


def value_source(scenario, **kw) -> ValueSource:
    game, art = load(scenario)
    config, calibration = shield_config_from_record(art.metadata.get("shield"),
                                                    uncalibrated_config())
    origin = {"value_source": f"{scenario.name}/{GAME}", "artifacts": provenance(scenario),
              "calibration": calibration}
    return ValueSource(value_function=game, fallback=game, adversary=game, shield_config=config,
                       origin=origin, recovery=None)


def register() -> None:
    """Register the learned intersection-neural ego, opponent and value source (plug-in)."""
    text = "intersection-neural: "
    register_for_scenarios("ego", "deception-game", SCENARIOS, _ego,
                           text + "learned Deception Game policy (mode networks)",
                           artifacts=provenance)
    register_for_scenarios("opponent", "belief-adversary", SCENARIOS, _opponent,
                           text + "learned predictor-steering adversary, inside the inferred "
                           "bound", artifacts=provenance)
    register_for_scenarios("value source", "deception-game", SCENARIOS, value_source,
                           text + "the learned mode critic, ego actor and adversary",
                           artifacts=provenance)

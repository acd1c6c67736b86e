"""Learned ISAACS policies, adversaries and the shield value source on crossing-18d."""

from __future__ import annotations

from games.scenario import Scenario

from ..registry import (
    DEFAULT_RECOVERY,
    ValueSource,
    recovering_ego_factory,
    register_for_scenarios,
    shield_config_from_record,
)

# --- learned ISAACS policies on crossing-18d (learned_values.isaacs; bundled checkpoints). The
# factories dispatch on the scenario: crossing-18d uses the bundled checkpoints; a name registered
# before for other scenarios (e.g. the crossing-5d grid adversaries) keeps its factory there, and a
# new name raises a clear ValueError elsewhere.
_ISAACS_SCENARIOS = ("crossing-18d",)


def _isaacs_game(scenario: Scenario, game: str):
    from learned_values.isaacs.policies import checkpoint_path, load

    if scenario.name not in _ISAACS_SCENARIOS or not checkpoint_path(scenario.name, game).exists():
        raise ValueError(f"learned {game} policy: expected a scenario with a bundled ISAACS "
                         f"checkpoint ({', '.join(_ISAACS_SCENARIOS)}), got {scenario.name!r}")
    return load(f"{scenario.name}/{game}", thresholds_of=scenario)


def _artifacts(*games: str):
    def artifacts(scenario):
        return {f"{scenario.name}/{g}": _isaacs_game(scenario, g).provenance() for g in games}
    return artifacts


_EGO_GAMES = {"map": ("deception",), "contingency": ("deception", "robust"),
              "robust": ("robust",), "deception-game": ("deception",)}


def _learned_ego(kind: str):
    def factory(scenario, **kw):
        from learned_values.isaacs.policies import ContingencyEgo, LearnedEgo

        if kind == "contingency":
            return ContingencyEgo(_isaacs_game(scenario, "deception"),
                                  _isaacs_game(scenario, "robust"), **kw)
        if kind == "robust":
            return LearnedEgo(_isaacs_game(scenario, "robust"), **kw)
        return LearnedEgo(_isaacs_game(scenario, "deception"),
                          belief="map" if kind == "map" else "true", **kw)
    return factory


def _learned_opponent(game: str, projected: bool):
    def factory(scenario, **kw):
        from learned_values.isaacs.policies import LearnedOpponent

        return LearnedOpponent(_isaacs_game(scenario, game), projected=projected, **kw)
    return factory


def uncalibrated_config():
    """The shield of a checkpoint that carries no calibrated configuration (e.g. one trained by
    a user and not yet passed through ``dgshield calibrate-shield``): the rollout monitor, 20
    imagined steps, switch, terminal value check 0.2 (the configuration table2 used before
    calibration existed; docs/shield.md). Rows record it as ``"uncalibrated default"``."""
    from shield.core import ShieldConfig

    return ShieldConfig(mode="switch", monitor="rollout", horizon=20, terminal_margin=0.2)


def learned_value_source(game, default_config=None, default_recovery=None) -> ValueSource:
    """The value source of a loaded ``LearnedGame``: its critic, policy and adversary, and the
    shield configuration stored in its checkpoint (else ``default_config``, by default
    ``uncalibrated_config()``); the recovery stored with it (key ``recovery``, null for none),
    else ``default_recovery``."""
    default = uncalibrated_config() if default_config is None else default_config
    config, calibration = shield_config_from_record(game.shield_record, default)
    origin = {"value_source": f"{game.scenario.name}/{game.game}",
              "artifacts": {f"{game.scenario.name}/{game.game}": game.provenance()},
              "calibration": calibration}
    record = game.shield_record or {}
    recovery = record["recovery"] if "recovery" in record else default_recovery
    return ValueSource(value_function=game, fallback=game, adversary=game,
                       shield_config=config, origin=origin, recovery=recovery)


def _learned_value_source(scenario, **kw):
    return learned_value_source(_isaacs_game(scenario, "deception"),
                                default_recovery=DEFAULT_RECOVERY)


def _robust_value_source(scenario, **kw):
    """The learned robust game (the opponent's whole box): its imagined adversary is not
    projected onto an inferred bound."""
    import dataclasses

    return learned_value_source(_isaacs_game(scenario, "robust"),
                                dataclasses.replace(uncalibrated_config(), project=False))


_EGOS = (("map", "map", "learned belief policy on the one-hot MAP belief"),
         ("contingency", "contingency", "learned belief policy on the pruned belief, else robust"),
         ("robust", "robust", "learned belief-less robust policy (full opponent box)"),
         ("deception-game", "deception-game", "learned Deception Game policy"))
_OPPONENTS = (("belief-adversary", "deception", True, "learned belief-space adversary, projected"),
              ("belief-adversary-unmodeled", "deception", False,
               "learned belief-space adversary, not projected (unmodelled)"),
              ("physical-adversary", "robust", True,
               "learned non-belief adversary on the physical state, projected"))


def register() -> None:
    """Register the learned crossing-18d egos, opponents and value source (plug-in entry)."""
    scenarios = _ISAACS_SCENARIOS
    for name, kind, text in _EGOS:
        register_for_scenarios("ego", name, scenarios, _learned_ego(kind), f"crossing-18d: {text}",
                               artifacts=_artifacts(*_EGO_GAMES[kind]))
    register_for_scenarios("ego", "deception-game-recovering", scenarios,
                           recovering_ego_factory("deception-game", "robust"),
                           "crossing-18d: learned Deception Game policy, the learned robust one "
                           "while the opponent acts outside the inferred bound",
                           artifacts=_artifacts("deception", "robust"))
    for name, game, projected, text in _OPPONENTS:
        register_for_scenarios("opponent", name, scenarios, _learned_opponent(game, projected),
                               f"crossing-18d: {text}", artifacts=_artifacts(game))
    register_for_scenarios("value source", "deception-game", scenarios, _learned_value_source,
                           "crossing-18d: the learned Deception Game critic, policy and "
                           "adversary", artifacts=_artifacts("deception"))
    register_for_scenarios("value source", "robust", scenarios, _robust_value_source,
                           "crossing-18d: the learned robust (all types) critic, policy and "
                           "adversary", artifacts=_artifacts("robust"))

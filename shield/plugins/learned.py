"""Learned ISAACS policies, adversaries and the shield value source on crossing-18d."""

from __future__ import annotations

from games.scenario import Scenario

from ..registry import ValueSource, register_for_scenarios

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
    return load(f"{scenario.name}/{game}")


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


def _learned_value_source(scenario, **kw):
    dg = _isaacs_game(scenario, "deception")
    return ValueSource(value_function=dg, fallback=dg, adversary=dg)


for _name, _kind, _text in (
        ("map", "map", "learned belief policy on the one-hot MAP belief"),
        ("contingency", "contingency", "learned belief policy on the pruned belief, else robust"),
        ("robust", "robust", "learned belief-less robust policy (full opponent box)"),
        ("deception-game", "deception-game", "learned Deception Game policy"),
):
    register_for_scenarios("ego", _name, _ISAACS_SCENARIOS, _learned_ego(_kind),
                          f"crossing-18d: {_text}")
for _name, _game, _proj, _text in (
        ("belief-adversary", "deception", True, "learned belief-space adversary, projected"),
        ("belief-adversary-unmodeled", "deception", False,
         "learned belief-space adversary, not projected (unmodelled)"),
        ("physical-adversary", "robust", True,
         "learned non-belief adversary on the physical state, projected"),
):
    register_for_scenarios("opponent", _name, _ISAACS_SCENARIOS, _learned_opponent(_game, _proj),
                          f"crossing-18d: {_text}")
register_for_scenarios("value source", "deception-game", _ISAACS_SCENARIOS, _learned_value_source,
                      "crossing-18d: the learned Deception Game critic, policy and adversary")

"""Training for a stricter failure set (``GameConfig.failure_variant``): intersection-neural's
"own-lane" margins by hand and as a property (never above the scenario's failure, equal to it
where the ego's footprint is east of the centre line), and a tiny run whose environments,
leaderboard and checkpoint use it while the checkpoint still serves the scenario itself."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games.scenarios import intersection as ix
from learned_values.isaacs import preset
from learned_values.isaacs.config import config_from_dict, config_to_dict
from learned_values.isaacs.families import with_failure_variant

NORTH, SOUTH = math.pi / 2, -math.pi / 2


def test_own_lane_margin_by_hand():
    strict = ix.IntersectionMargins().variant("own-lane")
    # ego on its lane centre heading north, opponent far away: the lane term is the road term
    centre = np.array([1.875, -30.0, 5.0, NORTH, -1.875, 30.0, 5.0, SOUTH])
    terms = strict.failure_terms(centre)
    assert terms["lane"] == pytest.approx(1.875 - ix.DISC_RADIUS)
    assert strict.failure(centre) == pytest.approx(1.875 - ix.DISC_RADIUS)
    # on the centre line: safe for the scenario (2.58 m from the kerb), a failure for the variant
    line = centre.copy()
    line[0] = 0.0
    assert ix.IntersectionMargins().failure(line) == pytest.approx(3.75 - ix.DISC_RADIUS)
    assert strict.failure(line) == pytest.approx(-ix.DISC_RADIUS)
    # heading east from x = 1: the rear disc (0.15 m behind the axle) is the westmost
    east = centre.copy()
    east[0], east[3] = 1.0, 0.0
    assert strict.failure_terms(east)["lane"] == pytest.approx(1.0 - 0.15 - ix.DISC_RADIUS)
    assert "lane" not in ix.IntersectionMargins().failure_terms(centre)
    with pytest.raises(ValueError, match="expected one of \\('own-lane',\\)"):
        ix.IntersectionMargins().variant("other-lane")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-12, 12), min_size=8, max_size=8))
def test_own_lane_failure_is_the_minimum_of_the_scenarios_and_the_lane_term(values):
    x = np.array(values)
    x[3], x[7] = x[3] / 4.0, x[7] / 4.0  # headings in [-3, 3] rad
    base, strict = ix.IntersectionMargins(), ix.IntersectionMargins().variant("own-lane")
    terms = strict.failure_terms(x)
    assert strict.failure(x) <= base.failure(x)
    assert strict.failure(x) == pytest.approx(min(base.failure(x), terms["lane"]))
    discs_x = x[0] + np.asarray(ix.DISC_OFFSETS) * np.cos(x[3])
    assert terms["lane"] == pytest.approx(discs_x.min() - ix.DISC_RADIUS)


def test_the_variant_scenario_keeps_name_dynamics_and_starts():
    sc = games.scenario("intersection-neural")
    strict = with_failure_variant(sc, "own-lane")
    assert strict.name == sc.name and strict.game is sc.game
    assert strict.margins.own_lane and not sc.margins.own_lane
    a, b = sc.sample_initial(3, range(5)), strict.sample_initial(3, range(5))
    np.testing.assert_array_equal(a.physical, b.physical)
    with pytest.raises(ValueError, match="offers none"):
        with_failure_variant(games.scenario("crossing-18d"), "own-lane")


def test_the_config_records_the_variant_and_round_trips():
    cfg = preset("intersection-neural", budget="smoke", failure_variant="own-lane")
    assert cfg.game.failure_variant == "own-lane"
    assert config_from_dict(config_to_dict(cfg)) == cfg
    old = config_to_dict(preset("intersection-neural", budget="smoke"))
    old["game"].pop("failure_variant")  # a record written before the field existed
    assert config_from_dict(old).game.failure_variant is None


def test_a_tiny_run_trains_on_the_variant_and_its_checkpoint_loads_on_the_scenario(tmp_path):
    from test_isaacs_modes import tiny_config

    from learned_values.isaacs.checkpoint import load_mode_artifact
    from learned_values.isaacs.trainer import Trainer

    sc = games.scenario("intersection-neural")
    cfg = tiny_config()
    cfg = dataclasses.replace(cfg, game=dataclasses.replace(cfg.game,
                                                            failure_variant="own-lane"))
    trainer = Trainer(sc, cfg, tmp_path / "run", progress=False, tensorboard=False)
    assert trainer.scenario.margins.own_lane and trainer.env.margins.margins.own_lane
    result = trainer.run()
    assert trainer.env.margins.own_lane  # after the static phase: the variant's full margins
    art = load_mode_artifact(result.artifact, sc)
    assert art.config.game.failure_variant == "own-lane"
    with pytest.raises(ValueError, match="offers none"):
        Trainer(games.scenario("crossing-18d"), dataclasses.replace(
            preset("crossing-18d", budget="smoke"), game=dataclasses.replace(
                preset("crossing-18d", budget="smoke").game, failure_variant="own-lane")),
            tmp_path / "flat", progress=False, tensorboard=False)

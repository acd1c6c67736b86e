"""The learned mode networks by name on intersection-neural (dgshield.plugins.learned_intersection):
the ego, the adversary and the value source read the checkpoint under the name
``intersection-neural/deception``, refuse a scenario with other learning dynamics and say how to
get a checkpoint when there is none; the crossing names are unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import games
from dgshield import registry
from games.simulate import simulate
from learned_values.isaacs import policies


def test_without_a_checkpoint_every_name_says_how_to_get_one(neural, monkeypatch, tmp_path):
    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    monkeypatch.setattr(policies, "DATA", tmp_path)  # no bundled file
    for make, name in ((registry.make_ego, "deception-game"),
                       (registry.make_opponent, "belief-adversary"),
                       (registry.make_value_source, "deception-game"),
                       (registry.make_ego, "lane-keep+deception-game")):
        with pytest.raises(ValueError, match="dgshield train --scenario intersection-neural"):
            make(name, neural)


def test_the_names_play_the_checkpoints_networks(neural, named_mode_checkpoint):
    from learned_values.isaacs.checkpoint import content_hash, load_mode_game

    game = load_mode_game(named_mode_checkpoint, neural)
    z = neural.sample_initial(3, range(6))
    ego = registry.make_ego("deception-game", neural)
    np.testing.assert_allclose(ego.act(z, 0), game.control(z), rtol=1e-4, atol=1e-5)
    u_e = game.control(z)
    opp = registry.make_opponent("belief-adversary", neural)
    u_o = opp.act(z, u_e, 0)
    np.testing.assert_allclose(u_o, game.action(z, u_e), rtol=1e-4, atol=1e-5)
    space = neural.hypotheses
    for i in range(z.physical.shape[0]):  # the predictor-steering adversary stays in the bound
        bound = space.inferred_bound(z.physical[i], z.belief[i])
        assert bound.contains(u_o[i], tol=1e-5)

    source = registry.make_value_source("deception-game", neural)
    np.testing.assert_allclose(source.value_function.value(z), game.value(z), rtol=1e-4,
                               atol=1e-4)
    described = source.shield(neural).describe()
    assert described["config"]["monitor"] == "value" and described["config"]["margin"] == 0.0
    assert "uncalibrated" in str(described["calibration"])
    sha = content_hash(named_mode_checkpoint)
    assert described["artifacts"]["intersection-neural/deception"]["sha256"] == sha
    files = registry.artifacts("ego", "lane-keep+deception-game", neural)
    assert files["intersection-neural/deception"]["sha256"] == sha


def test_a_shielded_nominal_runs_in_the_simulator(neural, named_mode_checkpoint):
    ego = registry.make_ego("lane-keep+deception-game", neural)
    opp = registry.make_opponent("belief-adversary", neural)
    result = simulate(neural, ego, opp, seed=5, trials=range(3))
    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    for i in range(3):
        u = result.ego_controls[i, :result.active_steps[i]]
        assert u.shape[0] > 0 and np.all(np.isfinite(u))
        assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))
    # the learned adversary acts inside the inferred bound on every step (none is projected)
    assert np.all(result.violation_steps == 0)


def test_another_learning_dynamics_is_refused(named_mode_checkpoint):
    kinematic = games.scenario("intersection-neural")  # the constant-turn-rate updater
    with pytest.raises(ValueError, match="learning_dynamics"):
        registry.make_value_source("deception-game", kinematic)


def test_the_crossing_names_are_unchanged(named_mode_checkpoint):
    crossing = games.scenario("crossing-18d")
    source = registry.make_value_source("deception-game", crossing)
    assert source.origin["value_source"] == "crossing-18d/deception"
    assert "intersection-neural" in registry.describe()["value"]["deception-game"]


def test_table3_runs_the_learned_names(named_mode_checkpoint, tmp_path, capsys):
    import json

    from dgshield.cli import main

    out = tmp_path / "t3.json"
    egos = ["deception-game", "lane-keep+deception-game", "mpc-vc"]
    assert main(["table3", "--trials", "2", "--egos", ",".join(egos),
                 "--opponents", "belief-adversary", "--no-progress", "--json", str(out)]) == 0
    assert "not available" not in capsys.readouterr().err
    rows = json.loads(out.read_text())
    assert [(r["ego"], r["opponent"]) for r in rows] == [(e, "belief-adversary") for e in egos]
    for row in rows:
        assert "intersection-neural/deception" in row["artifacts"]
        assert row["trials"] == 2


def test_compare_runs_the_learned_names_on_the_predictor_scenario(named_mode_checkpoint, tmp_path):
    """``dgshield compare --scenario intersection-neural`` builds the scenario with the bundled
    predictor (as table3 does), so the checkpoint's learning dynamics match and the learned
    names run; ``--predictor`` is refused on a crossing."""
    import json

    from dgshield.cli import main

    out = tmp_path / "c.json"
    assert main(["compare", "--scenario", "intersection-neural", "--ego", "deception-game",
                 "--opponent", "belief-adversary", "--trials", "2", "--no-progress",
                 "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    assert (row["ego"], row["opponent"], row["trials"]) == ("deception-game", "belief-adversary", 2)
    assert "intersection-neural/deception" in row["artifacts"]
    from learned_values.isaacs.checkpoint import content_hash
    from learned_values.predictor.updater import bundled_path

    assert row["artifacts"]["intersection-neural/predictor"]["sha256"] == content_hash(
        bundled_path())  # the scenario's own file is in the row too
    from argparse import Namespace

    from dgshield.commands.scenario_options import scenario_from_args

    with pytest.raises(ValueError, match="--predictor: expected it only with"):
        scenario_from_args(Namespace(scenario="crossing-18d", predictor="x.safetensors"))


def test_calibrate_shield_stores_a_value_monitor_in_the_mode_checkpoint(
        neural, tiny_mode_checkpoint, tmp_path, monkeypatch):
    """``dgshield calibrate-shield --scenario intersection-neural --write``: the predictor
    scenario, the value-monitor candidates, the record stored in (a copy of) the checkpoint and
    read back by the value source; the checkpoint's tensors are unchanged."""
    import json
    import shutil

    from dgshield.cli import main
    from learned_values.isaacs.checkpoint import load_mode_artifact, read_metadata

    copy = tmp_path / "model.safetensors"
    shutil.copy(tiny_mode_checkpoint, copy)
    monkeypatch.setenv(policies.CHECKPOINTS_ENV, f"intersection-neural/deception={copy}")
    record = tmp_path / "cal.json"
    code = main(["calibrate-shield", "--scenario", "intersection-neural", "--nominal",
                 "lane-keep", "--trials", "2", "--candidates", "0,4", "--opponents",
                 "greedy-adversary", "--alpha", "0.99", "--no-progress", "--json", str(record),
                 "--write"])
    calibration = json.loads(record.read_text())
    assert code == (0 if calibration["met"] else 1)  # the tiny networks need not pass
    assert [c["config"]["margin"] for c in calibration["candidates"]] == [0.0, 1.0]
    assert all(c["config"]["monitor"] == "value" for c in calibration["candidates"])
    stored = read_metadata(copy)["shield"]
    chosen = calibration["candidates"][[0, 4].index(calibration["chosen"])]["config"]
    assert stored["config"] == chosen
    source = registry.make_value_source("deception-game", neural)
    assert source.shield_config.to_dict() == chosen
    before = load_mode_artifact(tiny_mode_checkpoint, neural)
    after = load_mode_artifact(copy, neural)
    for key, value in before.critic.state_dict().items():
        assert (after.critic.state_dict()[key] == value).all()


def test_the_bundled_value_loads_checked_and_its_shield_acts_in_bounds(neural, monkeypatch):
    """The bundled intersection-neural checkpoint: metadata checked against the predictor
    scenario (and refused on the kinematic one), trained for the own-lane failure variant, its
    calibrated shield stored; the shielded MPC returns finite controls inside the box."""
    from learned_values.isaacs.checkpoint import load_mode_artifact, read_metadata

    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    path = policies.bundled_path("intersection-neural", "deception")
    art = load_mode_artifact(path, neural)
    assert art.config.game.failure_variant == "own-lane"
    shield = read_metadata(path)["shield"]
    assert shield["config"]["monitor"] == "value" and shield["calibration"]["seed"] != 0
    assert shield["config"]["latch"] and shield["config"]["min_hold_steps"] == 10
    assert all(c["config"]["latch"] for c in shield["calibration"]["candidates"])
    with pytest.raises(ValueError, match="learning_dynamics"):
        load_mode_artifact(path, games.scenario("intersection-neural"))
    ego = registry.make_ego("mpc+deception-game", neural)
    z = neural.sample_initial(2, range(4))
    ego.reset(neural, z, np.arange(4), 2)
    u = ego.act(z, 0)
    u = np.asarray(getattr(u, "control", u))
    lo, hi = neural.dynamics.ego.control_lower, neural.dynamics.ego.control_upper
    assert u.shape == (4, 2) and np.all(np.isfinite(u))
    assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))


def test_the_bundled_value_blends_in_bounds_and_certifies_what_it_blends(neural, monkeypatch):
    """The blend mode on the mode networks: every control finite and in the box, the reasons
    those of a blend, and a BLENDED control certified by the source's own Q."""
    from shield.reasons import Reason

    monkeypatch.delenv(policies.CHECKPOINTS_ENV, raising=False)
    guard = registry.make_shield("deception-game", neural,
                                 shield_overrides={"mode": "blend", "latch": False})
    z = neural.sample_initial(4, range(24))
    ego = neural.dynamics.ego
    rng = np.random.default_rng(0)
    nominal = rng.uniform(ego.control_lower, ego.control_upper, (24, ego.control_dim))
    d = guard.filter(z, nominal)
    assert d.control.shape == (24, 2) and np.all(np.isfinite(d.control))
    assert np.all((d.control >= ego.control_lower - 1e-9) & (d.control <= ego.control_upper + 1e-9))
    allowed = {"CERTIFIED", "BLENDED", "BLEND_INFEASIBLE", "BLEND_RECHECK_FAILED", "SWITCHED"}
    assert set(d.reasons()) <= allowed
    assert any(r.startswith("BLEND") for r in d.reasons())  # the blend path ran
    blended = d.reason == int(Reason.BLENDED)
    if blended.any():
        q = guard.value_function.q_value(z[blended], d.control[blended])
        assert np.all(q >= guard.config.margin - 1e-6)

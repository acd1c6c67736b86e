"""The intersection-neural predictor: data generator, network, NMS, checkpoints, training and
the learning dynamics built on it (learned_values.predictor)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import games
from games.scenarios import intersection as ix
from learned_values.predictor import drivers
from learned_values.predictor.generator import (
    GeneratorConfig,
    cut_windows,
    generate_episodes,
    split_seed,
)

torch = pytest.importorskip("torch")

from learned_values.predictor import checkpoint as ckpt  # noqa: E402
from learned_values.predictor.model import (  # noqa: E402
    ModelConfig,
    NumpyPredictorNet,
    PredictorNet,
    features,
    interpolation_matrix,
    select_modes,
    wta_loss,
)

SMALL = GeneratorConfig(episodes={"train": 30, "validation": 10, "test": 20})


# --- generator -------------------------------------------------------------------------------

def test_generator_is_deterministic_per_episode_and_split():
    a = generate_episodes(SMALL, "test")
    b = generate_episodes(SMALL, "test")
    np.testing.assert_array_equal(a.states, b.states)
    some = generate_episodes(SMALL, "test", episodes=[3, 7])
    np.testing.assert_array_equal(some.states, a.states[[3, 7]])
    other = generate_episodes(SMALL, "validation", episodes=[3, 7])
    assert not np.allclose(other.states[:, 0], some.states[:, 0])
    assert len({split_seed(0, s) for s in ("train", "validation", "test")}) == 3
    assert split_seed(1, "test") != split_seed(0, "test")
    with pytest.raises(ValueError, match="split: expected one of"):
        split_seed(0, "dev")


def test_generator_config_validation():
    with pytest.raises(ValueError, match="episodes: expected a positive count"):
        GeneratorConfig(episodes={"train": 1})
    with pytest.raises(ValueError, match="window_starts: expected in"):
        GeneratorConfig(window_starts=(5,))


def test_behaviour_draws_follow_the_stated_probabilities():
    u = np.zeros((10000, drivers.NUM_UNIFORMS))
    u[:, 0] = (np.arange(10000) + 0.5) / 10000
    kinds = drivers.draw_drivers(u).behaviour
    freq = np.bincount(kinds, minlength=5) / kinds.size
    np.testing.assert_allclose(freq, drivers.BEHAVIOUR_PROBABILITIES, atol=1e-3)
    with pytest.raises(ValueError, match="behaviour: expected one of"):
        drivers.draw_drivers(u[:2], "reverse")


def _wrap(a):
    return np.angle(np.exp(1j * a))


@pytest.mark.parametrize("behaviour", drivers.BEHAVIOURS)
def test_each_behaviour_does_what_its_label_says(behaviour):
    ep = generate_episodes(SMALL, "test", behaviour=behaviour)
    end = ep.states[:, -1, 4:8]
    speed_min = ep.states[:, :, 6].min(axis=1)
    if behaviour == "straight":
        assert np.all(end[:, 1] < -20) and np.allclose(end[:, 0], -1.875, atol=0.5)
        assert np.all(np.abs(_wrap(end[:, 3] + math.pi / 2)) < 0.1)
    elif behaviour == "left":
        assert np.all(end[:, 0] > ix.HALF_WIDTH + ix.KERB_RADIUS)
        assert np.allclose(end[:, 1], -1.875, atol=0.5) and np.all(np.abs(end[:, 3]) < 0.1)
    elif behaviour == "right":
        assert np.all(end[:, 0] < -(ix.HALF_WIDTH + ix.KERB_RADIUS))
        assert np.allclose(end[:, 1], 1.875, atol=0.5)
        assert np.all(np.abs(_wrap(end[:, 3] - math.pi)) < 0.1)
    elif behaviour == "stop":
        assert np.all(end[:, 2] < 0.3)
        line = 100.0 - ix.STOP_LINE_S  # the rear axle's y at the stop line
        assert np.all((end[:, 1] > line) & (end[:, 1] < line + 4.0))
    else:  # yield: always a stop at the line, then the left turn (or still waiting)
        assert np.all(speed_min < 0.5)
        turned = end[:, 0] > 0.0
        waiting = end[:, 1] > 100.0 - ix.STOP_LINE_S
        assert np.all(turned | waiting) and turned.mean() > 0.5
    # the generator's drivers never collide nor leave the road
    terms = ix.IntersectionMargins().failure_terms(ep.states)
    assert terms["collision"].min() > 0 and terms["road"].min() > 0
    opp_road = ix.road_distance(ix._discs(ep.states[..., 4:8])).min(-1) - ix.DISC_RADIUS
    assert opp_road.min() > 0


def test_waiting_egos_stand_their_drawn_time_and_change_no_other_episode():
    """ego_wait: the drawn fraction of egos stop before the conflict zone, stand for at least
    their drawn time (most of them no longer than the steps of decelerating below 0.3 m/s; the
    others until the opponent has passed) and then drive through, and nobody collides;
    every other episode, and the whole data with ego_wait = 0 (the bundled predictor's), is
    exactly what it was."""
    from learned_values.predictor.generator import (
        EGO_WAIT_LINE,
        EGO_WAIT_TIME,
        _ego_waits,
    )

    cfg = GeneratorConfig(episodes={"train": 10, "validation": 10, "test": 200}, ego_wait=0.3)
    base = generate_episodes(dataclasses.replace(cfg, ego_wait=0.0), "test")
    ep = generate_episodes(cfg, "test")
    line, steps = _ego_waits(split_seed(cfg.seed, "test"), np.arange(200), cfg.ego_wait)
    drawn = steps > 0
    assert 40 <= drawn.sum() <= 80  # 30 % of 200
    np.testing.assert_array_equal(ep.states[~drawn], base.states[~drawn])
    # an ego that starts within its braking distance of the line (or past it) does not wait
    waits = drawn & (ep.states[:, 0, 1] + drivers.EGO_FRONT < line - 12.0)
    assert waits.sum() >= 0.5 * drawn.sum()
    np.testing.assert_array_equal(generate_episodes(SMALL, "test").states,
                                  generate_episodes(dataclasses.replace(SMALL, ego_wait=0.0),
                                                    "test").states)
    v, front = ep.states[waits, :, 2], ep.states[waits, :, 1] + drivers.EGO_FRONT
    stood = (v < 0.3).sum(axis=1)
    # longer where the opponent is on its way through the intersection when the wait ends
    assert np.all(stood >= steps[waits]) and np.median(stood - steps[waits]) <= 3
    at_rest = np.argmax(v < 0.3, axis=1)  # where it first stands
    stop_front = front[np.arange(waits.sum()), at_rest]
    assert np.all(stop_front <= line[waits] + 0.1) and np.all(stop_front > line[waits] - 4.0)
    assert np.all(line >= EGO_WAIT_LINE[0]) and np.all(line <= EGO_WAIT_LINE[1])
    assert np.all(steps[waits] * 0.1 >= EGO_WAIT_TIME[0] - 1e-9)
    assert np.all(ep.states[waits, -1, 1] > 6.0)  # then it drives through the intersection
    terms = ix.IntersectionMargins().failure_terms(ep.states)
    assert terms["collision"].min() > 0 and terms["road"].min() > 0
    with pytest.raises(ValueError, match="ego_wait: expected a fraction"):
        GeneratorConfig(ego_wait=1.5)


def test_with_waiting_egos_only_a_stop_driver_keeps_standing_beside_a_standing_ego():
    """What the waiting egos are for: the generator's yield and left drivers go once the ego is
    clear, and a standing ego is, so none of them stands together with a standing ego for a
    whole 1.1 s history, while most stop drivers do. (This is the property a predictor needs
    to tell a stop driver from a yielding one.)"""
    cfg = GeneratorConfig(episodes={"train": 10, "validation": 10, "test": 400}, ego_wait=1.0)

    def longest_joint_stand(behaviour):
        ep = generate_episodes(cfg, "test", behaviour=behaviour, episodes=np.arange(60))
        both = (ep.states[:, :, 2] < 0.3) & (ep.states[:, :, 6] < 0.3)
        run = np.zeros(both.shape[0], int)
        best = np.zeros(both.shape[0], int)
        for t in range(both.shape[1]):
            run = np.where(both[:, t], run + 1, 0)
            best = np.maximum(best, run)
        return best

    assert longest_joint_stand("yield").max() < ix.HISTORY_STEPS
    assert longest_joint_stand("left").max() < ix.HISTORY_STEPS
    assert np.mean(longest_joint_stand("stop") >= ix.HISTORY_STEPS) > 0.5


def test_windows_cut_history_and_future():
    ep = generate_episodes(SMALL, "test", episodes=[0, 1])
    w = cut_windows(ep, SMALL)
    per = len(SMALL.window_starts)
    assert w.frames.shape == (2 * per, 11, 8) and w.future.shape == (2 * per, 80, 2)
    for e, row in ((0, 1), (1, per + 1)):  # episode 1's windows start one step later
        t0 = SMALL.window_starts[1] + e
        assert w.episode[row] == e and w.start[row] == t0
        np.testing.assert_array_equal(w.frames[row], ep.states[e, t0 - 10:t0 + 1])
        np.testing.assert_array_equal(w.future[row], ep.states[e, t0 + 1:t0 + 81, 4:6])


def test_windows_cover_every_step_a_trial_reaches():
    """Staggered starts: every step from 10 (the scenario's step 0) to 159 (its last, 15 s
    later) starts a window of one episode in ``stagger``; the episodes are long enough for the
    80-step future of the last."""
    cfg = GeneratorConfig()
    ep = generate_episodes(cfg, "test", episodes=np.arange(cfg.stagger))
    w = cut_windows(ep, cfg)
    assert set(w.start.tolist()) == set(range(10, 160))
    assert np.bincount(w.start)[10:].min() == 1
    assert cfg.steps >= w.start.max() + cfg.horizon
    with pytest.raises(ValueError, match="stagger: expected >= 1"):
        GeneratorConfig(stagger=0)
    with pytest.raises(ValueError, match="window_starts: expected in"):
        GeneratorConfig(window_starts=(150,))


def test_configs_written_before_staggering_keep_their_windows():
    from learned_values.predictor.training import config_from_dict

    old = {"generator": {"seed": 0, "episodes": {"train": 16000, "validation": 400,
                                                 "test": 1000},
                         "steps": 150, "window_starts": [10, 25, 40, 55, 70], "horizon": 80}}
    cfg = config_from_dict(old).generator
    assert cfg.stagger == 1 and cfg.steps == 150


# --- network, loss, NMS ----------------------------------------------------------------------

TINY = ModelConfig(hidden=(32, 32), raw_modes=8, num_modes=4)


def test_network_shapes_and_numpy_twin():
    torch.manual_seed(0)
    net = PredictorNet(TINY).eval()
    frames = generate_episodes(SMALL, "test", episodes=[0]).states[:, :11]
    x = features(np.repeat(frames, 3, axis=0))
    assert x.shape == (3, 110)
    with torch.no_grad():
        offsets, log_std, logits = net(torch.from_numpy(x))
    assert offsets.shape == (3, 8, 16, 2) and log_std.shape == (3, 8, 16, 2)
    assert logits.shape == (3, 8)
    twin = NumpyPredictorNet(net)(x)
    for got, want in zip(twin, (offsets, log_std, logits), strict=True):
        np.testing.assert_allclose(got, want.numpy(), rtol=1e-5, atol=1e-5)


def test_interpolation_matrix_passes_through_the_knots():
    w = interpolation_matrix(ModelConfig())
    assert w.shape == (80, 17)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    for j in range(1, 17):
        np.testing.assert_array_equal(w[5 * j - 1], np.eye(17)[j])
    np.testing.assert_allclose(w[2], [0.4, 0.6] + [0.0] * 15)  # 0.3 s: 2/5 of knot 0


def test_wta_loss_picks_the_closest_mode():
    offsets = torch.zeros(1, 3, 16, 2)
    offsets[0, 1] = 5.0
    target = torch.full((1, 16, 2), 5.0)
    logits = torch.zeros(1, 3, requires_grad=True)
    loss, err = wta_loss(offsets, torch.zeros(1, 3, 16, 2), logits, target)
    assert float(err) == 0.0
    loss.backward()
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # the winner's logit goes up


def _nms_reference(paths, logits, k, distance):
    """One sample, plain loops: the documented greedy NMS."""
    prob = np.exp(logits - logits.max())
    prob /= prob.sum()
    alive = list(np.argsort(-prob, kind="stable"))
    idx, wts = [], []
    while len(idx) < k and alive:
        best = alive[0]
        group = [m for m in alive if np.linalg.norm(paths[m, -1] - paths[best, -1]) <= distance]
        idx.append(best)
        wts.append(sum(prob[m] for m in group))
        alive = [m for m in alive if m not in group]
    rest = [m for m in np.argsort(-prob, kind="stable") if m not in idx]
    while len(idx) < k:
        idx.append(rest.pop(0))
        wts.append(0.0)
    wts = np.array(wts)
    return np.array(idx), wts / wts.sum()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.floats(0.0, 8.0))
def test_select_modes_matches_the_greedy_reference(seed, k, distance):
    rng = np.random.default_rng(seed)
    m = 8
    paths = rng.normal(0, 4, (3, m, 5, 2))
    paths[:, 1] = paths[:, 0] + 0.01  # a near-duplicate
    logits = rng.normal(0, 2, (3, m))
    kept, weights, index = select_modes(paths, logits, k, distance)
    assert kept.shape == (3, k, 5, 2)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    assert np.all(weights >= 0)
    for n in range(3):
        ref_idx, ref_w = _nms_reference(paths[n], logits[n], k, distance)
        np.testing.assert_array_equal(index[n], ref_idx)
        np.testing.assert_allclose(weights[n], ref_w, atol=1e-12)
        assert len(set(index[n])) == k
        np.testing.assert_array_equal(kept[n], paths[n, index[n]])


def test_select_modes_merges_duplicates_and_fills_with_zero_weight():
    paths = np.zeros((1, 4, 3, 2))
    logits = np.log(np.array([[0.1, 0.4, 0.3, 0.2]]))
    kept, w, idx = select_modes(paths, logits, 3, 1.0)
    assert idx[0, 0] == 1
    np.testing.assert_allclose(w[0], [1.0, 0.0, 0.0])


# --- checkpoints -----------------------------------------------------------------------------

@pytest.fixture()
def tiny_checkpoint(tmp_path):
    torch.manual_seed(1)
    net = PredictorNet(TINY).eval()
    path = ckpt.save_checkpoint(tmp_path / "p.safetensors", net,
                                {"model": TINY.to_dict(), "generator": SMALL.to_dict(),
                                 "seed": 0, "metrics": {}})
    return net, path


def test_checkpoint_round_trip(tiny_checkpoint):
    net, path = tiny_checkpoint
    loaded, meta = ckpt.load_checkpoint(path)
    assert meta["scenario"] == "intersection-neural" and meta["num_modes"] == 4
    assert meta["history"] == 11 and meta["horizon"] == 80 and "torch" in meta["versions"]
    x = torch.from_numpy(features(np.zeros((2, 11, 8))))
    with torch.no_grad():
        for a, b in zip(net(x), loaded(x), strict=True):
            torch.testing.assert_close(a, b)


def _rewrite(path, **changes):
    from safetensors.torch import load_file, save_file

    meta = ckpt.read_metadata(path)
    meta.update(changes)
    save_file(load_file(str(path)), str(path),
              metadata={"format": ckpt.FORMAT, "metadata": json.dumps(meta)})


@pytest.mark.parametrize("field, value, match", [
    ("scenario", "crossing-5d", "'scenario' does not match: expected 'intersection-neural'"),
    ("state_names", ["x"] * 8, "'state_names' does not match"),
    ("history", 5, "'history' does not match"),
    ("model", {"raw_modes": 2}, "'model': expected a ModelConfig"),
])
def test_checkpoint_refuses_another_scenario_or_layout(tiny_checkpoint, field, value, match):
    _, path = tiny_checkpoint
    _rewrite(path, **{field: value})
    with pytest.raises(ValueError, match=match):
        ckpt.load_checkpoint(path)


def test_checkpoint_refuses_a_corrupt_or_foreign_file(tiny_checkpoint, tmp_path):
    _, path = tiny_checkpoint
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cannot be read.*truncated or corrupt"):
        ckpt.load_checkpoint(path)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="cannot be read"):
        ckpt.load_checkpoint(junk)
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(1)}, str(other), metadata={"format": "something-else"})
    with pytest.raises(ValueError, match="expected format 'deception-shield/predictor-v1'"):
        ckpt.load_checkpoint(other)
    with pytest.raises(FileNotFoundError,
                       match="expected a 'deception-shield/predictor-v1' checkpoint"):
        ckpt.load_checkpoint(tmp_path / "missing.safetensors")


# --- training (tiny) -------------------------------------------------------------------------

def test_training_resumes_to_the_same_weights_and_the_command_runs(tmp_path):
    from learned_values.predictor.training import TrainConfig, config_from_dict, train

    data = GeneratorConfig(episodes={"train": 12, "validation": 4, "test": 4})
    cfg = TrainConfig(model=TINY, generator=data, epochs=3, validate_every=2, batch_size=16)
    full = train(cfg, tmp_path / "full")
    assert full["finished"] and set(full["metrics"]["test"]) == {
        "predictor", "constant_velocity", "constant_turn_rate"}
    part = train(cfg, tmp_path / "part", stop_after_epochs=2)
    assert not part["finished"]
    train(cfg, tmp_path / "part")
    a = ckpt.load_checkpoint(tmp_path / "full" / "predictor.safetensors")[0].state_dict()
    b = ckpt.load_checkpoint(tmp_path / "part" / "predictor.safetensors")[0].state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="expected the same config to resume"):
        train(TrainConfig(model=TINY, generator=data, epochs=4), tmp_path / "full")
    with pytest.raises(ValueError, match="unknown"):
        config_from_dict({"epochz": 3})

    from dgshield.cli import main

    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps({**cfg.to_dict(), "epochs": 1}))
    assert main(["train-predictor", "--config", str(cfg_file), "--seed", "3", "--out",
                 str(tmp_path / "cli")]) == 0
    meta = ckpt.read_metadata(tmp_path / "cli" / "predictor.safetensors")
    assert meta["seed"] == 3 and meta["generator"]["seed"] == 3


# --- the bundled predictor as learning dynamics ----------------------------------------------

@pytest.fixture(scope="module")
def updater():
    from learned_values.predictor import load_updater
    from learned_values.predictor.updater import bundled_path

    if not bundled_path().exists():
        pytest.skip("no bundled predictor (dgshield train-predictor --bundle)")
    return load_updater()


def test_bundled_predictor_plugs_into_the_scenario(updater):
    sc = games.scenario("intersection-neural", updater=updater)
    assert sc.updater is updater
    z = sc.sample_initial(0, range(6))
    sc.hypotheses.validate_belief(z.belief, tol=1e-9)
    w = ix.mode_layout(updater.layout.num_modes).unpack(z.belief)[0]
    assert np.all(w.max(axis=1) >= 0.05)  # at least one mode is plausible


def _beliefs_along(updater, ep, t):
    """b_t of every episode at step t (history x_{t-10} .. x_{t-1}, one update from t-1)."""
    lay = updater.layout
    prior = lay.pack(np.full((ep.states.shape[0], lay.num_modes), 1.0 / lay.num_modes),
                     np.zeros((ep.states.shape[0], lay.num_modes, 2)), ep.states[:, t - 11:t - 1])
    return updater.update(prior, ep.states[:, t - 1], ep.opponent_actions[:, t - 1])


def test_the_bound_contains_the_generators_nominal_action_over_the_whole_episode(updater):
    """Every step a scenario trial reaches (generator steps 11 to 160: docs/intersection.md),
    on episodes of another generator seed than the training data's."""
    ep = generate_episodes(GeneratorConfig(seed=12345), "test", episodes=range(60))
    sc = games.scenario("intersection-neural", updater=updater)
    inside = {}
    for t in range(11, 161, 3):
        b = _beliefs_along(updater, ep, t)
        bound = sc.hypotheses.inferred_bound(ep.states[:, t], b)
        inside[t] = bound.contains(ep.opponent_nominal[:, t])
    for lo, hi in ((11, 71), (71, 150), (150, 161)):
        rate = np.mean([inside[t] for t in inside if lo <= t < hi])
        assert rate >= 0.9, (lo, hi, rate)


def test_simulate_with_the_neural_updater_and_the_generators_drivers(updater):
    from games.simulate import Outcome, simulate

    sc = games.scenario("intersection-neural", updater=updater)
    res = simulate(sc, drivers.DriverEgo("straight"), drivers.DriverOpponent(), seed=0,
                   trials=range(16))
    assert np.all(np.isfinite(res.belief))
    assert np.sum(res.outcome == Outcome.FAILED) == 0
    assert np.mean(res.outcome == Outcome.COMPLETED) >= 0.8

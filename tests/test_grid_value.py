"""The grid value object, its I/O and the Table 1 policies, on a tiny crossing-5d game solved
here (no bundled data needed): node values, Bellman consistency with the solver, one-step game
values against a loop over the scenario's own joint dynamics, metadata checks, selection rules.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import games
from games.joint import JointState
from learned_values.grid.crossing import ALL_VARIANTS, VARIANTS, CrossingGridConfig, build_game
from learned_values.grid.game import SolverSettings, solve
from learned_values.grid.io import load_values, save_values
from learned_values.grid.policies import GridAdversary, GridEgoPolicy, ValueSet
from learned_values.grid.value import GridValue

SIGMA = math.sqrt(8.0 / math.log(4.0))
CONFIG = CrossingGridConfig(opponent_y=(1.6, 4.4), ego_y=(0.9, 5.1), speed_nodes=3,
                            ego_x_nodes=(84.0, 88.0, 90.0, 92.0, 96.0, 102.0))
SETTINGS = SolverSettings(tolerance=1e-4, max_iterations=600, dtype="float64")


@pytest.fixture(scope="module")
def tiny():
    """crossing-5d with a five-node belief axis and a narrow road (ego centre in [0.9, 5.0])."""
    sc = games.scenario("crossing-5d", sigma=SIGMA, belief_floor=1.0 / 17.0)
    return dataclasses.replace(sc, margins=dataclasses.replace(sc.margins, road_upper_y=5.0))


@pytest.fixture(scope="module")
def values(tiny):
    out = {}
    for variant in ALL_VARIANTS:
        game, info = build_game(tiny, variant, CONFIG)
        sol = solve(game, SETTINGS)
        out[variant] = GridValue(scenario=tiny, variant=variant, grid=game.grid,
                                 values=sol.values, config=CONFIG, info=info,
                                 report=sol.report.as_dict())
    return out


def node_states(value: GridValue, index):
    """Joint states at grid nodes ``index (k, 5)``."""
    axes = value.grid.axes
    s = axes[0][index[:, 0]]
    b = 1.0 / (1.0 + np.exp(-s))
    physical = np.stack([axes[4][index[:, 4]], axes[2][index[:, 2]], axes[3][index[:, 3]],
                         axes[1][index[:, 1]]], axis=-1)
    return JointState(physical, np.stack([b, 1.0 - b], axis=-1))


def random_nodes(value, k, rng, interior=False):
    shape = value.grid.shape
    lo = np.zeros(5, int)
    hi = np.array(shape)
    if interior:  # next states stay off every edge: y_h +-0.8 m, p_y +-0.2 m, p_x < last - 2 m
        lo[1:3] = (4, 1)
        hi[1:3] = (shape[1] - 4, shape[2] - 1)
        hi[4] = int(np.searchsorted(value.grid.axes[4], value.grid.axes[4][-1] - 2.5))
    return rng.integers(lo, hi, size=(k, 5))


def test_value_at_nodes_is_the_stored_value(values):
    rng = np.random.default_rng(0)
    for v in values.values():
        idx = random_nodes(v, 200, rng)
        got = v.value(node_states(v, idx))
        np.testing.assert_allclose(got, v.values[tuple(idx.T)], rtol=0, atol=1e-9)


def test_bellman_consistency_with_the_solver(values):
    """V(node) = min(g, max(l, max_u q(node, u))) with q from the object's own one-step game
    (the scenario's dynamics and updater, the clip at the exact next failure margin), to the
    solver's last residual."""
    rng = np.random.default_rng(1)
    for v in values.values():
        idx = random_nodes(v, 150, rng, interior=True)
        z = node_states(v, idx)
        q = v.q_values_all(z).max(axis=-1)
        g = v.scenario.margins.failure(z.physical)
        lt = v.scenario.margins.target(z.physical)
        ours, solver = np.minimum(g, np.maximum(lt, q)), v.values[tuple(idx.T)]
        np.testing.assert_allclose(ours, solver, rtol=0, atol=1.01e-4)  # residual < 1e-4


def loop_q(v: GridValue, z: JointState, u_e, mask):
    """One-step game value by a Python loop over opponent speeds with games' step."""
    out = []
    for i in range(z.physical.shape[0]):
        best = math.inf
        for j, u in enumerate(v.opponent_speeds):
            if not mask[i, j]:
                continue
            nxt, _ = v.scenario.game.step(z[i:i + 1], u_e[i:i + 1], np.array([[u]]),
                                          project=False)
            val = float(v.value(nxt)[0])
            if not math.isnan(val):
                best = min(best, val)
        out.append(best)
    return np.array(out)


def off_grid_states(rng, n, tiny):
    physical = np.column_stack([rng.uniform(85, 95, n), rng.uniform(1.5, 4.5, n),
                                rng.uniform(0, 20, n), rng.uniform(2.0, 4.0, n)])
    b = rng.uniform(1 / 17, 16 / 17, n)
    return JointState(physical, np.column_stack([b, 1 - b]))


def test_q_value_and_controls_against_a_loop(values, tiny):
    rng = np.random.default_rng(2)
    z = off_grid_states(rng, 12, tiny)
    for name in ("deception-game", "segway"):
        v = values[name]
        u_e = v.ego_controls[rng.integers(0, len(v.ego_controls), 12)]
        mask = v.opponent_mask(z)
        np.testing.assert_allclose(v.q_value(z, u_e), loop_q(v, z, u_e, mask), atol=1e-12)
        # ego control: argmax of the loop over the lattice; opponent: argmin
        q_all = np.stack([loop_q(v, z, np.tile(c, (12, 1)), mask) for c in v.ego_controls], 1)
        best = v.ego_control(z)
        np.testing.assert_allclose(v.q_value(z, best), q_all.max(axis=1), atol=1e-12)
        u_o = v.opponent_control(z, best)
        nxt, _ = tiny.game.step(z, best, u_o, project=False)
        np.testing.assert_allclose(v.value(nxt), v.q_value(z, best), atol=1e-12)
        assert np.all(mask[np.arange(12), np.searchsorted(v.opponent_speeds, u_o[:, 0])])


def test_deception_game_mask_is_the_inferred_bound(values):
    v = values["deception-game"]
    z = JointState(np.tile([88.0, 3.0, 10.0, 3.0], (3, 1)),
                   np.array([[0.1, 0.9], [0.5, 0.5], [0.9, 0.1]]))
    speeds = v.opponent_speeds
    mask = v.opponent_mask(z)
    assert mask[0].tolist() == [bool(-8 <= u <= 0) for u in speeds]  # segway only
    assert mask[1].all()
    assert mask[2].tolist() == [bool(-2 <= u <= 2) for u in speeds]  # pedestrian only
    assert values["robust"].opponent_mask(z).all()


def test_value_edges(values, tiny):
    v = values["deception-game"]
    b = np.array([[0.5, 0.5]])
    assert np.isnan(v.value(JointState(np.array([[88.0, 3.0, 10.0, 12.0]]), b)))[0]  # y_h off
    off_road = v.value(JointState(np.array([[88.0, 0.5, 10.0, 3.0]]), b))[0]
    assert off_road == pytest.approx(tiny.margins.failure(np.array([88.0, 0.5, 10.0, 3.0])))
    done = np.array([[103.0, 3.0, 10.0, 3.0]])
    # beyond the last node: min(g, l) with p_x at 102 (l = 2), then min(g, max(l, .)) at 103
    # with l = 3: the road margin 2.0 (g = min(3 - 0.9, 5 - 3); the human is 13 m away)
    assert v.value(JointState(done, b))[0] == pytest.approx(2.0)


def test_save_load_round_trip_and_checks(values, tiny, tmp_path):
    path = save_values(tmp_path / "tiny.npz", values, settings=SETTINGS.as_dict(),
                       scenario_options={"sigma": SIGMA, "belief_floor": 1.0 / 17.0})
    back = load_values(path, tiny)
    for name, v in values.items():
        np.testing.assert_array_equal(back[name].values, v.values.astype(np.float32))
        assert back[name].grid.same_as(v.grid) and back[name].report == v.report
    with pytest.raises(ValueError, match="different model parameters"):
        load_values(path, games.scenario("crossing-5d"))
    with pytest.raises(ValueError, match="expected a file"):
        load_values(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="variant"):
        load_values(path, tiny, variants=("optimistic",))


def test_selection_rules(values):
    vs = ValueSet(values)
    b = np.array([0.1, 0.45, 0.5, 0.7, 0.85])
    z = JointState(np.tile([88.0, 3.0, 10.0, 3.0], (5, 1)), np.column_stack([b, 1 - b]))
    # order: pedestrian 0, segway 1, robust 2, deception-game 3
    assert vs.selection("map", z).tolist() == [1, 1, 0, 0, 0]
    assert vs.selection("contingency", z).tolist() == [1, 2, 2, 2, 0]
    assert vs.selection("robust", z).tolist() == [2] * 5
    assert vs.selection("deception-game", z).tolist() == [3] * 5


class Constant:
    def __init__(self, u):
        self.u = np.asarray(u, float)

    def reset(self, *a):
        pass

    def act(self, z, step):
        return np.tile(self.u, (z.physical.shape[0], 1))


def test_least_restrictive_switch(values, tiny):
    vs = ValueSet(values)
    rng = np.random.default_rng(3)
    z = off_grid_states(rng, 20, tiny)
    nominal = Constant([4.0, 0.0])
    never = GridEgoPolicy(vs, "deception-game", nominal=nominal, margin=-1e9, outside="argmax")
    always = GridEgoPolicy(vs, "deception-game", nominal=nominal, margin=1e9, outside="argmax")
    d = never.act(z, 0)
    assert not d.intervened.any() and np.all(d.control == [4.0, 0.0])
    d = always.act(z, 0)
    assert d.intervened.all()
    np.testing.assert_array_equal(d.control, values["deception-game"].ego_control(z))
    mid = GridEgoPolicy(vs, "deception-game", nominal=nominal, margin=0.0, outside="argmax")
    d = mid.act(z, 0)
    q = values["deception-game"].q_value(z, nominal.act(z, 0))
    np.testing.assert_array_equal(d.intervened, ~(q >= 0.0))


def test_outside_its_reach_avoid_set_a_policy_follows_its_avoid_value(values, tiny):
    """outside='avoid': where the policy's own reach-avoid value is < 0 and its avoid value is
    >= 0, the switch runs on the avoid value (here: MAP, whose avoid value is that of the type
    it believes); elsewhere it is the reach-avoid switch; outside='argmax' never changes."""
    vs = ValueSet(values)
    rng = np.random.default_rng(5)
    z = off_grid_states(rng, 30, tiny)
    slow = off_grid_states(rng, 30, tiny)  # slow, before the line: can stop, may not pass
    slow.physical[:, 0] = rng.uniform(84.0, 86.0, 30)
    slow.physical[:, 2] = rng.uniform(0.0, 3.0, 30)
    z = JointState(np.concatenate([z.physical, slow.physical]),
                   np.concatenate([z.belief, slow.belief]))
    nominal = Constant([4.0, 0.0])
    ra = vs.value("map", z)
    av = vs.value("map", z, avoid=True)
    use_avoid = (ra < 0) & (av >= 0)
    assert use_avoid.any() and (~use_avoid).any()  # both rules are exercised
    for am in (-1e9, 1e9, 0.05):
        pol = GridEgoPolicy(vs, "map", nominal=nominal, margin=0.1, avoid_margin=am)
        d = pol.act(z, 0)
        u_nom = nominal.act(z, 0)
        q_ra = vs.q_value("map", z, u_nom)
        q_av = vs.q_value("map", z, u_nom, avoid=True)
        want_switch = np.where(use_avoid, ~(q_av >= am), ~(q_ra >= 0.1))
        np.testing.assert_array_equal(d.intervened, want_switch)
        fallback = np.where(use_avoid[:, None], vs.ego_control("map", z, avoid=True),
                            vs.ego_control("map", z))
        np.testing.assert_array_equal(d.control, np.where(want_switch[:, None], fallback, u_nom))
    old = GridEgoPolicy(vs, "map", nominal=nominal, margin=0.1, outside="argmax").act(z, 0)
    np.testing.assert_array_equal(old.intervened, ~(vs.q_value("map", z, nominal.act(z, 0))
                                                    >= 0.1))
    opt = GridEgoPolicy(vs, "map", "value-optimal").act(z, 0)
    np.testing.assert_array_equal(opt, np.where(use_avoid[:, None],
                                                vs.ego_control("map", z, avoid=True),
                                                vs.ego_control("map", z)))


def _mixed_states(rng, tiny):
    """States on both sides of the reach-avoid boundary (see the test above)."""
    z = off_grid_states(rng, 30, tiny)
    slow = off_grid_states(rng, 30, tiny)
    slow.physical[:, 0] = rng.uniform(84.0, 86.0, 30)
    slow.physical[:, 2] = rng.uniform(0.0, 3.0, 30)
    return JointState(np.concatenate([z.physical, slow.physical]),
                      np.concatenate([z.belief, slow.belief]))


@pytest.mark.parametrize("baseline", ["map", "deception-game"])
def test_grid_value_source_reads_the_avoid_value_outside_the_set(values, tiny, baseline):
    """The shield's value source applies the policies' outside rule: where the reach-avoid value
    is < 0 and the avoid value >= 0 it reports the avoid value minus the offset, falls back to
    the avoid argmax and imagines the avoid value's minimiser; elsewhere the reach-avoid ones."""
    from dgshield.plugins.grid_sources import GridValueSource

    vs = ValueSet(values)
    z = _mixed_states(np.random.default_rng(7), tiny)
    out = vs.outside(baseline, z)
    assert out.any() and (~out).any()
    src = GridValueSource(vs, baseline, avoid_offset=0.9)
    u = np.tile([0.0, 0.0], (z.physical.shape[0], 1))
    want_v = np.where(out, vs.value(baseline, z, avoid=True) - 0.9, vs.value(baseline, z))
    np.testing.assert_allclose(src.value(z), want_v)
    want_q = np.where(out, vs.q_value(baseline, z, u, avoid=True) - 0.9,
                      vs.q_value(baseline, z, u))
    np.testing.assert_allclose(src.q_value(z, u), want_q)
    want_u = np.where(out[:, None], vs.ego_control(baseline, z, avoid=True),
                      vs.ego_control(baseline, z))
    np.testing.assert_array_equal(src.control(z), want_u)
    assert src.action(z, u).shape == (z.physical.shape[0], 1)
    plain = GridValueSource(vs, baseline, outside="argmax")
    np.testing.assert_allclose(plain.value(z), vs.value(baseline, z))
    with pytest.raises(ValueError, match="outside"):
        GridValueSource(vs, baseline, outside="stop")
    with pytest.raises(ValueError, match="avoid-only"):
        GridValueSource(ValueSet({k: values[k] for k in VARIANTS}), baseline)


def test_avoid_values_read_without_the_target(values, tiny):
    """An avoid value never exceeds g and ignores l: past the completion line it is the failure
    margin, where the reach-avoid value is min(g, l)... >= l."""
    rng = np.random.default_rng(6)
    z = off_grid_states(rng, 50, tiny)
    g = tiny.margins.failure(z.physical)
    for name in ("robust-avoid", "deception-game-avoid"):
        v = values[name].value(z)
        assert values[name].objective == "avoid"
        assert np.all(v[np.isfinite(v)] <= g[np.isfinite(v)] + 1e-12)
    past = JointState(np.array([[101.0, 3.1, 10.0, 3.0]]), np.array([[0.5, 0.5]]))  # p_y node
    gp = tiny.margins.failure(past.physical)
    np.testing.assert_allclose(values["robust-avoid"].value(past), gp)
    assert values["robust"].value(past)[0] >= min(gp[0], 1.0) - 1e-12


def test_adversaries_stay_in_their_bounds(values, tiny):
    vs = ValueSet(values)
    rng = np.random.default_rng(4)
    z = off_grid_states(rng, 40, tiny)
    u_e = np.tile([0.0, 0.0], (40, 1))
    for threshold, projected in ((0.2, True), (0.05, False)):
        adv = GridAdversary(vs, "map", threshold=threshold, projected=projected)
        u = adv.act(z, u_e, 0)
        bound = tiny.hypotheses.with_thresholds([threshold]).inferred_bound(z.physical,
                                                                            z.belief)
        assert bound.contains(u).all() and adv.projected is projected


def test_policy_validation(values):
    vs = ValueSet(values)
    with pytest.raises(ValueError, match="baseline"):
        GridEgoPolicy(vs, "optimistic", "value-optimal")
    with pytest.raises(ValueError, match="nominal"):
        GridEgoPolicy(vs, "map", "least-restrictive")
    with pytest.raises(ValueError, match="form"):
        GridEgoPolicy(vs, "map", "blend")
    with pytest.raises(ValueError, match="variants"):
        ValueSet({"robust": values["robust"]})
    without_avoid = ValueSet({k: values[k] for k in VARIANTS})
    with pytest.raises(ValueError, match="avoid-only"):
        GridEgoPolicy(without_avoid, "map", "value-optimal")
    GridEgoPolicy(without_avoid, "map", "value-optimal", outside="argmax")
    with pytest.raises(ValueError, match="outside"):
        GridEgoPolicy(vs, "map", "value-optimal", outside="stop")


def test_registry_factories_refuse_scenarios_without_a_grid(crossing18d):
    from dgshield.registry import make_ego, make_opponent

    with pytest.raises(ValueError, match="crossing-5d"):
        make_ego("grid-deception-game", crossing18d)
    with pytest.raises(ValueError, match="crossing-5d"):
        make_opponent("targeted-adversary", crossing18d)


@pytest.mark.parametrize("argv, match", [
    (["solve-grid", "--scenario", "crossing-18d"], "only scenario with a grid game"),
    (["solve-grid", "--variants", "optimistic"], "variants"),
    (["solve-grid", "--resolution", "0"], "resolution"),
    (["table1", "--egos", "optimistic"], "egos"),
    (["table1", "--opponents", "random"], "opponents"),
    (["table1", "--trials", "0"], "trials"),
    (["demo", "--shield-trials", "0"], "shield-trials"),
    (["demo", "--learned-trials", "0"], "learned-trials"),
])
def test_cli_rejects_bad_arguments(argv, match, capsys):
    from dgshield.cli import main

    assert main(argv) == 2
    assert match in capsys.readouterr().err


def test_refined_config_splits_every_cell():
    from dgshield.commands.solve_grid import config_for

    base, fine = config_for(1), config_for(2)
    assert base == CrossingGridConfig()
    assert fine.speed_nodes == 2 * base.speed_nodes - 1
    x, xf = np.asarray(base.ego_x_nodes), np.asarray(fine.ego_x_nodes)
    assert xf.size == 2 * x.size - 1
    np.testing.assert_allclose(xf[::2], x)
    np.testing.assert_allclose(xf[1::2], 0.5 * (x[:-1] + x[1:]))


def test_grid_value_meets_the_shield_protocols(values, tiny):
    v = values["deception-game"]
    z = off_grid_states(np.random.default_rng(6), 5, tiny)
    u = v.control(z)
    np.testing.assert_array_equal(u, v.ego_control(z))
    np.testing.assert_array_equal(v.action(z, u), v.opponent_control(z, u))


def test_value_slice_figure(values, tiny, tmp_path):
    """The demo's value slice: a figure with the zero level set and one line per path; bad
    shapes are refused."""
    from dgshield.plots import value_slice_figure

    x0, b0 = np.array([86.0, 3.0, 8.0, 3.0]), np.array([0.5, 0.5])
    paths = {"a": np.array([[86.0, 3.0], [88.0, 3.2], [90.0, 3.4]]),
             "b": np.array([[86.0, 3.0], [87.0, 2.8]])}
    fig = value_slice_figure(values["deception-game"], x0, b0, paths)
    ax = fig.axes[0]
    assert [line.get_label() for line in ax.get_lines()][-2:] == ["a", "b"]
    fig.savefig(tmp_path / "slice.png")
    assert (tmp_path / "slice.png").stat().st_size > 0
    with pytest.raises(ValueError, match="crossing-5d state"):
        value_slice_figure(values["deception-game"], x0[:3], b0, paths)

"""games.compiled (the one-state joint step for the shield's rollouts) against the numpy model:
dynamics with bound hits, projection onto the inferred bound (thresholds, relaxation), the belief
updaters and the margins, on random states of both crossing scenarios."""

import numpy as np
import pytest

import games
from games import compiled
from games.joint import JointState

pytestmark = pytest.mark.skipif(not compiled.HAVE_NUMBA, reason="numba is not installed")


def _states(sc, n, rng):
    z = sc.sample_initial(int(rng.integers(1 << 30)), range(n))
    x, b = z.physical.copy(), z.belief.copy()
    x[:, 2] = rng.choice([0.02, 19.98, 12.0, 0.0, 20.0], n)  # speeds at and near the bounds
    if sc.name == "crossing-18d":
        x[:, 3] = rng.uniform(-3.1, 3.1, n)
        x[:, 4] = rng.choice([0.34, -0.34, 0.35, 0.0], n)  # steering at and near the bounds
        types = rng.dirichlet(np.full(2, 0.5), n)
        eps = sc.hypotheses.families[0].threshold
        types[: n // 8] = [eps, 1 - eps]  # on the threshold (plausible within 1e-9)
        types[n // 8: n // 4] = [1 - 1e-6, 1e-6]  # the segway ruled out
        goals = rng.dirichlet(np.full(9, 0.3), n)
        goals[: n // 6] = np.eye(9)[rng.integers(9, size=n // 6)] * (1 - 8e-6) + 1e-6
        b = np.concatenate([types, goals], axis=1)
    else:
        p = rng.choice([0.2, 0.8, 1 / 33, 32 / 33, 0.5], n)
        b = np.stack([p, 1 - p], axis=1)
    ego, opp = sc.dynamics.ego, sc.dynamics.opponent
    u_e = rng.uniform(ego.control_lower, ego.control_upper, (n, ego.control_dim))
    u_e[: n // 5] = ego.control_upper * rng.choice([-1.0, 1.0], (n // 5, ego.control_dim))
    u_o = rng.uniform(opp.control_lower, opp.control_upper, (n, opp.control_dim))
    return JointState(x, b), u_e, u_o


@pytest.mark.parametrize("name", ["crossing-18d", "crossing-5d"])
@pytest.mark.parametrize("project", [True, False])
def test_step_equals_the_numpy_joint_step(name, project):
    sc = games.scenario(name)
    J = compiled.joint_program(sc).arrays
    z, u_e, u_o = _states(sc, 600, np.random.default_rng(0))
    ref, applied_ref = sc.game.step_unchecked(z, u_e, u_o, project=project)
    x_out, b_out = np.empty(z.physical.shape[1]), np.empty(z.belief.shape[1])
    applied = np.empty(u_o.shape[1])
    moved = 0
    for k in range(len(u_e)):
        compiled.step(J, z.physical[k], z.belief[k], u_e[k], u_o[k], project, x_out, b_out,
                      applied)
        np.testing.assert_allclose(x_out, ref.physical[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b_out, ref.belief[k], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(applied, applied_ref[k])
        moved += not np.array_equal(applied, u_o[k])
    assert (moved > 50) == project  # the projection is exercised (and absent unprojected)


@pytest.mark.parametrize("name", ["crossing-18d", "crossing-5d"])
def test_margins_equal_the_numpy_margins(name):
    sc = games.scenario(name)
    J = compiled.joint_program(sc).arrays
    z, _, _ = _states(sc, 400, np.random.default_rng(1))
    x = z.physical
    x[:50, 1] = np.linspace(-2, 25, 50)  # off the road on both sides
    g, l = sc.margins.failure(x), sc.margins.target(x)
    for k in range(len(x)):
        assert compiled.failure(J, x[k]) == pytest.approx(g[k], abs=1e-12)
        assert compiled.target(J, x[k]) == l[k]
    assert (g < 0).any() and (g >= 0).any()


def test_the_relaxed_bound_is_used_when_no_joint_set_is_plausible():
    """A goal band that does not meet the only plausible type's set: the projection relaxes the
    goal family (InferredBound.level) exactly as the numpy bound does."""
    sc = games.scenario("crossing-18d")
    J = compiled.joint_program(sc).arrays
    x = np.array([40.0, 4.0, 12.0, 0.0, 0.0, 85.0, 22.0])  # far above a curb goal at y = 0
    b = np.concatenate([[1 - 1e-6, 1e-6], np.eye(9)[0] * (1 - 8e-6) + 1e-6])
    bound = sc.hypotheses.inferred_bound(x, b)
    u = np.array([0.7, -7.5])
    out = np.empty(2)
    level = compiled._project(J, x, b, u, out)
    assert level == int(bound.level)
    np.testing.assert_array_equal(out, bound.project(u))


def test_unsupported_components_are_named():
    import dataclasses

    sc = games.scenario("crossing-5d")

    class OtherMargins:
        pass

    with pytest.raises(NotImplementedError, match="OtherMargins"):
        compiled.joint_program(dataclasses.replace(sc, margins=OtherMargins()))

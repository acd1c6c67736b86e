"""Convergence under refinement (slow): the default crossing-5d grid against one with every
(speed, p_x) cell split in two, at probe states drawn from the scenario's start distribution and
near the crossing line.

Run on the belief-less variants (4-D, about 2 M and 8 M points: a few minutes on 2 cores); the
belief axis of the Deception Game variant is an exact lattice, so refinement concerns the same
interpolated (speed, p_x) plane. Stated tolerance: at every probe the value changes by less than
1.0, half the coarse 2 m p_x cell times the Lipschitz constant 1 of the distance margins (value
units are metres of margin), and by less than 0.05 on average. Measured (docs/grid_dp.md): max
0.48, mean 0.032 (robust) and 0.022 (pedestrian).
"""

from __future__ import annotations

import numpy as np
import pytest

import games
from dgshield.commands.solve_grid import config_for
from games.joint import JointState
from learned_values.grid.crossing import build_game
from learned_values.grid.game import SolverSettings, solve
from learned_values.grid.value import GridValue

pytestmark = pytest.mark.slow

MAX_CHANGE = 1.0
MEAN_CHANGE = 0.05


def _value(scenario, variant, resolution):
    config = config_for(resolution)
    game, info = build_game(scenario, variant, config)
    sol = solve(game, SolverSettings(tolerance=1e-4, max_iterations=400, dtype="float32"))
    return GridValue(scenario=scenario, variant=variant, grid=game.grid, values=sol.values,
                     config=config, info=info, report=sol.report.as_dict())


def _probes(scenario, n=300):
    starts = scenario.sample_initial(0, np.arange(n))
    rng = np.random.default_rng(5)
    near = np.column_stack([rng.uniform(75, 88, n), rng.uniform(1.0, 8.0, n),
                            rng.uniform(2, 18, n), rng.uniform(0.0, 14.0, n)])
    b = starts.belief
    return JointState(np.concatenate([starts.physical, near]), np.concatenate([b, b]))


@pytest.mark.parametrize("variant", ["robust", "pedestrian"])
def test_values_change_little_under_refinement(variant):
    scenario = games.scenario("crossing-5d")
    z = _probes(scenario)
    coarse = _value(scenario, variant, 1).value(z)
    fine = _value(scenario, variant, 2).value(z)
    change = np.abs(fine - coarse)
    assert np.all(np.isfinite(change))
    assert change.max() < MAX_CHANGE and change.mean() < MEAN_CHANGE, (
        f"max {change.max():.3f}, mean {change.mean():.4f}")

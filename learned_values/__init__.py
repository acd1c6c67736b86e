"""Value functions and policies, one subpackage per concept:

* ``learned_values.grid``: the exact crossing-5d grid game, its solver, values and policies
  (numpy);
* ``learned_values.isaacs``: the ISAACS trainer, its networks, checkpoints and loaded policies
  (torch, imported on first use).
"""

from .grid import (
    CrossingGridConfig,
    Grid,
    GridValue,
    LineGame,
    SolverSettings,
    SolveStatus,
    load_values,
    save_values,
    solve,
)

__all__: list[str] = [
    "load", "Grid", "CrossingGridConfig", "LineGame", "SolverSettings", "SolveStatus", "solve",
    "GridValue", "load_values", "save_values", "grid_values",
]


def grid_values(scenario=None, *, path=None, solve_if_missing: bool = False):
    """The exact crossing-5d grid values ``{variant: GridValue}`` (``deception-game``,
    ``pedestrian``, ``segway``, ``robust``) from the cache that ``dgshield solve-grid`` writes;
    ValueError when there is none (or solve it first with ``solve_if_missing=True``)."""
    import games

    from .grid.solve import load_or_solve

    scenario = games.scenario("crossing-5d") if scenario is None else scenario
    return load_or_solve(scenario, path=path, solve_if_missing=solve_if_missing)


def load(name: str, scenario=None):
    """A bundled trained game, e.g. ``load("crossing-18d/deception-game")`` (see
    ``learned_values.isaacs.policies.load``); imports torch on first use."""
    from .isaacs.policies import load as _load

    return _load(name, scenario)

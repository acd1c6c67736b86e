"""Value functions and policies: the exact grid DP and the ISAACS trainer (later issues)."""

from .grid import Grid
from .grid_crossing import CrossingGridConfig
from .grid_game import LineGame, SolverSettings, SolveStatus, solve
from .grid_value import GridValue
from .io import load_values, save_values

__all__: list[str] = [
    "load", "Grid", "CrossingGridConfig", "LineGame", "SolverSettings", "SolveStatus", "solve",
    "GridValue", "load_values", "save_values", "grid_values",
]


def grid_values(scenario=None, *, path=None, solve_if_missing: bool = False):
    """The exact crossing-5d grid values ``{variant: GridValue}`` (``deception-game``,
    ``pedestrian``, ``segway``, ``robust``) from the cache that ``dgshield solve-grid`` writes;
    ValueError when there is none (or solve it first with ``solve_if_missing=True``)."""
    import games

    from .grid_solve import load_or_solve

    scenario = games.scenario("crossing-5d") if scenario is None else scenario
    return load_or_solve(scenario, path=path, solve_if_missing=solve_if_missing)


def load(name: str, scenario=None):
    """A bundled trained game, e.g. ``load("crossing-18d/deception-game")`` (see
    ``learned_values.isaacs.policies.load``); imports torch on first use."""
    from .isaacs.policies import load as _load

    return _load(name, scenario)

"""Solve the crossing-5d grid variants and cache them (the engine of ``dgshield solve-grid``).

``solve_variants`` builds each variant's ``LineGame`` (``grid_crossing.build_game``), runs value
iteration (``grid_game.solve``) with resumable checkpoints next to the output file, and returns
``{variant: GridValue}``. ``load_or_solve`` returns the cached default solution, solving it first
when the cache has none.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from games.scenario import Scenario

from .grid_crossing import VARIANTS, CrossingGridConfig, build_game
from .grid_game import SolverSettings, solve
from .grid_value import GridValue
from .io import default_solution_path, load_values, save_values

__all__ = ["solve_variants", "load_or_solve", "DEFAULT_SETTINGS"]

DEFAULT_SETTINGS = SolverSettings(tolerance=1e-4, max_iterations=400, dtype="float32",
                                  checkpoint_every=10)


def solve_variants(scenario: Scenario, config: CrossingGridConfig | None = None,
                   settings: SolverSettings | None = None,
                   variants: tuple[str, ...] = VARIANTS, *,
                   on_iteration: Callable[[str, int, float], None] | None = None,
                   checkpoint_dir: str | Path | None = None) -> dict[str, GridValue]:
    """Solve each variant; ``on_iteration(variant, k, residual)`` reports progress."""
    config = CrossingGridConfig() if config is None else config
    settings = DEFAULT_SETTINGS if settings is None else settings
    out = {}
    for variant in variants:
        game, info = build_game(scenario, variant, config)
        ckpt = None
        if checkpoint_dir is not None:
            Path(checkpoint_dir).mkdir(parents=True, exist_ok=True)
            ckpt = Path(checkpoint_dir) / f"checkpoint-{variant}.npz"

        def report(k, r, variant=variant):
            if on_iteration is not None:
                on_iteration(variant, k, r)

        sol = solve(game, settings, on_iteration=report, checkpoint=ckpt)
        out[variant] = GridValue(scenario=scenario, variant=variant, grid=game.grid,
                                 values=sol.values, config=config, info=info,
                                 report=sol.report.as_dict())
        if ckpt is not None and ckpt.exists():
            ckpt.unlink()
    return out


def load_or_solve(scenario: Scenario, config: CrossingGridConfig | None = None, *,
                  path: str | Path | None = None, solve_if_missing: bool = True,
                  on_iteration=None) -> dict[str, GridValue]:
    """The cached solution of ``scenario`` (default: ``default_solution_path``), solved and
    saved first if missing and ``solve_if_missing``; ValueError otherwise."""
    path = default_solution_path(scenario, config) if path is None else Path(path)
    if path.exists():
        return load_values(path, scenario)
    if not solve_if_missing:
        raise ValueError(f"grid solution: expected a file at {path}, got none (run "
                         f"`dgshield solve-grid --scenario {scenario.name}`)")
    values = solve_variants(scenario, config, on_iteration=on_iteration,
                            checkpoint_dir=path.parent / (path.stem + "-checkpoints"))
    save_values(path, values, settings=DEFAULT_SETTINGS.as_dict())
    return values

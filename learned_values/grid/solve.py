"""Solve the crossing-5d grid variants and cache them (the engine of ``dgshield solve-grid``).

``solve_variants`` builds each variant's ``LineGame`` (``crossing.build_game``), runs value
iteration (``game.solve``) with resumable checkpoints next to the output file, and returns
``{variant: GridValue}``. ``load_or_solve`` returns the cached default solution; without one, the
values bundled with the package for this scenario and grid (``bundle``: conservative, within
1e-3 of the solved values) when they have every variant asked for; otherwise it solves them
first (when allowed), and solves (then adds to the file) the variants a cached file lacks.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from games.scenario import Scenario

from .crossing import ALL_VARIANTS, CrossingGridConfig, build_game
from .game import SolverSettings, solve
from .io import default_solution_path, load_values, read_metadata, save_values
from .value import GridValue

__all__ = ["solve_variants", "load_or_solve", "solution_file", "DEFAULT_SETTINGS"]

DEFAULT_SETTINGS = SolverSettings(tolerance=1e-4, max_iterations=400, dtype="float32",
                                  checkpoint_every=10)


def solve_variants(scenario: Scenario, config: CrossingGridConfig | None = None,
                   settings: SolverSettings | None = None,
                   variants: tuple[str, ...] = ALL_VARIANTS, *,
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


def solution_file(scenario: Scenario, config: CrossingGridConfig | None = None,
                  path: str | Path | None = None) -> Path | None:
    """The file ``load_or_solve`` reads for ``scenario``: ``path``, else the cache file, else the
    bundled values; None when none exists."""
    if path is not None:
        return Path(path) if Path(path).exists() else None
    cached = default_solution_path(scenario, config)
    if cached.exists():
        return cached
    from .bundle import bundled_path

    bundle = bundled_path(scenario, config)
    return bundle if bundle.exists() else None


def load_or_solve(scenario: Scenario, config: CrossingGridConfig | None = None, *,
                  path: str | Path | None = None, solve_if_missing: bool = True,
                  on_iteration=None,
                  variants: tuple[str, ...] = ALL_VARIANTS) -> dict[str, GridValue]:
    """The cached solution of ``scenario`` (default: ``default_solution_path``) with at least
    ``variants``. Variants the file lacks (or the whole file) are solved and saved into it first
    when ``solve_if_missing``; ValueError otherwise."""
    if path is None:
        path = default_solution_path(scenario, config)
        if not path.exists():
            from .bundle import bundled_path, load_bundle, read_bundle_metadata

            bundle = bundled_path(scenario, config)
            if bundle.exists() and set(variants) <= set(read_bundle_metadata(bundle)["variants"]):
                return load_bundle(bundle, scenario)
    else:
        path = Path(path)
    present: dict[str, GridValue] = {}
    if path.exists():
        stored = tuple(read_metadata(path)["variants"])
        present = load_values(path, scenario, variants=stored)
    missing = tuple(v for v in variants if v not in present)
    if not missing:
        return present
    if not solve_if_missing:
        have = f"a file at {path} without {missing}" if present else "none"
        raise ValueError(f"grid solution: expected the variants {variants} at {path}, got "
                         f"{have} (run `dgshield solve-grid --scenario {scenario.name}`)")
    if present:
        config = next(iter(present.values())).config
    solved = solve_variants(scenario, config, variants=missing, on_iteration=on_iteration,
                            checkpoint_dir=path.parent / (path.stem + "-checkpoints"))
    values = {**present, **solved}
    save_values(path, values, settings=DEFAULT_SETTINGS.as_dict())
    return values

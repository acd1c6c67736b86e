"""Saving and loading grid solutions (``.npz``) with metadata that loading checks.

A file holds one or more ``GridValue`` variants of one scenario: arrays ``values/<variant>`` and
``axes/<variant>/<k>``, and one JSON string ``metadata`` with the scenario's fingerprint (every
model parameter the value depends on: dynamics bounds, dt, margins, type boxes, likelihood
sigma and means, threshold, updater kind and floor/clamp), the grid config, the solver settings,
each variant's discretisation record and convergence report, and the versions of the library
and numpy. ``load`` rebuilds the scenario by name (with the recorded scenario options) and
refuses a file whose fingerprint differs from it, or from the scenario passed in.

Where solutions live: ``cache_dir()`` is ``$DGSHIELD_CACHE`` if set, else
``~/.cache/deception-shield``; ``default_solution_path(name)`` is the file ``dgshield solve-grid``
writes by default and the Table 1 command reads.
"""

from __future__ import annotations

import hashlib
import json
import os
from importlib import metadata as importlib_metadata
from pathlib import Path

import numpy as np

import games
from games.scenario import Scenario

from .crossing import CrossingGridConfig
from .lattice import Grid
from .value import GridValue

__all__ = ["save_values", "load_values", "scenario_fingerprint", "cache_dir",
           "default_solution_path", "FORMAT_VERSION", "solution_metadata", "check_fingerprint"]

FORMAT_VERSION = 1


def _version(package: str) -> str:
    try:
        return importlib_metadata.version(package)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def scenario_fingerprint(scenario: Scenario) -> dict:
    """Every model parameter a grid value of ``scenario`` depends on, JSON-ready."""
    dyn = scenario.dynamics
    ego, opp = dyn.ego, dyn.opponent
    updater = scenario.updater
    fams = []
    for f in scenario.hypotheses.families:
        hyps = []
        for h in f.hypotheses:
            cs = h.control_set
            hyps.append({"name": h.name, "set": type(cs).__name__,
                         "lower": list(getattr(cs, "lower", ())),
                         "upper": list(getattr(cs, "upper", ())),
                         "means": None if h.likelihood_means is None
                         else [list(m) for m in h.likelihood_means]})
        fams.append({"name": f.name, "threshold": f.threshold, "sigma": f.sigma,
                     "observed_axes": list(f.observed_axes), "hypotheses": hyps})
    margins = scenario.margins
    fields = getattr(margins, "__dataclass_fields__", {})
    return {
        "name": scenario.name,
        "dt": dyn.dt,
        "ego": {"type": type(ego).__name__, "lower": ego.control_lower.tolist(),
                "upper": ego.control_upper.tolist(),
                "speed_bounds": list(getattr(ego, "speed_bounds", ()))},
        "opponent": {"type": type(opp).__name__, "lower": opp.control_lower.tolist(),
                     "upper": opp.control_upper.tolist()},
        "families": fams,
        "updater": {"type": type(updater).__name__,
                    "floor": float(getattr(updater, "floor", float("nan")))},
        "margins": {"type": type(margins).__name__,
                    **{k: getattr(margins, k) for k in fields}},
    }


def _digest(data: dict) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def cache_dir() -> Path:
    root = os.environ.get("DGSHIELD_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "deception-shield"


def default_solution_path(scenario: Scenario, config: CrossingGridConfig | None = None) -> Path:
    """Cache file of the solution of ``scenario`` at ``config`` (default resolution)."""
    config = CrossingGridConfig() if config is None else config
    key = _digest({"scenario": scenario_fingerprint(scenario), "config": config.as_dict()})
    return cache_dir() / "grid" / f"{scenario.name}-{key}.npz"


def solution_metadata(values: dict[str, GridValue], *, settings: dict,
                      scenario_options: dict | None = None, command: str | None = None) -> dict:
    """The metadata of a file holding ``values`` (one scenario, one config; see the module
    docstring)."""
    if not values:
        raise ValueError("values: expected at least one variant, got none")
    first = next(iter(values.values()))
    fp = scenario_fingerprint(first.scenario)
    for v in values.values():
        if scenario_fingerprint(v.scenario) != fp or v.config != first.config:
            raise ValueError("values: expected one scenario and one grid config for all variants")
    return {
        "format_version": FORMAT_VERSION,
        "scenario": fp,
        "scenario_options": scenario_options or {},
        "config": first.config.as_dict(),
        "settings": settings,
        "variants": {name: {"info": v.info, "report": v.report, "axes": list(v.grid.names)}
                     for name, v in values.items()},
        "versions": {"deception-shield": _version("deception-shield"),
                     "numpy": np.__version__},
        "command": command,
    }


def check_fingerprint(meta: dict, scenario: Scenario | None, path) -> Scenario:
    """The scenario a file's metadata was solved for (rebuilt by name when ``scenario`` is None);
    ValueError when its fingerprint differs from the recorded one."""
    if scenario is None:
        scenario = games.scenario(meta["scenario"]["name"], **meta["scenario_options"])
    fp = scenario_fingerprint(scenario)
    if json.loads(json.dumps(fp)) != meta["scenario"]:
        raise ValueError(f"{path}: expected a solution of this {scenario.name} scenario, got "
                         f"one for different model parameters (re-run dgshield solve-grid)")
    return scenario


def save_values(path: str | Path, values: dict[str, GridValue], *, settings: dict,
                scenario_options: dict | None = None, command: str | None = None) -> Path:
    """Write the variants ``values`` (``{variant: GridValue}``, one scenario, one config)."""
    meta = solution_metadata(values, settings=settings, scenario_options=scenario_options,
                             command=command)
    arrays = {}
    for name, v in values.items():
        arrays[f"values/{name}"] = np.asarray(v.values, dtype=np.float32)
        for k, axis in enumerate(v.grid.axes):
            arrays[f"axes/{name}/{k}"] = axis
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(tmp, metadata=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)
    return path


def read_metadata(path: str | Path) -> dict:
    with np.load(Path(path), allow_pickle=False) as data:
        return json.loads(str(data["metadata"]))


def load_values(path: str | Path, scenario: Scenario | None = None,
                variants: tuple[str, ...] | None = None) -> dict[str, GridValue]:
    """Read a file written by ``save_values``; checks the format version and that the recorded
    scenario fingerprint equals the rebuilt (or given) scenario's. Returns ``{variant: value}``.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"grid solution: expected a file at {path}, got none (run "
                         f"`dgshield solve-grid`)")
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["metadata"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: expected format version {FORMAT_VERSION}, got "
                             f"{meta.get('format_version')}")
        scenario = check_fingerprint(meta, scenario, path)
        config = CrossingGridConfig.from_dict(meta["config"])
        wanted = tuple(meta["variants"]) if variants is None else variants
        out = {}
        for name in wanted:
            if name not in meta["variants"]:
                raise ValueError(f"{path}: expected variant {name!r}, file has "
                                 f"{sorted(meta['variants'])}")
            rec = meta["variants"][name]
            axes = tuple(data[f"axes/{name}/{k}"] for k in range(len(rec["axes"])))
            grid = Grid(axes, tuple(rec["axes"]))
            out[name] = GridValue(scenario=scenario, variant=name, grid=grid,
                                  values=np.asarray(data[f"values/{name}"]), config=config,
                                  info=rec["info"], report=rec["report"])
    return out

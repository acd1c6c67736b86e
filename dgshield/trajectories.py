"""Recorded trajectories on disk: one ``.npz`` per run of ``compare`` (no pickles).

``save_trajectories(path, scenario, results, seed=..., distribution=...)`` writes, for every
(ego, opponent) pair of ``results`` (``{(ego, opponent): SimulationResult}`` recorded with
trajectories), the arrays ``pair<k>/<field>`` for the fields in ``FIELDS`` that the result has,
and ``metadata``: a JSON text naming the format, the scenario and its time limit, the seed, the
distribution and, per pair, its key prefix, ego, opponent, trial ids and time step.
``load_trajectories(path)`` reads it back into a ``Trajectories`` (the metadata and a
``SimulationResult`` per pair with the saved fields; the others are zeros), with
``allow_pickle=False``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from games.scenario import Scenario
from games.simulate import SimulationResult

__all__ = ["FORMAT", "FIELDS", "Trajectories", "save_trajectories", "load_trajectories"]

FORMAT = "dgshield-trajectories/1"
FIELDS = ("trials", "outcome", "end_step", "intervention_steps", "physical", "belief",
          "ego_controls", "opponent_controls", "intervened", "intervention_code")


@dataclass(frozen=True)
class Trajectories:
    """``metadata`` (the JSON object) and ``results`` ``{(ego, opponent): SimulationResult}``."""

    metadata: dict
    results: dict

    @property
    def scenario_name(self) -> str:
        return self.metadata["scenario"]

    def scenario(self) -> Scenario:
        """The named scenario with the recorded time limit."""
        from games import scenario as make_scenario

        scenario = make_scenario(self.metadata["scenario"])
        limit = self.metadata.get("time_limit_s")
        return scenario if limit is None else scenario.with_time_limit(float(limit))


def save_trajectories(path, scenario: Scenario, results: dict, *, seed: int,
                      distribution: str | None = None) -> Path:
    """Write ``results`` to ``path`` (see the module docstring); returns the path."""
    arrays, pairs = {}, []
    for k, ((ego, opponent), result) in enumerate(results.items()):
        if result.physical is None or result.belief is None:
            raise ValueError(f"{ego} vs {opponent}: expected a result recorded with trajectories, "
                             f"got one without")
        prefix = f"pair{k}"
        for name in FIELDS:
            value = getattr(result, name)
            if value is not None:
                arrays[f"{prefix}/{name}"] = np.asarray(value)
        pairs.append({"key": prefix, "ego": ego, "opponent": opponent,
                      "trials": [int(t) for t in result.trials], "dt": float(result.dt)})
    metadata = {"format": FORMAT, "scenario": scenario.name,
                "time_limit_s": float(scenario.max_steps * scenario.dt), "seed": int(seed),
                "distribution": distribution, "pairs": pairs}
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as fh:
        np.savez_compressed(fh, metadata=np.array(json.dumps(metadata)), **arrays)
    return out


def load_trajectories(path) -> Trajectories:
    """Read a file written by ``save_trajectories``."""
    with np.load(Path(path), allow_pickle=False) as data:
        if "metadata" not in data.files:
            raise ValueError(f"{path}: expected a trajectories file ({FORMAT}), got an npz "
                             f"without metadata")
        metadata = json.loads(str(data["metadata"]))
        if metadata.get("format") != FORMAT:
            raise ValueError(f"{path}: expected format {FORMAT}, got {metadata.get('format')!r}")
        results = {}
        for pair in metadata["pairs"]:
            saved = {name: data[f"{pair['key']}/{name}"] for name in FIELDS
                     if f"{pair['key']}/{name}" in data.files}
            n = saved["trials"].size
            zeros = np.zeros(n)
            results[(pair["ego"], pair["opponent"])] = SimulationResult(
                completion_time_s=np.full(n, np.nan), active_steps=saved["end_step"].copy(),
                min_failure_margin=zeros, dt=float(pair["dt"]), wall_time_s=0.0, ego_time_s=0.0,
                **saved)
    return Trajectories(metadata=metadata, results=results)

"""Bundled exact values: the solved grid values stored small, and never above the solved value.

A fresh machine should not spend 10-30 minutes solving the crossing-5d values before the demo
can run, so the package carries them (``learned_values/data/grid/<scenario>-<key>.safetensors``,
``key`` the digest of the scenario's fingerprint and the grid config, as the solve cache's name).
Each variant's values ``V`` are stored as integer codes

    c = floor((V - lo) / q),        decoded  V_b = float32(lo + c q)  <=  V,   V - V_b < q + ulp

with the quantum ``q`` (``QUANTUM``, 1e-3; the values are margins of order 1 m, the shields' margins
are >= 0.05) and ``lo = min V``; a code is lowered by one wherever float32 rounding of ``lo + c q``
would land above ``V``, so the stored value never exceeds the solved one and a shield or policy
built on it is at most ``q`` more conservative. The codes are differenced along the last grid axis
(most neighbours are equal: the values saturate) and compressed with LZMA: all eight variants of
the default crossing-5d grid (130 M points) take about 5 MB.

The file is safetensors (one ``uint8`` tensor of compressed codes and the axes per variant) with
the solve cache's metadata (scenario fingerprint, grid config, solver settings, each variant's
discretisation record and convergence report, versions, the command) plus the quantum, ``lo``
and the measured error of each variant; loading checks the format and the fingerprint.
``dgshield solve-grid --bundle`` writes it from a solution; ``dgshield solve-grid`` checks a new
solution against it (``check_against``).
"""

from __future__ import annotations

import json
import lzma
from pathlib import Path

import numpy as np

from games.scenario import Scenario

from .crossing import CrossingGridConfig
from .io import check_fingerprint, default_solution_path, solution_metadata
from .lattice import Grid
from .value import GridValue

__all__ = ["QUANTUM", "BUNDLE_FORMAT", "DATA", "bundled_path", "encode", "decode",
           "write_bundle", "load_bundle", "check_against"]

QUANTUM = 1e-3
BUNDLE_FORMAT = "deception-shield/grid-bundle-v1"
DATA = Path(__file__).resolve().parents[1] / "data" / "grid"


def bundled_path(scenario: Scenario, config: CrossingGridConfig | None = None) -> Path:
    """Where the bundled values of ``scenario`` at ``config`` live (the file may not exist)."""
    return DATA / default_solution_path(scenario, config).with_suffix(".safetensors").name


def decode(codes: np.ndarray, lo: float, quantum: float) -> np.ndarray:
    """``float32(lo + codes q)``, computed in float64."""
    return (float(lo) + codes.astype(np.float64) * float(quantum)).astype(np.float32)


def encode(values: np.ndarray, quantum: float = QUANTUM) -> tuple[np.ndarray, float]:
    """``(codes int64, lo)`` with ``decode(codes, lo, quantum) <= values`` everywhere."""
    v = np.asarray(values, dtype=np.float32)
    if not np.all(np.isfinite(v)):
        raise ValueError("values: expected finite values to bundle")
    if not quantum > 0:
        raise ValueError(f"quantum: expected > 0, got {quantum}")
    lo = float(v.min())
    codes = np.floor((v.astype(np.float64) - lo) / quantum).astype(np.int64)
    for _ in range(4):  # float32 rounding of lo + c q can land one ulp above v
        above = decode(codes, lo, quantum) > v
        if not above.any():
            return codes, lo
        codes[above] -= 1
    raise RuntimeError("encode: could not make the stored values conservative")


def _pack(codes: np.ndarray) -> tuple[np.ndarray, str]:
    deltas = np.diff(codes, axis=-1, prepend=0)
    dtype = "int16" if np.abs(deltas).max() < 2**15 else "int32"
    blob = lzma.compress(deltas.astype(dtype).tobytes(), preset=6)
    return np.frombuffer(blob, dtype=np.uint8).copy(), dtype


def _unpack(blob: np.ndarray, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    deltas = np.frombuffer(lzma.decompress(blob.tobytes()), dtype=dtype).reshape(shape)
    return np.cumsum(deltas.astype(np.int64), axis=-1)


def write_bundle(path: str | Path, values: dict[str, GridValue], *, settings: dict,
                 quantum: float = QUANTUM, scenario_options: dict | None = None,
                 command: str | None = None) -> dict:
    """Write ``values`` (one scenario, one config) as a bundle; returns its metadata."""
    from safetensors.numpy import save_file

    meta = solution_metadata(values, settings=settings, scenario_options=scenario_options,
                             command=command)
    meta.update(format=BUNDLE_FORMAT, quantum=float(quantum))
    tensors = {}
    for name, v in values.items():
        solved = np.asarray(v.values, dtype=np.float32)
        codes, lo = encode(solved, quantum)
        stored = decode(codes, lo, quantum)
        blob, dtype = _pack(codes)
        tensors[f"codes/{name}"] = blob
        for k, axis in enumerate(v.grid.axes):
            tensors[f"axes/{name}/{k}"] = np.ascontiguousarray(axis, dtype=np.float64)
        meta["variants"][name].update(
            lo=lo, shape=list(solved.shape), code_dtype=dtype,
            max_error=float((solved.astype(np.float64) - stored).max()),
            max_excess=float((stored.astype(np.float64) - solved).max()))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    save_file(tensors, str(tmp), metadata={"metadata": json.dumps(meta)})
    tmp.chmod(0o644)  # a package data file: readable by every user
    tmp.replace(path)
    return meta


def read_bundle_metadata(path: str | Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as fh:
        return json.loads(fh.metadata()["metadata"])


def load_bundle(path: str | Path, scenario: Scenario | None = None,
                variants: tuple[str, ...] | None = None) -> dict[str, GridValue]:
    """The variants of a bundle as ``GridValue`` (checks the format and the scenario)."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    path = Path(path)
    if not path.exists():
        raise ValueError(f"grid bundle: expected a file at {path}, got none")
    try:
        meta = read_bundle_metadata(path)
        tensors = load_file(str(path))
    except (SafetensorError, OSError, KeyError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: expected a grid bundle, could not read it ({exc})") from exc
    if meta.get("format") != BUNDLE_FORMAT:
        raise ValueError(f"{path}: expected format {BUNDLE_FORMAT!r}, got {meta.get('format')!r}")
    scenario = check_fingerprint(meta, scenario, path)
    config = CrossingGridConfig.from_dict(meta["config"])
    out = {}
    for name in (tuple(meta["variants"]) if variants is None else variants):
        if name not in meta["variants"]:
            raise ValueError(f"{path}: expected variant {name!r}, file has "
                             f"{sorted(meta['variants'])}")
        rec = meta["variants"][name]
        codes = _unpack(tensors[f"codes/{name}"], rec["code_dtype"], tuple(rec["shape"]))
        axes = tuple(tensors[f"axes/{name}/{k}"] for k in range(len(rec["axes"])))
        out[name] = GridValue(scenario=scenario, variant=name, grid=Grid(axes, tuple(rec["axes"])),
                              values=decode(codes, rec["lo"], meta["quantum"]), config=config,
                              info=rec["info"], report=rec["report"])
    return out


def check_against(bundled: dict[str, GridValue], solved: dict[str, GridValue],
                  quantum: float = QUANTUM) -> dict:
    """Per common variant: ``max(bundled - solved)`` (must be <= 0: conservative) and
    ``max(solved - bundled)`` (below ``quantum`` plus the solver's tolerance when both come from
    the same solve). Raises ValueError when a bundled value exceeds the solved one."""
    report = {}
    for name in sorted(set(bundled) & set(solved)):
        b, s = (np.asarray(x[name].values, dtype=np.float64) for x in (bundled, solved))
        if b.shape != s.shape:
            raise ValueError(f"{name}: bundled grid {b.shape} differs from the solved {s.shape}")
        report[name] = {"max_excess": float((b - s).max()), "max_error": float((s - b).max())}
    bad = {k: r for k, r in report.items() if r["max_excess"] > 0}
    if bad:
        raise ValueError(f"bundled values exceed the solved ones: {bad}")
    return report

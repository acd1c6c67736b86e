"""The JSON metadata of a library safetensors artefact, read with the library's clear errors.

Checkpoints of the ISAACS trainer and of the trajectory predictor store one JSON object under the
header key ``metadata`` next to a ``format`` string. ``read_json_metadata`` reads it without
loading any tensor and turns every way the file can be wrong (missing, truncated, not
safetensors, another format, metadata that is not a JSON object) into a ``ValueError`` (or
``FileNotFoundError``) that says what was expected and how to regenerate the file.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["read_json_metadata", "unreadable"]


def unreadable(path, expected_format: str, regenerate: str, err: Exception) -> ValueError:
    """The error for a file that is not a complete artefact of ``expected_format``."""
    return ValueError(f"{path}: expected a complete {expected_format!r} safetensors checkpoint, "
                      f"got a file that cannot be read ({type(err).__name__}: {err}); it may be "
                      f"truncated or corrupt: regenerate it {regenerate}")


def read_json_metadata(path, expected_format: str, regenerate: str) -> dict:
    """The metadata object of the artefact at ``path`` whose header ``format`` must be
    ``expected_format``; ``regenerate`` completes the error message ("with ...")."""
    from safetensors import safe_open

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"expected a {expected_format!r} checkpoint at {path}, got no "
                                f"such file")

    try:
        with safe_open(str(path), framework="pt") as fh:
            header = fh.metadata() or {}
    except Exception as err:  # noqa: BLE001 - safetensors raises its own error types
        raise unreadable(path, expected_format, regenerate, err) from None
    if header.get("format") != expected_format:
        raise ValueError(f"{path}: expected format {expected_format!r}, got "
                         f"{header.get('format')!r}")
    try:
        meta = json.loads(header["metadata"])
    except (KeyError, json.JSONDecodeError) as err:
        raise unreadable(path, expected_format, regenerate, err) from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected the metadata to be a JSON object, got "
                         f"{type(meta).__name__}")
    return meta

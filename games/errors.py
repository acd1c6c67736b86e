"""Validation helpers shared by the public entry points of the model package.

Every message is worded "expected X, got Y" so that a user can see what to change.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_float_array", "check_finite", "check_last_dim"]


def as_float_array(value, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected an array of numbers, got "
                        f"{type(value).__name__}") from exc
    return array


def check_last_dim(array: np.ndarray, size: int, name: str) -> None:
    if array.ndim == 0 or array.shape[-1] != size:
        raise ValueError(f"{name}: expected shape (..., {size}), got {array.shape}")


def check_finite(array: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")


def checked(value, size: int, name: str) -> np.ndarray:
    """Convert to float64, check the last dimension and finiteness; return the array."""
    array = as_float_array(value, name)
    check_last_dim(array, size, name)
    check_finite(array, name)
    return array

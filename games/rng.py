"""Counter-based random numbers: a draw depends only on (seed, trial, step, stream).

The batched simulator runs N trials in lock-step. For a trial's outcome not to depend on N or on
the order of trials, every random number is a pure function of its coordinates, computed with the
splitmix64 finaliser (a bijective 64-bit mixer) applied to a combination of the coordinates. This
is fully vectorised over trials, needs no per-trial generator objects, and gives the same numbers
in the Gymnasium environments as in the batched simulator.

Streams are small integers naming independent uses (opponent noise, goal draw, ...); see the
``STREAM_*`` constants of the modules that draw numbers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["counter_uniform", "trial_generator"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def counter_uniform(seed: int, trial, step: int, stream: int, size: int) -> np.ndarray:
    """Uniform numbers in [0, 1) of shape ``(*trial.shape, size)``.

    ``trial`` is an integer array of trial indices (any shape). The result for one trial is the same
    whichever other trials are in the array.
    """
    trial = np.asarray(trial, dtype=np.uint64)
    with np.errstate(over="ignore"):
        key = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GOLDEN + np.uint64(stream + 1))
        key = _mix(key ^ (np.uint64(step & 0xFFFFFFFFFFFFFFFF) * _M1 + _GOLDEN))
        h = _mix(key ^ (trial * _M2 + _GOLDEN))
        k = (np.arange(1, size + 1, dtype=np.uint64) * _GOLDEN)
        out = _mix(h[..., None] + k)
    return (out >> _S11).astype(np.float64) * (1.0 / 9007199254740992.0)


def trial_generator(seed: int, trial: int, stream: int) -> np.random.Generator:
    """A numpy Generator owned by one trial (for one-off draws such as rejection sampling)."""
    return np.random.default_rng([int(seed), int(trial), int(stream)])

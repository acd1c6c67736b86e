"""``njit``: numba's decorator, or the identity where numba is missing (the kernels then run as
plain Python on the same arrays; ``HAVE_NUMBA`` says which)."""

from __future__ import annotations

try:
    from numba import njit
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - only where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

__all__ = ["njit", "HAVE_NUMBA"]

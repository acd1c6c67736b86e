"""Build C sources into shared libraries once per machine (an on-disk cache).

``build_library(source, name, flags)`` compiles ``source`` with the system C compiler (``$CC``,
else ``cc``, ``gcc``, ``clang``) into ``<cache>/<name>_<hash>.so`` unless that file exists. The
hash covers the source, the flags and, when the flags contain ``-march=native``, the CPU's flag
list, so a cache shared between different machines never loads code built for another CPU. The
cache directory is ``$DGSHIELD_CACHE/<kind>``, else ``~/.cache/deception-shield/<kind>``. Writes
go to a temporary name and are renamed into place, so processes that build the same code at the
same time never see a half-written library.

Building logs (INFO, on the logger ``games.native``) that it starts (``compiling NAME (KIND)
once for this machine ...``) and how long it took, so that a first call that compiles need not be
a silent stall: the ``dgshield`` CLI shows INFO records on stderr, a program of its own shows them
once it configures logging (e.g. ``logging.basicConfig(level=logging.INFO)``). Set
``DGSHIELD_QUIET=1`` to leave them out. ``dgshield build`` compiles everything ahead of time.

Returns None when no compiler is available or the build fails; callers keep a slower path and
report it with ``fallback_notice(what, cost)``: one RuntimeWarning per path per process that says
which path falls back and what it costs. Used by ``planners.codegen`` (CasADi-generated C for the
MPC and the iLQR) and ``shield.fast_networks`` (the dense-layer kernel).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

__all__ = ["cache_directory", "compiler", "build_library", "fallback_notice"]

_NOTICED: set[str] = set()

logger = logging.getLogger(__name__)


def cache_directory(kind: str) -> Path:
    root = os.environ.get("DGSHIELD_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "deception-shield"
    path = base / kind
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler() -> str | None:
    """The C compiler that would be used, or None."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def _cpu_flags() -> bytes:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line.encode()
    except OSError:
        pass
    import platform

    return platform.processor().encode()


def build_library(source: Path, name: str, flags: Sequence[str], kind: str) -> Path | None:
    """The path of the compiled ``source`` (see the module docstring), or None."""
    cc = compiler()
    if cc is None:
        return None
    flags = tuple(flags)
    key = Path(source).read_bytes() + " ".join(flags).encode()
    if "-march=native" in flags:
        key += _cpu_flags()
    target = cache_directory(kind) / f"{name}_{hashlib.sha256(key).hexdigest()[:16]}.so"
    if target.exists():
        return target
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    start = time.perf_counter()
    _progress("compiling %s (%s) once for this machine ...", name, kind)
    try:
        subprocess.run([cc, *flags, str(source), "-o", tmp], check=True, capture_output=True)
        os.replace(tmp, target)
    except (OSError, subprocess.CalledProcessError):
        Path(tmp).unlink(missing_ok=True)
        _progress("compiling %s (%s) failed", name, kind)
        return None
    _progress("compiling %s (%s): done in %.1f s (%s)", name, kind, time.perf_counter() - start,
              target)
    return target


def _progress(message: str, *args) -> None:
    if os.environ.get("DGSHIELD_QUIET", "") not in ("", "0"):
        return
    logger.info(message, *args)


def fallback_notice(what: str, cost: str) -> None:
    """Say once per process that ``what`` runs without compiled code and what that costs (a
    RuntimeWarning naming the compiler situation)."""
    if what in _NOTICED:
        return
    _NOTICED.add(what)
    cause = ("no C compiler found ($CC, cc, gcc, clang)" if compiler() is None
             else "the C build failed")
    warnings.warn(f"{what}: {cause}; falling back to the slower path ({cost})", RuntimeWarning,
                  stacklevel=3)

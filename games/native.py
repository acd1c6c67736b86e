"""Build C sources into shared libraries once per machine (an on-disk cache).

``build_library(source, name, flags)`` compiles ``source`` with the system C compiler (``$CC``,
else ``cc``, ``gcc``, ``clang``) into ``<cache>/<name>_<hash>.so`` unless that file exists. The
hash covers the source, the flags and, when the flags contain ``-march=native``, the CPU's flag
list, so a cache shared between different machines never loads code built for another CPU. The
cache directory is ``$DGSHIELD_CACHE/<kind>``, else ``~/.cache/deception-shield/<kind>``. Writes
go to a temporary name and are renamed into place, so processes that build the same code at the
same time never see a half-written library.

Returns None when no compiler is available or the build fails; callers keep a slower path and
say so. Used by ``planners.codegen`` (CasADi-generated C) and ``shield.fast_networks``
(the dense-layer kernel).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["cache_directory", "compiler", "build_library"]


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
    try:
        subprocess.run([cc, *flags, str(source), "-o", tmp], check=True, capture_output=True)
        os.replace(tmp, target)
    except (OSError, subprocess.CalledProcessError):
        Path(tmp).unlink(missing_ok=True)
        return None
    return target

"""Compile CasADi functions to C once per machine and load them back (an on-disk cache).

``compile_functions(functions, name)`` writes the C code of the given functions with CasADi's
code generator, hashes it, and compiles it with the system C compiler (``$CC``, else ``cc``) into
a shared library under the cache directory (``$DGSHIELD_CACHE``, else
``~/.cache/deception-shield/casadi``), unless a library with that hash is there already. The
library is loaded with ``casadi.external``. Writes go to a temporary name and are renamed into
place, so processes that compile the same code at the same time do not see half-written files.

``compile_nlp_dependencies(solver, name)`` does the same for the functions an ``nlpsol`` solver
evaluates, for building the solver again from the library.

Both return None when no C compiler is available or compilation fails; callers then keep the
interpreted functions (same results, slower), and say so.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["cache_directory", "compiler", "compile_functions", "compile_nlp_dependencies"]

_FLAGS = ("-O2", "-shared", "-fPIC")


def cache_directory() -> Path:
    root = os.environ.get("DGSHIELD_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "deception-shield" / "casadi"
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler() -> str | None:
    """The C compiler that would be used, or None."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def _build(source: Path, name: str) -> Path | None:
    cc = compiler()
    if cc is None:
        return None
    digest = hashlib.sha256(source.read_bytes() + " ".join(_FLAGS).encode()).hexdigest()[:16]
    target = cache_directory() / f"{name}_{digest}.so"
    if target.exists():
        return target
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        subprocess.run([cc, *_FLAGS, str(source), "-o", tmp], check=True,
                       capture_output=True)
        os.replace(tmp, target)
    except (OSError, subprocess.CalledProcessError):
        Path(tmp).unlink(missing_ok=True)
        return None
    return target


def compile_functions(functions: list[ca.Function], name: str) -> dict[str, ca.Function] | None:
    """Compiled versions of ``functions`` (by name), or None without a working compiler."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        library = _build(Path(tmp) / f"{name}.c", name)
    if library is None:
        return None
    return {f.name(): ca.external(f.name(), str(library)) for f in functions}


def compile_nlp_dependencies(solver: ca.Function, nlp: dict, name: str) -> str | None:
    """Path of a compiled library of ``solver``'s NLP functions (``nlp`` itself from the problem
    dict ``nlp``, and the solver's ``nlp_f``, ``nlp_jac_g``, ...), from which
    ``casadi.nlpsol(name, plugin, path, options)`` rebuilds the solver; or None."""
    functions = [ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"],
                             ["f", "g"])]
    for oracle in solver.get_function():  # nlp_f, nlp_g, nlp_jac_g, ...: renamed wrappers
        f = solver.get_function(oracle)
        args = f.mx_in()
        functions.append(ca.Function(oracle, args, f.call(args), f.name_in(), f.name_out()))
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        library = _build(Path(tmp) / f"{name}.c", name)
    return None if library is None else str(library)

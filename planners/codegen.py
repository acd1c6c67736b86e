"""Compile CasADi functions to C once per machine and load them back (an on-disk cache).

``compile_functions(functions, name)`` writes the C code of the given functions with CasADi's
code generator and compiles it through ``games.native.build_library`` (a content-hashed on-disk
cache under ``$DGSHIELD_CACHE/casadi``, else ``~/.cache/deception-shield/casadi``); the library
is loaded with ``casadi.external``.

``compile_nlp_dependencies(solver, name)`` does the same for the functions an ``nlpsol`` solver
evaluates, for building the solver again from the library.

Both return None when no C compiler is available or compilation fails; callers then keep the
interpreted functions (same results, slower), and say so.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import casadi as ca

from games.native import build_library

__all__ = ["compile_functions", "compile_nlp_dependencies"]

_FLAGS = ("-O2", "-shared", "-fPIC")


def _build(source: Path, name: str) -> Path | None:
    return build_library(source, name, _FLAGS, "casadi")


def _generate_and_build(functions: list[ca.Function], name: str) -> Path | None:
    """Generate C for ``functions`` into a temporary folder and build it (None without a
    working compiler)."""
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(tmp + os.sep)
        return _build(Path(tmp) / f"{name}.c", name)


def compile_functions(functions: list[ca.Function], name: str) -> dict[str, ca.Function] | None:
    """Compiled versions of ``functions`` (by name), or None without a working compiler."""
    library = _generate_and_build(functions, name)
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
    library = _generate_and_build(functions, name)
    return None if library is None else str(library)

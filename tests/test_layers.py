"""Layering (DESIGN.md section 1), read from the source with ``ast``.

* ``games`` imports nothing of ours;
* ``planners`` and ``learned_values`` import ``games`` only, never each other;
* nothing of the library below ``shield`` (games, planners, learned_values) imports ``shield``.

Every import statement counts, including those inside functions (lazy imports). ``examples/``,
``tests/`` and ``benchmarks/`` are users of the library and are not constrained here (a future
``shield`` benchmark suite has to import ``shield``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"games", "planners", "learned_values", "shield", "benchmarks"}
ALLOWED = {
    "games": set(),
    "planners": {"games"},
    "learned_values": {"games"},
}


def imported_packages(source: str, module: str) -> set[str]:
    """Top-level packages of ours imported by ``source`` (module path ``a.b.c``)."""
    parts = module.split(".")
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = parts[:-node.level] if node.level <= len(parts) - 1 else []
                target = ".".join(base + ([node.module] if node.module else []))
                names = [target or "<outside>"]
            else:
                names = [node.module]
        else:
            continue
        found |= {name.split(".")[0] for name in names} & (OURS | {"<outside>"})
    return found


def package_modules(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        # a package's __init__ is named pkg.__init__, so that "." resolves to pkg itself
        yield path, ".".join(path.relative_to(ROOT).with_suffix("").parts)


def test_the_scanner_sees_every_kind_of_import():
    src = ("import shield\nimport games.dynamics as d\nfrom planners.opponents import x\n"
           "def f():\n    from learned_values import y\nfrom . import sibling\n"
           "from ..scenario import z\n")
    assert imported_packages(src, "games.scenarios.crossing5d") == {
        "shield", "games", "planners", "learned_values"}
    assert imported_packages("from ... import up\n", "games.scenarios.x") == {"<outside>"}
    assert imported_packages("from ..scenario import s\n", "games.scenarios.__init__") == {"games"}
    assert imported_packages("import numpy\nfrom scipy import linalg\n", "games.x") == set()


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_lower_layers_import_only_what_they_may(package):
    modules = list(package_modules(package))
    assert modules, f"no modules found under {package}/"
    bad = {}
    for path, module in modules:
        extra = imported_packages(path.read_text(), module) - {package} - ALLOWED[package]
        if extra:
            bad[str(path.relative_to(ROOT))] = sorted(extra)
    assert not bad, f"{package} may import only {sorted(ALLOWED[package]) or 'nothing of ours'}: "\
                    f"{bad}"


def test_shield_imports_the_lower_layers():
    """The scan is not vacuous: the top layer does import the layers below it."""
    seen = set()
    for path, module in package_modules("shield"):
        seen |= imported_packages(path.read_text(), module)
    assert {"games", "planners"} <= seen

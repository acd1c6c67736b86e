"""Layering (docs/architecture.md), read from the source with ``ast``.

* ``games`` (the model) imports nothing of ours;
* ``planners`` and ``learned_values`` import ``games`` only, never each other;
* ``shield`` (the filter) imports ``games`` only;
* ``dgshield`` (the application: CLI, registry and plug-ins, evaluation, environments, figures,
  benchmark suites) may import everything, and nothing of the library imports it.

Every import statement counts, including those inside functions (lazy imports). ``examples/``
and ``tests/`` are users of the library and are not constrained here. A second check runs
``import shield`` in a fresh interpreter and lists the modules it pulled in (what, not how long).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"games", "planners", "learned_values", "shield", "dgshield"}
ALLOWED = {
    "games": set(),
    "planners": {"games"},
    "learned_values": {"games"},
    "shield": {"games"},
    "dgshield": {"games", "planners", "learned_values", "shield"},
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


def test_the_application_imports_the_layers_below_it():
    """The scan is not vacuous: the top layer does import every layer below it."""
    seen = set()
    for path, module in package_modules("dgshield"):
        seen |= imported_packages(path.read_text(), module)
    assert {"games", "planners", "learned_values", "shield"} <= seen


def test_nothing_outside_the_application_sits_at_the_top_level():
    """Every package of ours is layered above; no stray top-level package (e.g. a
    ``benchmarks`` that would collide with a user's own folder) is installed."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    include = config["tool"]["setuptools"]["packages"]["find"]["include"]
    assert {name.rstrip("*") for name in include} == set(ALLOWED)


HEAVY = ("torch", "numba", "casadi", "matplotlib", "gymnasium", "llvmlite", "safetensors")


def _modules_after(statement: str) -> set[str]:
    import subprocess
    import sys

    code = f"import sys\n{statement}\nprint('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    return {line.split(".")[0] for line in out.split()}


def test_import_shield_pulls_in_only_the_model_and_light_dependencies():
    loaded = _modules_after("import shield")
    assert "shield" in loaded and "games" in loaded
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))
    assert not loaded & {"planners", "learned_values", "dgshield"}


def test_the_gymnasium_wrappers_load_on_first_use():
    loaded = _modules_after("import shield\nshield.ShieldVectorWrapper")
    assert "gymnasium" in loaded and not loaded & {"torch", "numba", "casadi"}


def test_import_games_gives_the_simulator():
    loaded = _modules_after("import games\nassert callable(games.simulate.simulate)")
    assert not loaded & set(HEAVY)


def test_the_value_packages_import_torch_only_with_the_networks():
    loaded = _modules_after("import learned_values\nimport learned_values.grid\n"
                            "import learned_values.isaacs\nlearned_values.isaacs.TrainConfig")
    assert not loaded & {"torch", "numba", "casadi", "matplotlib"}
    assert "torch" in _modules_after("import learned_values.isaacs\nlearned_values.isaacs.Trainer")

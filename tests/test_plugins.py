"""Plug-ins: the built-in ones are registered through ``register()`` functions, and a user's own
module runs through the CLI with ``--plugin``."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dgshield import registry
from dgshield.cli import main

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = textwrap.dedent('''
    import numpy as np

    from dgshield.registry import register_ego

    class Creep:
        """Brakes to a crawl and keeps its lane: never reaches the target in 10 s."""

        def reset(self, scenario, initial, trials, seed):
            pass

        def act(self, z, step):
            x = z.physical
            return np.stack([np.clip(1.0 - x[:, 2], -6, 4), np.zeros(len(x))], axis=1)

    def register():
        register_ego("creep-test-plugin", lambda scenario, **kw: Creep(), "a plug-in's ego")
    ''')


def test_importing_the_registry_registers_nothing_until_first_use():
    out = subprocess.run(
        [sys.executable, "-c", "import dgshield.registry as r; print(len(r._EGOS));"
                               "print(len(r.ego_names()) > 0)"],
        capture_output=True, text=True, check=True, cwd=ROOT).stdout.split()
    assert out == ["0", "True"]


def test_builtin_plugins_are_loaded_in_their_documented_order():
    loaded = registry.plugins()
    assert loaded[:len(registry.BUILTIN_PLUGINS)] == registry.BUILTIN_PLUGINS
    assert {"mpc", "lane-keep", "grid-deception-game"} <= set(registry.ego_names())


def test_a_users_plugin_runs_through_compare(tmp_path, monkeypatch):
    (tmp_path / "my_dg_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "rows.json"
    rc = main(["--plugin", "my_dg_plugin", "compare", "--scenario", "crossing-5d", "--ego",
               "creep-test-plugin", "--opponent", "noisily-rational", "--trials", "4",
               "--no-progress", "--json", str(out)])
    assert rc == 0
    (row,) = json.loads(out.read_text())
    assert row["ego"] == "creep-test-plugin" and row["trials"] == 4
    assert row["incompletion_rate"] == 1.0  # a crawl does not cross in the time limit
    assert "my_dg_plugin" in registry.plugins()


def test_a_plugin_that_cannot_load_is_a_clear_error(capsys):
    assert main(["--plugin", "no_such_plugin_module_xyz", "scenarios"]) == 2
    assert "cannot import" in capsys.readouterr().err
    with pytest.raises(ValueError, match="register"):
        registry.load_plugin("json")  # a module without register()

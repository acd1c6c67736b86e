"""The examples run as shipped (the slow one only with -m slow)."""

import runpy
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("name", ["own_loop.py", "shield_my_controller.py"])
def test_example_runs(name, capsys):
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    out = capsys.readouterr().out
    assert "completed" in out or "failed" in out or "timed out" in out or "belief" in out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["batched_comparison.py", "shield_the_mpc.py"])
def test_slow_example_runs(name, capsys):
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    assert "scenario" in capsys.readouterr().out


@pytest.mark.slow
def test_value_constrained_gym_example_runs(capsys):
    runpy.run_path(str(EXAMPLES / "gym_value_constrained.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert out.count("episode") == 3 and "post-hoc shield changed" in out

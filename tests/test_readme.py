"""The README's promises: its example runs, and CI runs the README's test command."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _blocks(lang: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def test_ci_runs_the_readme_test_command():
    commands = [b.strip() for b in _blocks("bash")]
    assert len(commands) >= 2, "README must start with the two set-up commands"
    install_and_demo, install_and_test = commands[0], commands[1]
    assert "dgshield demo" in install_and_demo
    assert "pytest" in install_and_test
    ci = (ROOT / ".ci" / "run").read_text()
    assert install_and_test in ci.splitlines()


def test_readme_example_runs():
    (example,) = [b for b in _blocks("python") if "games.scenario" in b]
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    x, b = namespace["x"], namespace["b"]
    assert x.shape == (7,) and b.shape == (11,)
    scenario = namespace["scenario"]
    scenario.hypotheses.validate_belief(b)  # the loop kept the belief on the simplex

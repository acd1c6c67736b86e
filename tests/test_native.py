"""games.native: a build says so once, a missing compiler is reported once per path."""

import logging
import warnings

import pytest

from games import native


def test_a_build_logs_its_progress_and_a_cached_build_is_silent(tmp_path, monkeypatch, caplog):
    if native.compiler() is None:
        pytest.skip("no C compiler here")
    monkeypatch.setenv("DGSHIELD_CACHE", str(tmp_path))
    monkeypatch.delenv("DGSHIELD_QUIET", raising=False)
    src = tmp_path / "one.c"
    src.write_text("int one(void) { return 1; }\n")
    with caplog.at_level(logging.INFO, logger="games.native"):
        first = native.build_library(src, "one", ("-O1", "-shared", "-fPIC"), "test")
        assert first is not None and first.exists()
        messages = [r.getMessage() for r in caplog.records if r.name == "games.native"]
        assert len(messages) == 2
        assert "compiling one (test) once for this machine" in messages[0]
        assert "done in" in messages[1]
        caplog.clear()
        assert native.build_library(src, "one", ("-O1", "-shared", "-fPIC"), "test") == first
        assert not [r for r in caplog.records if r.name == "games.native"]


def test_without_a_compiler_nothing_is_built_and_each_path_says_so_once(tmp_path, monkeypatch):
    monkeypatch.setattr(native, "compiler", lambda: None)
    monkeypatch.setattr(native, "_NOTICED", set())
    src = tmp_path / "two.c"
    src.write_text("int two(void) { return 2; }\n")
    assert native.build_library(src, "two", ("-shared",), "test") is None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        native.fallback_notice("path A", "twice as slow")
        native.fallback_notice("path A", "twice as slow")
        native.fallback_notice("path B", "ten times as slow")
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2
    assert "path A: no C compiler found" in messages[0] and "twice as slow" in messages[0]


def test_dgshield_build_reports_every_native_path(capsys):
    from dgshield.cli import main

    assert main(["build", "--scenario", "crossing-18d"]) == 0
    out = capsys.readouterr().out
    for label in ("MPC", "iLQR", "shield, value monitor", "shield, rollout monitor"):
        assert label in out
    if native.compiler() is not None:
        assert "NOT compiled" not in out

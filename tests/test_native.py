"""games.native: a build says so once, a missing compiler is reported once per path."""

import warnings

import pytest

from games import native


def test_a_build_prints_its_progress_and_a_cached_build_is_silent(tmp_path, monkeypatch, capsys):
    if native.compiler() is None:
        pytest.skip("no C compiler here")
    monkeypatch.setenv("DGSHIELD_CACHE", str(tmp_path))
    monkeypatch.delenv("DGSHIELD_QUIET", raising=False)
    src = tmp_path / "one.c"
    src.write_text("int one(void) { return 1; }\n")
    first = native.build_library(src, "one", ("-O1", "-shared", "-fPIC"), "test")
    assert first is not None and first.exists()
    err = capsys.readouterr().err
    assert "compiling one (test) once for this machine" in err and "done in" in err
    assert native.build_library(src, "one", ("-O1", "-shared", "-fPIC"), "test") == first
    assert capsys.readouterr().err == ""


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

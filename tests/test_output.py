"""Output that fits where it goes: progress off a terminal, logging, --version, help texts."""

from __future__ import annotations

import argparse
import io
import logging
import re
from importlib.metadata import version

import pytest

from dgshield import cli
from dgshield.progress import LineProgress, NoProgress, progress_bar


class _Terminal(io.StringIO):
    def isatty(self):
        return True


# --- progress ------------------------------------------------------------------------------------
def test_off_a_terminal_progress_is_a_line_per_tenth():
    stream = io.StringIO()  # not a terminal
    bar = progress_bar(70_000, desc="mpc vs random", stream=stream)
    assert isinstance(bar, LineProgress)
    for _ in range(70_000):  # 700 updates per percent
        bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 10
    assert [int(re.search(r"(\d+) %", line).group(1)) for line in lines] == list(
        range(10, 101, 10))
    assert all(line.startswith("mpc vs random: ") for line in lines)
    assert len(stream.getvalue()) < 1000


def test_line_progress_reports_an_early_end_once_and_jumps_write_one_line():
    stream = io.StringIO()
    bar = LineProgress(400, initial=0, unit="it", stream=stream)
    bar.update(250)  # a jump over two tenths: one line
    bar.set_postfix_str("residual 1e-05")
    bar.update(7)
    bar.close()
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2
    assert "62 % (250/400 it" in lines[0]
    assert "64 % (257/400 it" in lines[1] and lines[1].endswith("residual 1e-05")
    assert bar.n == 257


def test_progress_is_a_tqdm_bar_on_a_terminal_and_nothing_when_disabled():
    from tqdm import tqdm

    terminal = _Terminal()
    bar = progress_bar(10, stream=terminal, leave=False)
    assert isinstance(bar, tqdm)
    bar.close()
    quiet = io.StringIO()
    off = progress_bar(10, enabled=False, stream=quiet)
    assert isinstance(off, NoProgress)
    off.update(10)
    off.close()
    assert quiet.getvalue() == "" and off.n == 10


def test_a_compare_run_off_a_terminal_keeps_stderr_small(capsys):
    # capsys's stderr is not a terminal, as a log file or CI job
    assert cli.main(["compare", "--scenario", "crossing-5d", "--ego", "lane-keep",
                     "--opponent", "random,noisily-rational", "--trials", "3"]) == 0
    captured = capsys.readouterr()
    assert "lane-keep" in captured.out and "noisily-rational" in captured.out
    assert 0 < len(captured.err) < 5000
    assert len(captured.err.splitlines()) <= 2 * 10 + 2
    assert "\r" not in captured.err
    assert cli.main(["compare", "--scenario", "crossing-5d", "--ego", "lane-keep",
                     "--opponent", "random", "--trials", "2", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_training_progress_off_a_terminal_is_a_log_record_per_tenth(caplog, monkeypatch):
    pytest.importorskip("torch")
    from learned_values.isaacs import trainer

    monkeypatch.setattr(trainer.sys, "stderr", io.StringIO())
    with caplog.at_level(logging.INFO, logger="learned_values.isaacs.trainer"):
        bar = trainer._progress(1000, 300, True)  # resumed at 30 %
        for _ in range(100):
            bar.update(7)
        bar.close()
    messages = [r.getMessage() for r in caplog.records if r.name == trainer.__name__]
    assert messages and len(messages) == 7  # 40 % ... 100 %
    assert messages[0].startswith("training: 40 %") and "1000/1000" in messages[-1]


# --- logging -------------------------------------------------------------------------------------
def test_the_cli_shows_library_log_records_on_stderr(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--version"])  # configures logging first
    capsys.readouterr()
    logging.getLogger("games.native").info("compiling %s once", "thing")
    logging.getLogger("shield.core").debug("not shown")
    err = capsys.readouterr().err
    assert "games.native: compiling thing once" in err
    assert "not shown" not in err
    cli.configure_logging()  # a second call adds no second handler
    logging.getLogger("planners").info("once")
    assert capsys.readouterr().err.count("once") == 1


def test_library_modules_print_nothing_themselves():
    """No bare print() / sys.stderr.write in the library packages (the CLI commands print)."""
    from pathlib import Path

    root = Path(cli.__file__).resolve().parents[1]
    bad = []
    for package in ("games", "planners", "learned_values", "shield", "dgshield"):
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if rel.startswith("dgshield/commands/") or rel in ("dgshield/cli.py",
                                                               "dgshield/progress.py"):
                continue
            text = path.read_text()
            if re.search(r"(?<![\w.])print\(|sys\.std(err|out)\.write", text):
                bad.append(rel)
    assert not bad, f"bare print/stream writes in library modules: {bad}"


# --- --version -----------------------------------------------------------------------------------
def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"dgshield {version('deception-shield')}\n"
    assert cli.library_version() == version("deception-shield")


# --- help texts ----------------------------------------------------------------------------------
def _subparsers():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub.choices


def _option_help(parser, action) -> str:
    """The help text argparse prints for one option."""
    formatter = parser._get_formatter()
    return formatter._format_action(action)


def test_every_option_states_its_default():
    parser, subs = _subparsers()
    missing = []
    for name, sub in [("dgshield", parser), *subs.items()]:
        for action in sub._actions:
            if not action.option_strings or action.dest in ("help", "version"):
                continue
            text = " ".join(_option_help(sub, action).split()).lower()
            if "default" not in text and "required" not in text:
                missing.append(f"{name} {action.option_strings[0]}")
    assert not missing, f"options whose help does not state the default: {missing}"


def test_the_formatter_states_defaults_it_was_not_told():
    parser = argparse.ArgumentParser(formatter_class=cli.HelpFormatter)
    parser.add_argument("--count", type=int, default=7, help="how many")
    parser.add_argument("--fast", action="store_true", help="go fast")
    parser.add_argument("--out", help="where to write")
    parser.add_argument("--name", required=True)
    parser.add_argument("--seed", type=int, default=3, help="seed (default 3)")
    text = " ".join(parser.format_help().split())
    assert "how many (default: 7)" in text
    assert "go fast (default: off)" in text
    assert "where to write (default: none)" in text
    assert "--name NAME required" in text
    assert "seed (default 3)" in text and "(default: 3)" not in text


MARKUP = re.compile(r"`|\*")
INTERNAL = re.compile(r"\bissue \d+|\bfacts \d|module docstring|\bdocs/|"
                      r"\b(games|planners|learned_values|shield|dgshield)\.(?!plugins\b)[a-z_]+")
# commands whose module other work is changing now: their descriptions are stripped of markup by
# the CLI but still name a few internal modules and documents (follow-up)
PENDING_REFERENCES: set[str] = set()


def test_help_texts_carry_no_markup_or_internal_references():
    parser, subs = _subparsers()
    found = {}
    for name, sub in [("dgshield", parser), *subs.items()]:
        text = sub.format_help()
        if MARKUP.search(text):
            found[name] = f"markup: {MARKUP.findall(text)[:5]}"
        elif name not in PENDING_REFERENCES and INTERNAL.search(text):
            found[name] = f"internal reference: {INTERNAL.search(text).group(0)!r}"
    assert not found, found


def test_plain_text_removes_rest_and_markdown_markup():
    text = ("``dgshield table1``: the *modelled* and **unmodelled** rows "
            "(:func:`simulate`, `x`)\n\nRows\n----\n* one\n  * two\n")
    assert cli.plain_text(text) == ("dgshield table1: the modelled and unmodelled rows "
                                    "(simulate, x)\n\nRows\n- one\n  - two\n")

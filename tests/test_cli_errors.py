"""The one error path of every cgtrack-* command (cli_support.run_command): the toolkit's errors and OSError are
one line and exit 1, a bug keeps its traceback, CGTRACK_DEBUG=1 shows the traceback of an expected error too."""

from __future__ import annotations

import click
import pytest

from cgtrack_deploy.cli_support import DEBUG_ENV, run_command
from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import InputError


@click.command()
@click.argument("what")
def raiser(what):
    if what == "input":
        get_variant("x")
    if what == "os":
        open("/nonexistent-dir/file.txt")
    if what == "bug":
        raise ValueError("a bug's message")
    if what == "key":
        {}["missing"]


def run(capsys, *argv):
    with pytest.raises(SystemExit) as exit_info:
        run_command(raiser, "cgtrack-test", list(argv))
    captured = capsys.readouterr()
    return exit_info.value.code, captured.err.strip().splitlines()


def test_a_bad_argument_is_an_input_error_and_one_line(capsys):
    with pytest.raises(InputError):
        get_variant("x")
    code, lines = run(capsys, "input")
    assert code == 1
    assert lines == ["cgtrack-test: error: unknown variant 'x': choose one of t, s, b"]


def test_an_os_error_is_one_line_naming_the_file(capsys):
    code, lines = run(capsys, "os")
    assert code == 1
    assert lines == ["cgtrack-test: error: /nonexistent-dir/file.txt: No such file or directory"]


@pytest.mark.parametrize("what, name", [("bug", "ValueError: a bug's message"), ("key", "KeyError: 'missing'")])
def test_a_bug_keeps_its_traceback(capsys, what, name):
    code, lines = run(capsys, what)
    assert code == 1
    assert lines[0] == "Traceback (most recent call last):"
    assert name in lines
    assert lines[-1] == "cgtrack-test: error: internal error (the traceback above is a bug)"


def test_debug_shows_the_traceback_of_an_expected_error(capsys, monkeypatch):
    monkeypatch.setenv(DEBUG_ENV, "1")
    code, lines = run(capsys, "input")
    assert code == 1
    assert lines[0] == "Traceback (most recent call last):"
    assert lines[-1] == "cgtrack-test: error: unknown variant 'x': choose one of t, s, b"


def test_usage_errors_exit_2(capsys):
    code, lines = run(capsys)
    assert code == 2
    assert lines == ["cgtrack-test: error: Missing argument 'WHAT'."]

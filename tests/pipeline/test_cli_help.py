"""--help (issue 27, finding 9): every argument and option of every subcommand is described, every
subcommand has a description, the top-level help lists the exit statuses, and -q / -v are accepted
before or after the subcommand."""

from __future__ import annotations

import argparse

import pytest

from dropfilm.cli import build_parser, main


def _subparsers(parser):
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_every_argument_and_option_is_described():
    missing = []
    for name, sp in _subparsers(build_parser()).items():
        if not sp.description:
            missing.append(f"{name}: no description")
        for action in sp._actions:
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.metavar or action.dest}")
    assert not missing, missing


@pytest.mark.parametrize("command, words", [
    ("extract", ["FILM", "film folder", "standard output"]), ("run", ["FILM", "OUT", "output folder"]),
    ("batch", ["ROOT", "OUT", "symlinks"]), ("identify", ["TRAJ.csv"]), ("diagnose", ["TRAJ.csv", "--config"]),
    ("report", ["OUT", "report.html"]), ("synth", ["--scenario", "--seed", "OUT"])])
def test_the_help_of_each_subcommand_says_it(command, words, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())       # (the help is wrapped at the terminal's width)
    for w in words:
        assert w in text, (command, w)


def test_the_top_level_help_lists_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "exit status" in text
    for status in ("0 ", "1 ", "2 ", "130"):
        assert f"\n  {status}" in text, status
    assert "bad input" in text and "interrupted" in text


@pytest.mark.parametrize("argv, quiet, verbose", [
    (["-q", "report", "OUT"], True, False), (["report", "OUT", "-q"], True, False),
    (["-v", "report", "OUT"], False, True), (["report", "-v", "OUT"], False, True),
    (["-q", "report", "OUT", "-v"], True, True), (["report", "OUT"], False, False)])
def test_quiet_and_verbose_before_or_after_the_subcommand(argv, quiet, verbose):
    args = build_parser().parse_args(argv)
    assert (args.quiet, args.verbose) == (quiet, verbose)


def test_quiet_before_the_subcommand_runs_it(tmp_path, capsys):
    """dropfilm -q COMMAND ... is a command, not a usage error (exit 2 from argparse before)."""
    assert main(["-q", "report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "no such output folder" in err and "usage:" not in err

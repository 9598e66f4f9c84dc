"""The CLI behaves like a Unix tool: help, one-line errors with exit code 2."""

from __future__ import annotations

import argparse
import subprocess
import sys

from server.cli import build_parser, main


def test_help_lists_groups(capsys):
    parser = build_parser()
    text = parser.format_help()
    for word in ("sim", "meso", "bench", "validate"):
        assert word in text


def test_bad_argument_exits_2_with_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "no-such-command"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "error" in proc.stderr


def test_missing_subcommand_is_usage_error():
    try:
        main(["sim"])
    except SystemExit as exc:
        assert exc.code == 2
    else:  # pragma: no cover - argparse must refuse
        raise AssertionError("expected SystemExit")


def _parsers(parser: argparse.ArgumentParser, path: list[str]):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, [*path, name])


def test_every_command_has_working_help():
    seen = 0
    for path, parser in _parsers(build_parser(), ["pushpick"]):
        text = parser.format_help()  # raises on a bad %-format in any help string
        assert text.startswith("usage: " + " ".join(path)), path
        if len(path) > 1:
            assert parser.description, f"{' '.join(path)} has no description"
        seen += 1
    assert seen > 20

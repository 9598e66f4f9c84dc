"""Every ``pushpick`` subcommand, given garbage arguments, exits 2 with one line on stderr and no
traceback (a hypothesis property over the whole argparse tree of ``server.cli``)."""

from __future__ import annotations

import argparse
import contextlib
import io
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.cli import build_parser, main


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(argv prefix, parser) of every runnable subcommand."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for action in subs:
        for name, sub in action.choices.items():
            yield from _leaves(sub, (*path, name))


LEAVES = sorted(_leaves(build_parser()), key=lambda lp: lp[0])


def _refused(action: argparse.Action, value: str) -> bool:
    """True when argparse must refuse ``value`` for ``action`` (its type or choices do)."""
    if action.choices is not None and value not in action.choices:
        return True
    if action.type is None or action.type is str:
        return False
    try:
        action.type(value)  # type: ignore[misc]
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return True
    return False


def _checked_options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """Options whose one value argparse checks (a type other than str, or choices)."""
    return [
        a
        for a in parser._actions
        if a.option_strings
        and a.nargs is None
        and not isinstance(a, argparse._HelpAction)
        and ((a.type not in (None, str)) or a.choices is not None)
    ]


def _garbage(parser: argparse.ArgumentParser) -> st.SearchStrategy[list[str]]:
    words = st.text(
        alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
        min_size=1,
        max_size=12,
    )
    unknown = words.map(lambda w: ["--zzq-" + w.replace("=", "")])
    options = _checked_options(parser)
    strategies = [unknown]
    if options:
        strategies.append(
            st.tuples(st.sampled_from(options), words)
            .filter(lambda ov: _refused(ov[0], ov[1]))
            .map(lambda ov: [ov[0].option_strings[-1], ov[1]])
        )
    return st.one_of(strategies)


def _run(argv: list[str]) -> tuple[int | None, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code: int | None = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else None
    return code, out.getvalue(), err.getvalue()


def test_the_tree_has_every_area() -> None:
    names = {" ".join(p) for p, _ in LEAVES}
    assert len(LEAVES) > 20
    assert {"up", "meso robustness", "sim push", "bench mpc"} <= names, sorted(names)


@pytest.mark.parametrize("path", [p for p, _ in LEAVES], ids=[" ".join(p) for p, _ in LEAVES])
def test_garbage_arguments_exit_2_with_one_line(path: tuple[str, ...]) -> None:
    parser = dict(LEAVES)[path]

    @given(garbage=_garbage(parser))
    @settings(
        max_examples=8,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    def prop(garbage: list[str]) -> None:
        code, out, err = _run([*path, *garbage])
        assert code == 2, (garbage, code, err)
        assert out == "", (garbage, out)
        lines = err.rstrip("\n").split("\n")
        assert len(lines) == 1 and "error" in lines[0], (garbage, err)
        assert "Traceback" not in err

    prop()


def test_meso_robustness_bad_half_widths_is_one_line_not_a_traceback() -> None:
    # It printed a traceback (ValueError from float('x')) and exited 1.
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "meso", "robustness", "--half-widths", "x"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "pushpick meso robustness: error: argument --half-widths: not a number: 'x'"
    ]
    assert proc.stdout == ""

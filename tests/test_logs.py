"""Log lines: readable text on a terminal, JSON lines otherwise or when asked (--log-format)."""

from __future__ import annotations

import io
import json
import logging
import os
import pty
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.bus import free_endpoint
from server.cli import build_parser
from server.cli.service import _load
from server.logs import job_context, setup_logging


@pytest.fixture
def terminal() -> Iterator[tuple[int, io.TextIOWrapper]]:
    """A real pseudo-terminal: (master fd to read from, the terminal side as a text stream)."""
    master, slave = pty.openpty()
    stream = open(slave, "w", buffering=1)
    try:
        yield master, stream
    finally:
        stream.close()
        os.close(master)
        setup_logging("pytest", stream=io.StringIO())
        logging.getLogger().handlers.clear()


def _read(master: int, until: str, timeout_s: float = 20.0) -> str:
    buf = b""
    deadline = time.monotonic() + timeout_s
    while until.encode() not in buf and time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                buf += os.read(master, 4096)
            except OSError:  # the other side closed
                break
    return buf.decode(errors="replace").replace("\r\n", "\n")


def _log_three() -> None:
    log = logging.getLogger("pushpick.test")
    log.info("outside")
    with job_context("job-42", cell="cell7"):
        log.warning("inside %d", 7, extra={"period": 3})
    try:
        raise ValueError("boom")
    except ValueError:
        log.exception("failed")
    log.info("end")


def test_a_terminal_gets_readable_lines(terminal: tuple[int, io.TextIOWrapper]) -> None:
    master, stream = terminal
    setup_logging("control", cell="cell3", stream=stream)
    _log_three()
    lines = _read(master, "end").splitlines()
    assert lines[0].endswith("INFO    control@cell3 pushpick.test: outside")
    assert lines[1].endswith("WARNING control@cell7 job-42 pushpick.test: inside 7 period=3")
    assert lines[2].endswith("ERROR   control@cell3 pushpick.test: failed")
    assert lines[3] == "Traceback (most recent call last):"
    assert "ValueError: boom" in lines
    for line in lines[:3]:
        with pytest.raises(json.JSONDecodeError):
            json.loads(line)


def _check_json(lines: list[dict]) -> None:
    assert [x["msg"] for x in lines] == ["outside", "inside 7", "failed", "end"]
    assert [x["worker"] for x in lines] == ["control"] * 4
    assert [x["cell"] for x in lines] == ["cell3", "cell7", "cell3", "cell3"]
    assert [x["job_id"] for x in lines] == [None, "job-42", None, None]
    assert lines[1]["period"] == 3 and lines[1]["level"] == "WARNING"
    assert lines[1]["ts"].endswith("Z")
    assert "ValueError: boom" in lines[2]["exc"]


def test_json_on_a_terminal_when_asked(terminal: tuple[int, io.TextIOWrapper]) -> None:
    master, stream = terminal
    setup_logging("control", cell="cell3", stream=stream, fmt="json")
    _log_three()
    _check_json([json.loads(x) for x in _read(master, '"end"').splitlines()])


def test_json_lines_when_not_a_terminal() -> None:
    buf = io.StringIO()
    setup_logging("control", cell="cell3", stream=buf)
    try:
        _log_three()
    finally:
        setup_logging("pytest", stream=io.StringIO())
        logging.getLogger().handlers.clear()
    _check_json([json.loads(x) for x in buf.getvalue().splitlines()])


def test_text_when_asked_on_a_pipe() -> None:
    buf = io.StringIO()
    setup_logging("control", stream=buf, fmt="text")
    logging.getLogger("pushpick.test").info("again")
    setup_logging("pytest", stream=io.StringIO())
    logging.getLogger().handlers.clear()
    assert buf.getvalue().splitlines()[0].endswith("INFO    control pushpick.test: again")


@pytest.mark.parametrize(
    "argv, fmt",
    [
        (["up"], "auto"),
        (["--log-format", "json", "up"], "json"),
        (["up", "--log-format", "text"], "text"),
        (["--log-format", "text", "serve", "--log-format", "json"], "json"),
        (["--log-format", "json", "serve"], "json"),
    ],
)
def test_log_format_flag_reaches_the_config(
    argv: list[str], fmt: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no ./pushpick.toml
    monkeypatch.delenv("PUSHPICK_LOGGING_FORMAT", raising=False)
    assert _load(build_parser().parse_args(argv)).logging.format == fmt


def _router_log_line(flag: list[str]) -> tuple[str, str]:
    """Start ``pushpick router`` with stderr on a pseudo-terminal; its "listening" line."""
    master, slave = pty.openpty()
    exe = str(Path(sys.executable).parent / "pushpick")
    endpoint = free_endpoint()
    proc = subprocess.Popen(
        [exe, "router", "--listen", endpoint, *flag],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=slave,
    )
    os.close(slave)
    try:
        out = _read(master, endpoint)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        os.close(master)
    return endpoint, next(x for x in out.splitlines() if "router listening on" in x)


def test_headless_router_logs_text_on_a_terminal() -> None:
    endpoint, line = _router_log_line([])
    assert line.endswith(f"INFO    router pushpick.processes: router listening on {endpoint}")
    with pytest.raises(json.JSONDecodeError):
        json.loads(line)


def test_headless_router_logs_json_on_a_terminal_when_asked() -> None:
    endpoint, line = _router_log_line(["--log-format", "json"])
    rec = json.loads(line)
    assert rec["worker"] == "router" and rec["msg"] == f"router listening on {endpoint}"

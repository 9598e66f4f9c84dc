"""`pushpick cell|worker|router` as real processes: join a bus, stop cleanly, refuse bad input."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from server.bus import Bus, BusConfig, free_endpoint
from server.protocol import CELL_INFO, CellInfo, alive_selector, key

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_cell_process_joins_through_a_router_and_stops_on_sigint() -> None:
    ep = free_endpoint()
    router = _cli("router", "--listen", ep)
    cell = _cli(
        "cell",
        "tests.fake_driver:FakeDriver",
        "--cell",
        "cli0",
        "--clock",
        "lockstep",
        "--connect",
        ep,
    )
    bus = None
    try:
        time.sleep(0.5)
        bus = Bus.open(BusConfig(connect=(ep,)))
        assert bus.presence(alive_selector("cli0", "cell")).wait_for("cli0", "cell", timeout_s=30.0)
        assert (
            bus.request(key("cli0", "cell", CELL_INFO), None, CellInfo, timeout_s=5.0).driver
            == "fake"
        )
        cell.send_signal(signal.SIGINT)
        assert cell.wait(20) == 0
        _, err = cell.communicate()
        assert '"worker": "cell"' in err  # structured logs, one JSON object a line
    finally:
        for p in (cell, router):
            if p.poll() is None:
                p.kill()
            p.communicate()
        if bus is not None:
            bus.close()


def test_bad_input_exits_2_with_one_line() -> None:
    for args in (
        ("worker", "control", "--connect", "127.0.0.1:7447"),
        ("cell", "no_such_driver"),
        ("cell", "--cell", "bad name!"),
        ("router", "--listen", "tcp/nowhere"),
    ):
        p = _cli(*args)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2, (args, err)
        assert out == "" and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (
            args,
            err,
        )


def test_router_on_a_busy_port_exits_2() -> None:
    ep = free_endpoint()
    first = _cli("router", "--listen", ep)
    try:
        time.sleep(1.0)
        second = _cli("router", "--listen", ep)
        _, err = second.communicate(timeout=30)
        assert second.returncode == 2 and "Traceback" not in err
        assert len([ln for ln in err.splitlines() if ln.startswith("pushpick: error")]) == 1
    finally:
        first.kill()
        first.communicate()

"""The multi-host path: two Python routers on loopback stand for two hosts.

Host "ops" runs router A and the orchestrator side; host "cell" runs router B (connected to A),
the cell and the workers, each a peer of its own host's router only. Everything the
orchestrator needs crosses both routers: presence, queries, state, e-stop."""

from __future__ import annotations

import time

import pytest

from server.bus import Bus, BusConfig, free_endpoint
from server.bus_io import estop, release_estop
from server.cli.processes import CellProcessConfig, RouterConfig, run_cell, run_router
from server.protocol import CELL_INFO, CELL_STATE, CellInfo, CellState, alive_selector, decode, key
from tests.bus_helpers import FAKE, Procs, procs


@pytest.fixture(scope="module")
def two_hosts():
    a, b = free_endpoint(), free_endpoint()
    with procs() as ps:
        ps.start(run_router, RouterConfig(listen=(a,)))
        ps.start(run_router, RouterConfig(listen=(b,), connect=(a,)))
        time.sleep(0.5)
        yield a, b, ps


def _peer(router: str) -> BusConfig:
    return BusConfig(connect=(router,), listen=("tcp/127.0.0.1:0",))


def test_cell_behind_router_b_is_seen_and_served_from_router_a(two_hosts: tuple[str, str, Procs]) -> None:
    a, b, ps = two_hosts
    cell = "mh0"
    ps.start(run_cell, CellProcessConfig(cell=cell, bus=_peer(b), driver=FAKE, clock="realtime", period_s=0.02))
    ops = Bus.open(_peer(a))
    try:
        presence = ops.presence(alive_selector(cell, "*"))
        assert presence.wait_for(cell, "cell", timeout_s=15.0)
        info = ops.request(key(cell, "cell", CELL_INFO), None, CellInfo, timeout_s=5.0)
        assert info.cell == cell and info.clock == "realtime"
        inbox = ops.inbox()
        ops.subscribe(key(cell, "cell", CELL_STATE), inbox, "s")
        item = inbox.get(timeout=5.0)
        assert item is not None and decode(CellState, item.payload).cell == cell
        replies = estop(ops, cell, "multi-host test")
        assert [r.latched for r in replies] == [True]
        released = release_estop(ops, cell, source="test")
        assert [r.latched for r in released] == [False]
    finally:
        ops.close()

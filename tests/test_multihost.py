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
from server.protocol import (
    CELL_INFO,
    CELL_STATE,
    PERCEPTION_TRACK,
    CellInfo,
    CellState,
    TrackMsg,
    alive_selector,
    decode,
    key,
)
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


def test_cell_behind_router_b_is_seen_and_served_from_router_a(
    two_hosts: tuple[str, str, Procs],
) -> None:
    a, b, ps = two_hosts
    cell = "mh0"
    ps.start(
        run_cell,
        CellProcessConfig(cell=cell, bus=_peer(b), driver=FAKE, clock="realtime", period_s=0.02),
    )
    ops = Bus.open(_peer(a))
    try:
        presence = ops.presence(alive_selector(cell, "*"))
        assert presence.wait_for(cell, "cell", timeout_s=15.0)
        # asked like a worker asks a cell still joining: one full make test saw no answer
        # within 5 s of the token across the two routers
        info = ops.request_retried(key(cell, "cell", CELL_INFO), None, CellInfo, within_s=15.0)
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


def test_a_pick_job_across_two_routers(two_hosts: tuple[str, str, Procs]) -> None:
    """Orchestrator side behind router A; sim cell (lockstep) and both workers behind router B.
    Seed 19's scene needs one push before the apple can be grasped: perceive, plan, push (MPC
    over the bus), perceive, plan, grasp (tactile force loop over the bus)."""
    from server.bus_io import ZenohPipelineIO
    from server.cli.processes import (
        ControlWorkerConfig,
        PerceptionWorkerConfig,
        run_control_worker,
        run_perception_worker,
    )
    from server.pipeline import AutoApprover, JobContext, run_job
    from server.protocol import JobState, PickJobSpec

    a, b, ps = two_hosts
    cell = "mhjob"
    ps.start(
        run_cell,
        CellProcessConfig(cell=cell, bus=_peer(b), driver="sim", clock="lockstep", seed=19),
    )
    ps.start(run_control_worker, ControlWorkerConfig(cell=cell, bus=_peer(b)))
    ps.start(run_perception_worker, PerceptionWorkerConfig(cell=cell, bus=_peer(b)))
    ops = Bus.open(_peer(a))
    try:
        io = ZenohPipelineIO(ops, cell)
        for role in ("cell", "control", "perception"):
            assert io.presence.wait_for(cell, role, timeout_s=60.0), role
        events: list[tuple[str, str]] = []
        telemetry = []

        def emit(state: JobState, msg: str, data: dict) -> None:
            if "telemetry" in data:
                telemetry.append(data["telemetry"])
            else:
                events.append((str(state), msg))

        tracks = ops.inbox()
        ops.subscribe(key(cell, "perception", PERCEPTION_TRACK), tracks, "track")
        ctx = JobContext("mh-pick", cell, "auto", emit, lambda: io.stop_reason("mh-pick"))
        out = run_job(ctx, PickJobSpec(), io, AutoApprover())
        assert out.state == JobState.succeeded, (out.reason, events)
        assert out.result["pushes"] == 1
        assert len(telemetry) > 20 and all(t["job_id"] == "mh-pick" for t in telemetry)
        states = [s for s, _ in events]
        assert states.count("perceiving") == 2 and states[-1] == "succeeded"
        # the perception worker tracked the pushed brick from the camera while the push ran
        got = [decode(TrackMsg, i.payload) for i in tracks.drain()]
        assert got and all(t.job_id == "mh-pick" for t in got)
        ok = [t for t in got if t.success and t.pose is not None]
        assert ok, [t.reason for t in got][:3]
        last = telemetry[-1]["x"]
        assert abs(ok[-1].pose.x - last[0]) < 0.02 and abs(ok[-1].pose.y - last[1]) < 0.02
        io.close()
    finally:
        ops.close()

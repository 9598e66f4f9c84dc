"""Worker processes over real Zenoh sessions on loopback (spawned, as `pushpick up` starts them)."""

from __future__ import annotations

import time

import pytest

from server.bus import Bus, BusConfig, BusError, free_endpoint
from server.cli.processes import (
    CellProcessConfig,
    ControlWorkerConfig,
    run_cell,
    run_control_worker,
)
from server.protocol import (
    CELL_CMD,
    CELL_STATE,
    CONTROL_EXECUTE,
    HEALTH,
    CellCommand,
    CellState,
    ExecuteAck,
    ExecuteRequest,
    HealthMsg,
    alive_selector,
    decode,
    key,
)
from tests.bus_helpers import FAKE, procs


@pytest.fixture
def hub():
    ep = free_endpoint()
    bus = Bus.open(BusConfig(listen=(ep,)))
    yield bus, BusConfig(connect=(ep,))
    bus.close()


def test_sigkill_of_the_control_worker_stops_the_cell_and_is_seen(hub) -> None:
    bus, peer = hub
    cell = "wk0"
    with procs() as ps:
        ps.start(
            run_cell,
            CellProcessConfig(cell=cell, bus=peer, driver=FAKE, clock="realtime", period_s=0.02),
        )
        ctl = ps.start(run_control_worker, ControlWorkerConfig(cell=cell, bus=peer))
        presence = bus.presence(alive_selector(cell, "*"))
        assert presence.wait_for(cell, "cell", timeout_s=30) and presence.wait_for(
            cell, "control", timeout_s=30
        )
        # The worker sees the cell through its own liveliness subscriber: "degraded" until then.
        deadline = time.monotonic() + 10.0
        while True:
            health = bus.request(key(cell, "control", HEALTH), None, HealthMsg, timeout_s=5)
            if health.status == "idle" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert health.role == "control" and health.status == "idle"
        # A refused execution is answered at once with the reason.
        ack = bus.request(
            key(cell, "control", CONTROL_EXECUTE), ExecuteRequest(job_id="j0"), ExecuteAck
        )
        assert not ack.accepted and "exactly one plan" in ack.reason

        states = bus.inbox()
        bus.subscribe(key(cell, "cell", CELL_STATE), states, "s")
        pub = bus.publisher(key(cell, "cell", CELL_CMD), never_drop=True)
        # Keep the tip moving (as a push would) until the worker dies.
        for i in range(5):
            pub.put(
                CellCommand(cmd_id=f"m{i}", valid_until_s=1e9, kind="velocity", v_WP=[0.01, 0.0])
            )
            time.sleep(0.02)
        ps.kill(ctl)
        t_kill = time.monotonic()
        # Generous deadlines: how fast the cell stops is what `pushpick bench bus` measures.
        assert presence.wait_for(cell, "control", present=False, timeout_s=10.0)
        stopped = None
        while time.monotonic() - t_kill < 10.0:
            item = states.get(timeout=0.1)
            if item is not None:
                s = decode(CellState, item.payload)
                if s.stopped_reason == "control worker lost":
                    stopped = s
                    break
        assert stopped is not None and stopped.v_WP == [0.0, 0.0]

        # A restarted worker is back and serves requests.
        ps.start(run_control_worker, ControlWorkerConfig(cell=cell, bus=peer))
        assert presence.wait_for(cell, "control", timeout_s=30)
        assert bus.request(key(cell, "control", HEALTH), None, HealthMsg, timeout_s=5).ok


def test_requests_to_a_missing_worker_fail_with_a_reason(hub) -> None:
    bus, _ = hub
    with pytest.raises(BusError, match="no answer"):
        bus.request(key("nobody", "control", HEALTH), None, HealthMsg, timeout_s=0.5)


def test_perception_worker_estimates_from_the_cells_frames(hub) -> None:
    from server.cli.processes import PerceptionWorkerConfig, run_perception_worker
    from server.protocol import PERCEPTION_ESTIMATE, EstimateRequest, SceneEstimateMsg

    bus, peer = hub
    cell = "pw0"
    with procs() as ps:
        ps.start(run_cell, CellProcessConfig(cell=cell, bus=peer, driver=FAKE, clock="lockstep"))
        ps.start(run_perception_worker, PerceptionWorkerConfig(cell=cell, bus=peer))
        presence = bus.presence(alive_selector(cell, "*"))
        assert presence.wait_for(cell, "cell", timeout_s=30) and presence.wait_for(
            cell, "perception", timeout_s=30
        )
        h = bus.request(key(cell, "perception", HEALTH), None, HealthMsg, timeout_s=5)
        assert h.role == "perception" and h.ok
        # The fake cell's frame is an empty green table at 0.5 m: a valid answer with no objects.
        est = bus.request(
            key(cell, "perception", PERCEPTION_ESTIMATE),
            EstimateRequest(job_id="e1"),
            SceneEstimateMsg,
            timeout_s=60,
        )
        assert est.cell == cell and not [o for o in est.objects if o.success]
        assert est.X_WC is not None and abs(est.X_WC.p[2] - 0.5) < 1e-9

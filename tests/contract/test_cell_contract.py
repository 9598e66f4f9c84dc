"""The cell contract (DESIGN.md): the same assertions for every driver behind the cell keys."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest

from server.bus import BusError
from server.protocol import (
    CELL_ESTOP,
    CELL_ESTOP_RELEASE,
    CELL_FRAME,
    CELL_INFO,
    ESTOP_ALL,
    HEALTH,
    SCHEMA_VERSION,
    CellInfo,
    CellState,
    EstopReleaseRequest,
    EstopReply,
    EstopRequest,
    FrameHeader,
    HealthMsg,
    alive_key,
    decode,
    key,
)
from sim.cell import CellRuntimeConfig
from tests.contract.conftest import RunningCell


def _speed(v: list[float]) -> float:
    return math.hypot(v[0], v[1])


def _info(c: RunningCell) -> CellInfo:
    return c.client_bus.request(key(c.cell, "cell", CELL_INFO), None, CellInfo, timeout_s=5.0)


def _place_free(c: RunningCell) -> None:
    """Put the pusher tip down near a workspace corner (free of objects) before moving it."""
    lo = _info(c).limits.workspace_min_W
    cid = c.client.send("place", p_WP=[lo[0] + 0.03, lo[1] + 0.03])
    s = c.client.wait_state(lambda s: s.applied is not None and s.applied.cmd_id == cid)
    assert s.applied is not None and s.applied.ok, s.applied


def test_info_is_typed_and_matches_the_runtime(lockstep_cell: RunningCell) -> None:
    info = _info(lockstep_cell)
    assert info.schema_version == SCHEMA_VERSION
    assert info.cell == lockstep_cell.cell and info.clock == "lockstep"
    assert info.period_s > 0 and info.watchdog_periods == 3
    assert "W" in info.frames and info.limits.max_pusher_speed_m_s > 0
    lo, hi = info.limits.workspace_min_W, info.limits.workspace_max_W
    assert lo[0] < hi[0] and lo[1] < hi[1]
    health = lockstep_cell.client_bus.request(
        key(lockstep_cell.cell, "cell", HEALTH), None, HealthMsg
    )
    assert health.ok and health.role == "cell" and health.status == "idle"


def test_lockstep_ticks_once_per_accepted_command(lockstep_cell: RunningCell) -> None:
    c, info = lockstep_cell.client, _info(lockstep_cell)
    s0 = c.wait_state()
    time.sleep(0.2)  # no command: a lockstep clock stands still
    assert c.poll().seq == s0.seq and c.poll().t_s == s0.t_s
    for i in range(1, 6):
        c.send("hold")
        s = c.wait_state(lambda s, i=i: s.seq >= s0.seq + i)
        assert s.seq == s0.seq + i
        assert math.isclose(s.t_s, s0.t_s + i * info.period_s, abs_tol=1e-9)


def test_duplicate_and_expired_commands_are_ignored(lockstep_cell: RunningCell) -> None:
    c = lockstep_cell.client
    s0 = c.wait_state()
    c.send("hold", cmd_id="dup")
    s1 = c.wait_state(lambda s: s.seq == s0.seq + 1)
    assert s1.applied is not None and s1.applied.cmd_id == "dup"
    c.send("hold", cmd_id="dup")  # duplicate: ignored
    c.send("hold", valid_for_s=-1.0)  # already expired: ignored
    time.sleep(0.3)
    assert c.poll().seq == s1.seq
    c.send("hold", cmd_id="fresh")
    s2 = c.wait_state(lambda s: s.seq == s1.seq + 1)
    assert s2.applied is not None and s2.applied.cmd_id == "fresh"
    detail = lockstep_cell.client_bus.request(
        key(lockstep_cell.cell, "cell", HEALTH), None, HealthMsg
    ).detail
    assert detail["duplicate"] >= 1 and detail["expired"] >= 1


def test_velocity_is_clipped_to_the_limit_with_a_reason(lockstep_cell: RunningCell) -> None:
    c, vmax = lockstep_cell.client, _info(lockstep_cell).limits.max_pusher_speed_m_s
    _place_free(lockstep_cell)
    s0 = c.wait_state()
    c.send("velocity", v_WP=[3 * vmax, 0.0])
    s = c.wait_state(lambda s: s.seq > s0.seq)
    assert s.applied is not None and s.applied.clipped and s.applied.reason
    assert _speed(s.applied.v_WP) <= vmax + 1e-9
    c.send("velocity", v_WP=[0.5 * vmax, 0.0])
    s = c.wait_state(lambda s: s.applied is not None and s.applied.cmd_id == f"test-{c.n}")
    assert s.applied is not None and not s.applied.clipped
    assert math.isclose(s.applied.v_WP[0], 0.5 * vmax, rel_tol=1e-6)


def test_realtime_watchdog_stops_motion_without_commands(realtime_cell: RunningCell) -> None:
    c = realtime_cell.client
    c.wait_state()
    _place_free(realtime_cell)
    c.send("velocity", v_WP=[0.02, 0.0], valid_for_s=10.0)
    moving = c.wait_state(lambda s: s.applied is not None and _speed(s.v_WP) > 0)
    stopped = c.wait_state(lambda s: s.stopped_reason.startswith("watchdog"), timeout_s=5.0)
    assert _speed(stopped.v_WP) == 0.0
    periods = round((stopped.t_s - moving.t_s) / _info(realtime_cell).period_s)
    assert periods <= 3 + 2  # N periods plus the ones in flight


def test_lockstep_watchdog_stops_motion_in_wall_time(lockstep_cell: RunningCell) -> None:
    c = lockstep_cell.client
    c.wait_state()
    _place_free(lockstep_cell)
    c.send("velocity", v_WP=[0.02, 0.0])
    c.wait_state(lambda s: _speed(s.v_WP) > 0)
    s = c.wait_state(lambda s: s.stopped_reason.startswith("watchdog"), timeout_s=3.0)
    assert _speed(s.v_WP) == 0.0


def test_lockstep_cell_at_its_defaults_keeps_moving_while_its_controller_waits(
    driver: tuple[str, dict[str, Any]],
) -> None:
    # A lockstep controller may wait seconds between two commands (for the tick's slider
    # track): a stop inside that wait drops its next command already in flight, and the
    # controller waiting for the tick it asked for never gets it.
    from control_worker.worker import ControlWorkerSettings

    waits = ControlWorkerSettings()
    assert CellRuntimeConfig().lockstep_watchdog_s > waits.lockstep_track_wait_s
    c = RunningCell(driver, "lockstep", lockstep_watchdog_s=CellRuntimeConfig().lockstep_watchdog_s)
    try:
        _place_free(c)
        c.client.send("velocity", v_WP=[0.02, 0.0])
        moving = c.client.wait_state(lambda s: _speed(s.v_WP) > 0)
        seen = []
        until = time.monotonic() + 1.5
        while time.monotonic() < until:
            item = c.client.inbox.get(timeout=0.05)
            if item is not None:
                seen.append(decode(CellState, item.payload))
        assert len(seen) >= 5  # the idle republication
        assert [s.stopped_reason for s in seen if s.stopped_reason] == []
        cid = c.client.send("velocity", v_WP=[0.02, 0.0])
        s = c.client.wait_state(lambda s: s.applied is not None and s.applied.cmd_id == cid)
        assert s.seq == moving.seq + 1 and _speed(s.v_WP) > 0
    finally:
        c.close()


def test_estop_latches_within_one_period_and_needs_a_release(realtime_cell: RunningCell) -> None:
    cell, c = realtime_cell.cell, realtime_cell.client
    period = _info(realtime_cell).period_s
    c.wait_state()
    _place_free(realtime_cell)
    for _ in range(3):
        c.send("velocity", v_WP=[0.02, 0.0])
        time.sleep(period)
    c.wait_state(lambda s: _speed(s.v_WP) > 0)
    reply = realtime_cell.client_bus.request(
        key(cell, "cell", CELL_ESTOP), EstopRequest(source="test", reason="contract"), EstopReply
    )
    assert reply.latched and _speed(reply.v_WP) == 0.0  # answered only once motion is off
    # The first state after the reply already shows the stop, and the tip no longer moves.
    s1 = c.wait_state(lambda s: s.t_s >= reply.t_s and s.estopped)
    assert _speed(s1.v_WP) == 0.0 and s1.stopped_reason.startswith("estop")
    assert s1.t_s - reply.t_s <= period + 1e-9
    c.send("velocity", v_WP=[0.02, 0.0])  # ignored while latched
    s2 = c.wait_state(lambda s: s.t_s > s1.t_s + 3 * period)
    assert s2.estopped and _speed(s2.v_WP) == 0.0
    assert np.allclose(s2.p_WP, s1.p_WP, atol=1e-9)
    rel = realtime_cell.client_bus.request(
        key(cell, "cell", CELL_ESTOP_RELEASE),
        EstopReleaseRequest(source="test-operator"),
        EstopReply,
    )
    assert not rel.latched
    c.send("velocity", v_WP=[0.02, 0.0])
    c.wait_state(lambda s: not s.estopped and _speed(s.v_WP) > 0)


def test_broadcast_estop_of_all_cells(lockstep_cell: RunningCell) -> None:
    c = lockstep_cell.client
    c.wait_state()
    lockstep_cell.client_bus.put(ESTOP_ALL, EstopRequest(source="test", reason="all"))
    s = c.wait_state(lambda s: s.estopped)
    assert s.stopped_reason == "estop: all"


def test_release_without_a_source_is_refused(lockstep_cell: RunningCell) -> None:
    import pytest

    from server.bus import BusError

    lockstep_cell.client_bus.put(ESTOP_ALL, EstopRequest(source="test"))
    lockstep_cell.client.wait_state(lambda s: s.estopped)
    with pytest.raises(BusError, match="release"):
        lockstep_cell.client_bus.request_raw(
            key(lockstep_cell.cell, "cell", CELL_ESTOP_RELEASE), None, timeout_s=3.0
        )
    assert lockstep_cell.client.wait_state().estopped


def test_frame_is_raw_arrays_with_a_json_header(lockstep_cell: RunningCell) -> None:
    info = _info(lockstep_cell)
    frame_key = key(lockstep_cell.cell, "cell", CELL_FRAME)
    if "rgbd" not in info.capabilities:  # the contract: an error reply when there is no camera
        with pytest.raises(BusError, match="has no camera"):
            lockstep_cell.client_bus.request_raw(frame_key, None, timeout_s=20.0)
        return
    payload, att = lockstep_cell.client_bus.request_raw(frame_key, None, timeout_s=20.0)
    assert att is not None
    h = decode(FrameHeader, att)
    cam = next(c for c in info.cameras if c.name == h.camera)
    rgb_h, depth_h = h.arrays
    assert rgb_h.encoding == "rgb8" and rgb_h.shape == [cam.height, cam.width, 3]
    assert depth_h.encoding == "depth_m_f32" and depth_h.shape == [cam.height, cam.width]
    assert len(payload) == depth_h.offset + cam.height * cam.width * 4
    depth = np.frombuffer(payload, dtype="<f4", offset=depth_h.offset).reshape(depth_h.shape)
    assert np.all(np.isfinite(depth)) and np.all(depth >= 0) and depth.max() > 0
    assert np.asarray(h.K).shape == (3, 3)


def test_losing_the_control_worker_stops_motion(lockstep_cell: RunningCell) -> None:
    c, cell = lockstep_cell.client, lockstep_cell.cell
    tok = lockstep_cell.client_bus.declare_alive(alive_key(cell, "control", "fake-ctl"))
    time.sleep(0.2)
    _place_free(lockstep_cell)
    c.send("velocity", v_WP=[0.02, 0.0])
    c.wait_state(lambda s: _speed(s.v_WP) > 0)
    tok.undeclare()
    s = c.wait_state(lambda s: s.stopped_reason == "control worker lost", timeout_s=2.0)
    assert _speed(s.v_WP) == 0.0


def test_every_command_kind_the_workers_send_is_served(lockstep_cell: RunningCell) -> None:
    from typing import get_args

    from server.protocol import CommandKind

    c = lockstep_cell.client
    c.wait_state()
    for kind in get_args(CommandKind):  # a bare command: done, or refused with a reason
        cid = c.send(kind)
        s = c.wait_state(lambda s, cid=cid: s.applied is not None and s.applied.cmd_id == cid)
        assert s.applied is not None and s.applied.kind == kind
        assert s.applied.ok or s.applied.reason, f"{kind} refused without a reason"


def test_a_whole_pick(lockstep_cell: RunningCell) -> None:
    """place, retract, grasp, the tactile force loop (close, lift, transport, place), release,
    as the control worker sends them (``GraspSession``), on every driver."""
    from control_worker.grasp.execution import GraspMotionParams, GraspSession
    from control_worker.grasp.force import TactileReading
    from tests.contract.conftest import pick_target

    cell, c = lockstep_cell, lockstep_cell.client
    info = _info(cell)
    assert {"push", "grasp"} <= set(info.capabilities)
    target = pick_target(cell)

    def applied(cid: str) -> Any:
        s = c.wait_state(lambda s: s.applied is not None and s.applied.cmd_id == cid)
        assert s.applied is not None
        return s

    _place_free(cell)  # place
    s = applied(c.send("retract"))
    assert s.applied.ok and not s.contact
    s = applied(
        c.send(
            "grasp",
            X_WG=target["X_WG"],
            opening_m=target["opening_m"],
            pre_distance_m=target["pre_distance_m"],
        )
    )
    assert s.applied.ok, s.applied.reason
    # a short pick: the same phases, fewer 2 ms periods
    motion = GraspMotionParams(
        lift_m=0.05, lift_s=0.4, transport_W=(0.05, 0.0), transport_s=0.4, place_s=0.3
    )
    session = GraspSession(None, "contract", motion=motion)

    def reading(v: list[float], i: int) -> TactileReading:
        if len(v) < 8:
            return TactileReading(0.0, (0.0, 0.0), 0.0)
        return TactileReading(v[4 * i], (v[4 * i + 1], v[4 * i + 2]), v[4 * i + 3])

    top, phases = 0.0, set()
    while not session.done:
        cmd = session.step(reading(s.tactile, 0), reading(s.tactile, 1))
        if cmd.phase in ("release", "done"):
            break
        s = applied(
            c.send(
                "gripper", force_n=max(0.0, float(cmd.force_n)), p_WG=list(cmd.p_WG),
                v_WG=list(cmd.v_WG), a_WG=list(cmd.a_WG), phase=cmd.phase,
                dt_s=motion.control_period_s,
            )
        )  # fmt: skip
        assert s.applied.ok, s.applied.reason
        phases.add(cmd.phase)
        if cmd.phase in ("lift", "transport"):
            assert s.holding == target["fruit"], f"{cmd.phase}: holding {s.holding!r}"
            if "tactile" in info.capabilities:
                assert s.gripper_force_n > 0.0 and max(s.tactile) > 0.0
        top = max(top, s.gripper_z_m)
    assert {"close", "lift", "transport", "place"} <= phases
    assert top >= 0.9 * motion.lift_m  # lifted
    s = applied(c.send("release"))
    assert s.applied.ok, s.applied.reason
    assert s.holding == ""
    s = applied(c.send("retract"))
    assert s.applied.ok

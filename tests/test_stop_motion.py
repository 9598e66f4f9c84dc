"""Every stop halts the pusher on the truth: the sim's actuation delay line is flushed, and a
confirmed e-stop latch means the pusher no longer moves (measured on the plant's pusher, not on
the commanded velocity the cell reports)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from control_worker.push.pusher_slider import rot_WS
from server.bus import Bus, BusConfig, free_endpoint
from server.protocol import (
    CELL_ESTOP,
    CellCommand,
    CellState,
    EstopReply,
    EstopRequest,
    alive_key,
    alive_selector,
    encode,
    key,
)
from sim.cell import CellRuntime, CellRuntimeConfig, make_driver
from sim.scene import Scene, make_brick
from sim.world import SimWorld, SimWorldConfig
from tests.contract.conftest import CellClient

STILL_M = 1e-4  # the pusher moves at most 0.1 mm after a confirmed stop


def _behind_face(world: SimWorld, oid: str) -> tuple[float, float]:
    """A point just behind the brick's −x face (in its own frame): placing there touches it."""
    o = world.scene[oid]
    x, y = float(o.X_WO[0, 3]), float(o.X_WO[1, 3])
    psi = math.atan2(o.X_WO[1, 0], o.X_WO[0, 0])
    p = np.array([x, y]) + rot_WS(psi) @ np.array([-o.size[0] / 2 - 0.0005, 0.0])
    return float(p[0]), float(p[1])


def _push_direction(world: SimWorld, oid: str) -> tuple[float, float]:
    o = world.scene[oid]
    psi = math.atan2(o.X_WO[1, 0], o.X_WO[0, 0])
    return math.cos(psi), math.sin(psi)


@pytest.mark.parametrize("physics", ["model", "mujoco"])
def test_stop_motion_flushes_the_actuation_delay_line(physics: str) -> None:
    w = SimWorld(
        Scene((make_brick("brick_0", (0.15, 0.0)),)),
        SimWorldConfig(delay_periods=3, physics=physics),
    )
    assert w.place_pusher((0.119, 0.0)) == "brick_0"
    for _ in range(10):
        w.command_pusher((0.02, 0.0))
        w.tick()
    w.stop_motion()
    p_stop = np.array(w.state().p_WP)
    for _ in range(6):  # the commands sent before the stop were still in the delay line
        w.command_pusher((0.0, 0.0))
        w.tick()
    assert np.linalg.norm(np.array(w.state().p_WP) - p_stop) <= STILL_M
    # the delay line keeps its length: a new command still runs d periods later
    w.command_pusher((0.02, 0.0))
    for _ in range(3):
        w.tick()
    assert np.linalg.norm(np.array(w.state().p_WP) - p_stop) <= STILL_M
    w.tick()
    assert np.linalg.norm(np.array(w.state().p_WP) - p_stop) > 5e-4


class SimCell:
    """A sim cell runtime on loopback with a test client; the pusher set against a brick."""

    def __init__(self, clock: str, physics: str = "model") -> None:
        self.cell = f"stop{clock}{physics}"
        self.endpoint = endpoint = free_endpoint()
        self.server_bus = Bus.open(BusConfig(listen=(endpoint,)))
        self.client_bus = Bus.open(BusConfig(connect=(endpoint,)))
        self.driver = make_driver(
            "sim", cell=self.cell, seed=2, options={"camera_rate_hz": 1.0, "physics": physics}
        )
        self.world: SimWorld = self.driver.world  # type: ignore[attr-defined]
        self.runtime = CellRuntime(
            self.driver,
            CellRuntimeConfig(cell=self.cell, clock=clock, watchdog_periods=5),  # type: ignore[arg-type]
            self.server_bus,
        )
        self.period = self.runtime.period_s
        self.stop = threading.Event()
        presence = self.client_bus.presence(alive_selector(self.cell, "cell"))
        self.thread = threading.Thread(target=self.runtime.run, args=(self.stop,), daemon=True)
        self.thread.start()
        assert presence.wait_for(self.cell, "cell", timeout_s=10.0)
        self.client = CellClient(self.client_bus, self.cell)
        self.client.wait_state()
        self.brick = self.world.scene.of_kind("brick")[0].id

    def place_on_brick(self) -> None:
        cid = self.client.send("place", p_WP=list(_behind_face(self.world, self.brick)))
        s = self.client.wait_state(lambda s: s.applied is not None and s.applied.cmd_id == cid)
        assert s.applied is not None and s.applied.reason == "contact", s.applied

    def push(self, periods: int, speed: float = 0.02) -> CellState:
        """Send a velocity every period (realtime) or per tick (lockstep), like the worker."""
        u = _push_direction(self.world, self.brick)
        s = self.client.wait_state()
        for _ in range(periods):
            cid = self.client.send("velocity", v_WP=[speed * u[0], speed * u[1]])
            s = self.client.wait_state(
                lambda s, c=cid: s.applied is not None and s.applied.cmd_id == c
            )
        assert s.contact and math.hypot(*s.v_WP) > 0
        return s

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.client_bus.close()
        self.server_bus.close()


@pytest.fixture(
    params=[
        ("lockstep", "model"),
        ("realtime", "model"),
        ("lockstep", "mujoco"),
        ("realtime", "mujoco"),
    ],
    ids=lambda p: "-".join(p),
)
def sim_cell(request: pytest.FixtureRequest) -> Iterator[SimCell]:
    c = SimCell(*request.param)
    yield c
    c.close()


def _travel_after(c: SimCell, s0: CellState, periods: int) -> float:
    """The pusher's largest distance from where it was in ``s0`` over the next ``periods``."""
    p0, t = np.array(s0.p_WP[:2]), s0.t_s
    worst = 0.0
    for _ in range(periods):
        if c.runtime.cfg.clock == "lockstep":
            c.client.send("velocity", v_WP=[0.02, 0.0])  # refused while latched, but time passes
        s = c.client.wait_state(lambda s, t=t: s.t_s > t)
        worst, t = max(worst, float(np.linalg.norm(np.array(s.p_WP[:2]) - p0))), s.t_s
    return worst


def test_a_confirmed_estop_latch_means_the_pusher_stopped(sim_cell: SimCell) -> None:
    c = sim_cell
    c.place_on_brick()
    c.push(12)
    reply = c.client_bus.request(
        key(c.cell, "cell", CELL_ESTOP), EstopRequest(source="test", reason="stop test"), EstopReply
    )
    assert reply.latched
    latched = c.client.wait_state(lambda s: s.estopped and s.t_s >= reply.t_s)
    assert latched.t_s - reply.t_s <= c.period + 1e-9
    travel = _travel_after(c, latched, 6)
    assert travel <= STILL_M, f"the pusher moved {travel * 1e3:.3f} mm after the latch"


def test_losing_the_control_worker_stops_the_pusher_on_the_truth() -> None:
    c = SimCell("realtime")
    try:
        tok = c.client_bus.declare_alive(alive_key(c.cell, "control", "stop-test-ctl"))
        time.sleep(0.3)
        c.place_on_brick()
        c.push(12)
        # commands still in flight when the worker goes: the stop must drop them too
        u = _push_direction(c.world, c.brick)
        for _ in range(3):
            c.client.send("velocity", v_WP=[0.02 * u[0], 0.02 * u[1]])
        tok.undeclare()
        stopped = c.client.wait_state(lambda s: s.stopped_reason == "control worker lost")
        travel = _travel_after(c, stopped, 6)
        assert travel <= STILL_M, f"the pusher moved {travel * 1e3:.3f} mm after the stop"
    finally:
        c.close()


def test_a_command_sent_before_a_stop_and_delivered_after_it_is_dropped() -> None:
    """A lost worker's last velocity commands can reach the cell after its stop (the bus
    delivers them late): they were sent before the stop, so they are void."""
    driver = make_driver("sim", cell="late", seed=2, options={"camera_rate_hz": 1.0})
    rt = CellRuntime(driver, CellRuntimeConfig(cell="late", clock="lockstep"), None)
    sent = time.time()
    late = CellCommand(
        cmd_id="late-1", valid_until_s=10.0, kind="velocity", v_WP=[0.02, 0.0], sent_wall_s=sent
    )
    rt.stop_motion("control worker lost")
    assert rt.handle_command(encode(late), received_wall_s=time.time() + 0.01) is None
    assert rt.counters["dropped"] == 1 and rt.counters["accepted"] == 0
    fresh = late.model_copy(update={"cmd_id": "fresh-1", "sent_wall_s": time.time() + 0.02})
    assert rt.handle_command(encode(fresh), received_wall_s=time.time() + 0.03) is not None
    assert rt.counters["accepted"] == 1


def test_the_orchestrator_backend_reads_the_latch_from_the_cell() -> None:
    from server.bus_backend import ZenohBackend
    from server.bus_io import estop

    c = SimCell("lockstep")
    backend = ZenohBackend(Bus.open(BusConfig(connect=(c.endpoint,))))
    try:
        assert backend.latches(None) == {c.cell: False}
        assert [r.latched for r in estop(c.client_bus, c.cell, "latch test")] == [True]
        assert backend.latches(None) == {c.cell: True}
        assert backend.latches([c.cell]) == {c.cell: True}
    finally:
        backend.close()
        c.close()

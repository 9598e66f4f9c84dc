"""A push over the bus: `ZenohPipelineIO` → control worker (PushSession, MPC) → cell, spawned
processes on loopback. The cell is the fake driver (a kinematic pusher dragging a box), so these
tests exercise the bus path and its safety behaviour, not the physics."""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import pytest

from server.bus import Bus, BusConfig, free_endpoint
from server.bus_io import ZenohPipelineIO, estop, release_estop
from server.cli.processes import (
    CellProcessConfig,
    ControlWorkerConfig,
    run_cell,
    run_control_worker,
)
from server.pipeline import AutoApprover, JobContext, run_job
from server.protocol import (
    CELL_STATE,
    CellState,
    JobState,
    Pose2D,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
    TelemetryMsg,
    decode,
    key,
)
from tests.bus_helpers import FAKE, TruthTracker, procs

PERIOD = 0.05  # the MPC's T_s (Table 4)


def _plan(length: float) -> PushPlanMsg:
    # The fake box (8 cm square) sits at the origin; push it along +x from its -x face.
    return PushPlanMsg(
        object_id="box_0",
        start=Pose2D(x=0.0, y=0.0, theta=0.0),
        target=Pose2D(x=length, y=0.0, theta=0.0),
        pusher_start_W=[-0.04, 0.0],
        waypoints_W=[[length, 0.0]],
        pusher_path_W=[[-0.04, 0.0], [length - 0.04, 0.0]],
        predicted=[],
        push_length_m=length,
        expected_duration_s=length / 0.005,
        size_m=[0.08, 0.08],
        success=True,
    )


class _Job:
    def __init__(self, io: ZenohPipelineIO, job_id: str) -> None:
        self.stop: str | None = None
        self.ctx = JobContext(
            job_id=job_id,
            cell=io.cell,
            approval="auto",
            emit=lambda *a: None,
            stop_reason=lambda: self.stop or io.stop_reason(job_id),
        )


class _Running:
    """A push executing in a thread; ``started`` is set by its first telemetry message."""

    def __init__(self, io: ZenohPipelineIO, job_id: str, length: float = 0.05) -> None:
        self.job = _Job(io, job_id)
        self.started = threading.Event()
        self.out: dict[str, Any] = {}
        plan = _plan(length)
        self.thread = threading.Thread(
            target=lambda: self.out.setdefault(
                "res", io.execute(self.job.ctx, plan, lambda t: self.started.set())
            )
        )
        self.thread.start()

    def result(self, timeout_s: float = 10.0) -> Any:
        self.thread.join(timeout_s)
        return self.out["res"]


@dataclass(frozen=True)
class _System:
    cell_proc: Any
    ctl: Any
    peer: BusConfig
    io: ZenohPipelineIO


def _system(
    clock: str,
    ps: Any,
    bus: Bus,
    hub: str,
    cell: str,
    stale_after_s: float | None = None,
) -> _System:
    """A cell and a control worker on the hub, and the orchestrator's IO once both are seen."""
    peer = BusConfig(connect=(hub,))
    cell_proc = ps.start(
        run_cell, CellProcessConfig(cell=cell, bus=peer, driver=FAKE, clock=clock, period_s=PERIOD)
    )  # type: ignore[arg-type]
    ctl = ps.start(run_control_worker, ControlWorkerConfig(cell=cell, bus=peer))
    io = ZenohPipelineIO(bus, cell)
    assert io.presence.wait_for(cell, "control", timeout_s=30) and io.presence.wait_for(
        cell, "cell", timeout_s=30
    )
    # the fake cell has no images: the test stands in for perception
    TruthTracker(bus, cell, stale_after_s=stale_after_s)
    return _System(cell_proc, ctl, peer, io)


@pytest.fixture
def hub():
    ep = free_endpoint()
    bus = Bus.open(BusConfig(listen=(ep,)))
    yield bus, ep
    bus.close()


def test_lockstep_push_runs_the_mpc_over_the_bus(hub) -> None:
    bus, ep = hub
    cell = "pl0"
    with procs() as ps:
        io = _system("lockstep", ps, bus, ep, cell).io
        tel: list[TelemetryMsg] = []
        job = _Job(io, "push-1")
        res = io.execute(job.ctx, _plan(0.03), tel.append)
        assert res.success, res.reason
        assert res.final is not None and abs(res.final.x - 0.03) < 0.012
        # one telemetry message per control period, in order, with the MPC's figures
        assert len(tel) >= 0.03 / 0.005 / PERIOD * 0.8
        assert [t.seq for t in tel] == sorted(t.seq for t in tel)
        assert all(abs(b.t_s - a.t_s - PERIOD) < 1e-6 for a, b in pairwise(tel))
        assert all(t.mode in ("ST", "SL", "SR") and t.solve_ms >= 0 for t in tel)
        assert any(v is not None for t in tel for v in t.costs.values())
        # a second job on the same worker (it is free again)
        res2 = io.execute(_Job(io, "push-2").ctx, _plan(0.01), lambda t: None)
        assert res2.job_id == "push-2"
        io.close()


def test_sigkill_during_a_realtime_push_stops_the_cell_and_fails_the_job(hub) -> None:
    bus, ep = hub
    cell = "pk0"
    with procs() as ps:
        system = _system("realtime", ps, bus, ep, cell)
        ctl, peer, io = system.ctl, system.peer, system.io
        states = bus.inbox()
        bus.subscribe(key(cell, "cell", CELL_STATE), states, "s")
        first = threading.Event()
        out: dict[str, Any] = {}
        job = _Job(io, "kill-1")

        class _IO(ZenohPipelineIO):  # the real bus execution; perceive/plan given (no camera here)
            def perceive(self, ctx):  # noqa: ANN001, ANN202
                return SceneEstimateMsg(cell=cell, stamp_s=0.0, objects=[], success=True)

            def plan(self, ctx, scene, spec, pushes_done):  # noqa: ANN001, ANN202
                return _plan(0.05)

        job_io = _IO(bus, cell)
        job.ctx.stop_reason = lambda: job_io.stop_reason("kill-1")  # as the orchestrator chains it
        job.ctx.emit = lambda state, msg, data: first.set() if "telemetry" in data else None

        def run() -> None:
            out["outcome"] = run_job(
                job.ctx, PushJobSpec(object_id="box_0"), job_io, AutoApprover()
            )
            out["t_end"] = time.monotonic()

        th = threading.Thread(target=run)
        th.start()
        assert first.wait(20), "the push never started"
        time.sleep(0.5)  # mid-push
        ps.kill(ctl)
        t_kill = time.monotonic()
        th.join(10)
        outcome = out["outcome"]
        assert outcome.state == JobState.failed and outcome.reason == "control worker lost", outcome
        assert out["t_end"] - t_kill < 2.0
        job_io.close()
        # the cell stopped the pusher on its own (liveliness / watchdog)
        stopped = None
        while time.monotonic() - t_kill < 3.0:
            item = states.get(timeout=0.1)
            if item is None:
                continue
            s = decode(CellState, item.payload)
            if s.v_WP == [0.0, 0.0] and (
                s.stopped_reason == "control worker lost" or s.stopped_reason.startswith("watchdog")
            ):
                stopped = s
                break
        assert stopped is not None, "the cell kept moving"
        # a restarted worker serves the next job
        ps.start(run_control_worker, ControlWorkerConfig(cell=cell, bus=peer))
        assert io.presence.wait_for(cell, "control", timeout_s=30)
        res2 = io.execute(_Job(io, "kill-2").ctx, _plan(0.01), lambda t: None)
        assert res2.job_id == "kill-2" and res2.success, res2.reason
        io.close()


def test_estop_during_a_push_latches_the_cell_and_ends_the_execution(hub) -> None:
    bus, ep = hub
    cell = "pe0"
    with procs() as ps:
        io = _system("lockstep", ps, bus, ep, cell).io
        run = _Running(io, "es-1")
        assert run.started.wait(20)
        replies = estop(bus, cell, "test")
        run.job.stop = "estop: test"
        assert [r.latched for r in replies] == [True] and replies[0].v_WP == [0.0, 0.0]
        res = run.result()
        assert not res.success and res.reason.startswith("estop")
        assert [r.latched for r in release_estop(bus, cell, source="test")] == [False]
        io.close()


def test_busy_worker_refuses_a_second_execution(hub) -> None:
    bus, ep = hub
    cell = "pb0"
    with procs() as ps:
        io = _system("realtime", ps, bus, ep, cell).io
        run = _Running(io, "b-1")
        assert run.started.wait(20)
        with pytest.raises(RuntimeError, match="busy with job b-1"):
            io.execute(_Job(io, "b-2").ctx, _plan(0.01), lambda t: None)
        run.job.stop = "cancelled by the operator"
        assert run.result().reason == "cancelled by the operator"
        io.close()


def test_losing_the_cell_mid_push_ends_the_execution_with_cell_lost(hub) -> None:
    bus, ep = hub
    cell = "pc0"
    with procs() as ps:
        system = _system("realtime", ps, bus, ep, cell)
        cell_proc, io = system.cell_proc, system.io
        run = _Running(io, "cl-1")
        assert run.started.wait(20)
        ps.kill(cell_proc)
        t_kill = time.monotonic()
        res = run.result()
        assert not res.success and res.reason.startswith("cell lost"), res.reason
        assert time.monotonic() - t_kill < 5.0
        io.close()


def test_a_lockstep_cell_that_stalls_is_waited_for_and_one_that_dies_is_lost(hub) -> None:
    """Lockstep has no real-time deadline: a cell frozen for 3 s (a loaded host; SIGSTOP here)
    is waited for (the worker's 2 s wait before ended such a push "no fresh state"); a cell
    killed mid-push still ends the push "cell lost" within a second of its token going."""
    bus, ep = hub
    with procs() as ps:
        system = _system("lockstep", ps, bus, ep, "ps0")
        run = _Running(system.io, "stall-1", length=0.02)
        assert run.started.wait(20)
        os.kill(system.cell_proc.pid, signal.SIGSTOP)
        time.sleep(3.0)
        os.kill(system.cell_proc.pid, signal.SIGCONT)
        res = run.result(timeout_s=60)
        assert "cell lost" not in res.reason, res.reason
        system.io.close()
    with procs() as ps:
        system = _system("lockstep", ps, bus, ep, "ps1")
        run = _Running(system.io, "stall-2", length=0.05)
        assert run.started.wait(20)
        ps.kill(system.cell_proc)
        res = run.result(timeout_s=30)
        assert not res.success and res.reason.startswith("cell lost"), res.reason
        system.io.close()


def test_a_stale_slider_track_stops_the_push_with_slider_track_lost(hub) -> None:
    bus, ep = hub
    cell = "pt0"
    with procs() as ps:
        # In lockstep each tick past the stale point waits the worker's track wait (5 s) before
        # it uses the older track (the cell's lockstep watchdog outlasts that wait).
        io = _system("lockstep", ps, bus, ep, cell, stale_after_s=0.3).io
        tel: list[TelemetryMsg] = []
        res = io.execute(_Job(io, "stale-1").ctx, _plan(0.05), tel.append)
        assert not res.success, res.reason
        # the push ran past the stale point and stopped on the track's age (4 periods), not on
        # a track that merely came late
        assert res.reason == "slider track lost: newest estimate 0.250 s old (> 0.200 s)"
        assert max(t.t_s for t in tel) > 0.3
        io.close()

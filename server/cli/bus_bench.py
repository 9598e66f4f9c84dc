"""``pushpick bench bus``: what the bus costs during a push.

Two runs of the same push job (perceive → plan → execute, auto-approved, through
``server.pipeline.run_job`` and ``ZenohPipelineIO``), each with a cell, a control worker and a
perception worker spawned as separate processes on loopback:

1. a ``realtime`` cell: every velocity command of the push is stamped by the control worker when
   sent and by the cell when its callback receives it (same host, same wall clock); the figure is
   the median and p99 of that command-to-cell latency at the control rate (1 / period);
2. a ``lockstep`` cell: the cell advances only when the tick's command arrives, so the push runs
   as fast as the loop (MPC solve + bus round trip + plant step) allows; the figure is simulated
   seconds per wall second over the execution.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from typing import Any

import numpy as np

from server.cli._common import CliError, emit_json, info


class Embedded:
    """A hub session (this process) plus a cell and both workers spawned as peers of it."""

    def __init__(self, cell: str, driver: str, clock: str, seed: int) -> None:
        from server.bus import Bus, BusConfig, free_endpoint
        from server.cli import processes as pr

        hub = free_endpoint()
        self.bus = Bus.open(BusConfig(listen=(hub,)))
        peer = BusConfig(connect=(hub,))
        ctx = mp.get_context("spawn")
        self.procs = [
            ctx.Process(
                target=pr.run_cell,
                args=(
                    pr.CellProcessConfig(
                        cell=cell,
                        bus=peer,
                        driver=driver,
                        clock=clock,  # type: ignore[arg-type]
                        seed=seed,
                    ),
                ),
                daemon=False,
            ),  # type: ignore[arg-type]
            ctx.Process(
                target=pr.run_control_worker,
                args=(pr.ControlWorkerConfig(cell=cell, bus=peer),),
                daemon=False,
            ),
            ctx.Process(
                target=pr.run_perception_worker,
                args=(pr.PerceptionWorkerConfig(cell=cell, bus=peer),),
                daemon=False,
            ),
        ]
        for p in self.procs:
            p.start()
        from server.protocol import alive_selector

        presence = self.bus.presence(alive_selector(cell, "*"))
        for role in ("cell", "control", "perception"):
            if not presence.wait_for(cell, role, timeout_s=120.0):
                self.close()
                raise CliError(f"the {role} process of {cell} did not start")

    def close(self) -> None:
        for p in self.procs:
            if p.is_alive():
                p.terminate()
        for p in self.procs:
            p.join(10)
            if p.is_alive():
                p.kill()
        self.bus.close()


def push_job(bus: Any, cell: str, push_length_m: float, on_telemetry: Any = None) -> dict[str, Any]:
    """Run one push job of the first box the perception worker sees; what the cell applied."""
    from server.bus_io import ZenohPipelineIO
    from server.pipeline import ApproveAll, JobContext, run_job
    from server.protocol import (
        CELL_STATE,
        CellState,
        JobState,
        PushJobSpec,
        PushTarget,
        decode,
        key,
    )

    io = ZenohPipelineIO(bus, cell)
    job = f"bench-{time.time_ns()}"
    ctx = JobContext(
        job_id=job,
        cell=cell,
        approval="auto",
        emit=lambda s, m, d: None,
        stop_reason=lambda: io.stop_reason(job),
    )
    scene = io.perceive(ctx)
    boxes = [o for o in scene.objects if o.success and o.kind != "apple"]
    if not boxes:
        raise CliError(f"the perception worker found no box to push in {cell}: {scene.reason}")
    box = boxes[0]
    x, y = box.X_WO.p[0], box.X_WO.p[1]
    spec = PushJobSpec(object_id=box.id, target=PushTarget(x=x + push_length_m, y=y))
    inbox = bus.inbox()
    bus.subscribe(key(cell, "cell", CELL_STATE), inbox, "state")
    telemetry_wall: list[tuple[float, float]] = []

    def emit(state: JobState, msg: str, data: dict) -> None:
        t = data.get("telemetry")
        if t is not None:
            telemetry_wall.append((time.monotonic(), float(t["t_s"])))
            if on_telemetry is not None:
                on_telemetry(t)

    ctx = JobContext(
        job_id=job, cell=cell, approval="auto", emit=emit, stop_reason=lambda: io.stop_reason(job)
    )
    outcome = run_job(ctx, spec, io, ApproveAll())
    latencies, seen = [], set()
    for item in inbox.drain():
        s = decode(CellState, item.payload)
        a = s.applied
        if a is not None and a.kind == "velocity" and a.cmd_id not in seen and a.sent_wall_s > 0:
            seen.add(a.cmd_id)
            latencies.append((a.received_wall_s - a.sent_wall_s) * 1e3)
    io.close()
    return {
        "state": str(outcome.state),
        "reason": outcome.reason,
        "object": box.id,
        "latencies_ms": latencies,
        "telemetry_wall": telemetry_wall,
    }


def measure_kill(emb: Embedded, cell: str, push_length_m: float) -> dict[str, Any]:
    """SIGKILL the control worker 1 s into a push: when the job ends, when the cell stops."""
    import os
    import signal
    import threading

    from server.protocol import CELL_STATE, CellState, decode, key

    states = emb.bus.inbox()
    emb.bus.subscribe(key(cell, "cell", CELL_STATE), states, "state")
    started = threading.Event()
    out: dict[str, Any] = {}

    def job() -> None:
        out["job"] = push_job(emb.bus, cell, push_length_m, on_telemetry=lambda t: started.set())
        out["t_end"] = time.time()

    th = threading.Thread(target=job, daemon=True)
    th.start()
    if not started.wait(120.0):
        th.join(60.0)
        return {"error": "the push never started", "job_reason": out.get("job", {}).get("reason")}
    time.sleep(1.0)
    t_kill = time.time()
    pid = emb.procs[1].pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    th.join(30.0)
    stop_s = None
    reason = ""
    deadline = time.time() + 5.0  # the cell may see the loss after the orchestrator side did
    while stop_s is None and time.time() < deadline:
        item = states.get(timeout=0.1)
        if item is None:
            continue
        st = decode(CellState, item.payload)
        if st.stamp_wall_s >= t_kill and st.v_WP == [0.0, 0.0] and st.stopped_reason:
            stop_s, reason = st.stamp_wall_s - t_kill, st.stopped_reason
    return {
        "job_reason": out.get("job", {}).get("reason"),
        "job_end_after_kill_s": out["t_end"] - t_kill if "t_end" in out else None,
        "cell_stopped_after_kill_s": stop_s,
        "cell_stop_reason": reason,
    }


def run_bench(args: argparse.Namespace) -> int:
    """``pushpick bench bus``: command-to-cell latency (realtime) and lockstep push speed."""
    from server.protocol import CELL_INFO, CellInfo, key

    if not 0 < args.push_length <= 0.5:
        raise CliError("--push-length must be in (0, 0.5] m")
    out: dict[str, Any] = {
        "driver": args.driver,
        "seed": args.seed,
        "push_length_m": args.push_length,
    }
    for clock in ("realtime", "lockstep"):
        info(f"bench bus: {clock} cell, spawning cell + workers …")
        emb = Embedded("bench0", args.driver, clock, args.seed)
        try:
            cinfo = emb.bus.request(
                key("bench0", "cell", CELL_INFO), None, CellInfo, timeout_s=10.0
            )
            info(f"bench bus: {clock}: push job …")
            r = push_job(emb.bus, "bench0", args.push_length)
        finally:
            emb.close()
        kill = None
        if clock == "realtime":  # on a fresh cell: the same scene, the same (free) push
            info("bench bus: realtime: SIGKILL of the control worker during a push …")
            emb = Embedded("bench1", args.driver, clock, args.seed)
            try:
                kill = measure_kill(emb, "bench1", args.push_length)
            finally:
                emb.close()
        tw = r["telemetry_wall"]
        run: dict[str, Any] = {
            "job_state": r["state"],
            "job_reason": r["reason"],
            "period_s": cinfo.period_s,
        }
        if clock == "realtime":
            lat = r["latencies_ms"]
            run.update(
                {
                    "control_rate_hz": 1.0 / cinfo.period_s,
                    "commands": len(lat),
                    "cmd_to_cell_latency_ms_median": float(np.median(lat)) if lat else None,
                    "cmd_to_cell_latency_ms_p99": float(np.percentile(lat, 99)) if lat else None,
                    "cmd_to_cell_latency_ms_max": max(lat) if lat else None,
                    "sigkill_of_the_control_worker": kill,
                }
            )
        else:
            if len(tw) >= 2:
                wall = tw[-1][0] - tw[0][0]
                sim = tw[-1][1] - tw[0][1]
                run.update(
                    {
                        "periods": len(tw),
                        "sim_s": sim,
                        "wall_s": wall,
                        "sim_s_per_wall_s": sim / wall if wall > 0 else None,
                    }
                )
            else:
                run.update({"periods": len(tw), "sim_s_per_wall_s": None})
        out[clock] = run
    if args.json:
        emit_json(out)
    else:
        rt, ls = out["realtime"], out["lockstep"]
        print(
            f"command→cell latency at {rt.get('control_rate_hz', 0):.0f} Hz:"
            f" median {rt.get('cmd_to_cell_latency_ms_median')} ms, "
            f"p99 {rt.get('cmd_to_cell_latency_ms_p99')} ms ({rt.get('commands')} commands); "
            f"lockstep push: {ls.get('sim_s_per_wall_s')} simulated s per wall s"
        )
    return 0

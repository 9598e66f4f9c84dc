"""``ZenohPipelineIO``: the pipeline's ``PipelineIO`` over the bus (perception, control workers).

The orchestrator runs ``server.pipeline.run_job`` with one of these per cell. Every step is a
query to a worker; an execution is a query answered at once (accepted or refused) followed by
``control/telemetry`` every period and one ``control/result``. While it waits, ``execute``
watches three things, each of which ends the wait early:

- the job's ``ctx.stop_reason()`` (cancel, e-stop): it asks the worker to stop, then returns
  the worker's result (or a failed one with the stop reason if none comes);
- the liveliness token of the control worker running the job: when it disappears the job's
  reason is ``control worker lost`` (the cell's own watchdog and liveliness watch stop the
  motion; nothing here has to reach the cell);
- a deadline (the plan's expected duration with a margin).

``stop_reason(job_id)`` reports a lost worker so the orchestrator can chain it into the job's
``JobContext.stop_reason``: the pipeline then ends the job ``failed`` with exactly that reason.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from server.bus import Bus, BusError, Presence
from server.pipeline import JobContext
from server.protocol import (
    CELL_ESTOP,
    CONTROL_EXECUTE,
    CONTROL_PLAN,
    CONTROL_RESULT,
    CONTROL_STOP,
    CONTROL_TELEMETRY,
    ESTOP_ALL,
    PERCEPTION_ESTIMATE,
    AssembleJobSpec,
    AssemblyPlanMsg,
    EstimateRequest,
    EstopReleaseRequest,
    EstopReply,
    EstopRequest,
    ExecResultMsg,
    ExecuteAck,
    ExecuteRequest,
    GraspPlanMsg,
    PickJobSpec,
    PickPlanMsg,
    PlanReply,
    PlanRequest,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
    StopRequest,
    TelemetryMsg,
    alive_key,
    alive_selector,
    decode,
    estop_key,
    estop_release_key,
    key,
)

log = logging.getLogger("pushpick.bus_io")

WORKER_LOST = "{role} worker lost"


class ZenohPipelineIO:
    """``PipelineIO`` for one cell over Zenoh. Thread-safe for one job at a time per instance
    is not required: every call keeps its own subscriptions."""

    def __init__(
        self,
        session: Any,
        cell: str,
        perceive_timeout_s: float = 60.0,
        plan_timeout_s: float = 120.0,
        exec_margin_s: float = 30.0,
        stop_wait_s: float = 2.0,
    ) -> None:
        self.bus = session if isinstance(session, Bus) else Bus(session)
        self.cell = cell
        self.perceive_timeout_s = perceive_timeout_s
        self.plan_timeout_s = plan_timeout_s
        self.exec_margin_s = exec_margin_s
        self.stop_wait_s = stop_wait_s
        self.presence: Presence = Presence(self.bus.session, alive_selector(cell, "*"))
        self._lost: dict[str, str] = {}
        self._lock = threading.Lock()

    def close(self) -> None:
        self.presence.close()

    # -- what the orchestrator chains into JobContext.stop_reason -------------------------------
    def stop_reason(self, job_id: str) -> str | None:
        """``"control worker lost"`` (or perception) when a worker died during this job."""
        with self._lock:
            return self._lost.get(job_id)

    def _require(self, role: str, wait_s: float = 2.0) -> None:
        # A fresh liveliness subscriber replays the current tokens within milliseconds: wait a
        # little rather than fail a job that was submitted right after start-up.
        if not self.presence.wait_for(self.cell, role, timeout_s=wait_s):
            raise BusError(f"no {role} worker alive for cell {self.cell}")

    # -- PipelineIO ------------------------------------------------------------------------------
    def perceive(self, ctx: JobContext) -> SceneEstimateMsg:
        self._require("perception")
        return self.bus.request(
            key(self.cell, "perception", PERCEPTION_ESTIMATE),
            EstimateRequest(job_id=ctx.job_id),
            SceneEstimateMsg,
            timeout_s=self.perceive_timeout_s,
        )

    def plan(
        self, ctx: JobContext, scene: SceneEstimateMsg | None, spec: Any, pushes_done: int
    ) -> PickPlanMsg | PushPlanMsg | AssemblyPlanMsg:
        self._require("control")
        reply = self.bus.request(
            key(self.cell, "control", CONTROL_PLAN),
            PlanRequest(job_id=ctx.job_id, spec=spec, scene=scene, pushes_done=pushes_done),
            PlanReply,
            timeout_s=self.plan_timeout_s,
        )
        want = (
            "pick"
            if isinstance(spec, PickJobSpec)
            else "push"
            if isinstance(spec, PushJobSpec)
            else "assembly"
        )
        assert isinstance(spec, PickJobSpec | PushJobSpec | AssembleJobSpec)
        plan = getattr(reply, want)
        if plan is None:
            raise RuntimeError(reply.reason or f"the control worker returned no {want} plan")
        return plan

    def execute(
        self,
        ctx: JobContext,
        plan: PushPlanMsg | GraspPlanMsg | AssemblyPlanMsg,
        on_telemetry: Callable[[TelemetryMsg], None],
    ) -> ExecResultMsg:
        req = ExecuteRequest(
            job_id=ctx.job_id,
            push=plan if isinstance(plan, PushPlanMsg) else None,
            grasp=plan if isinstance(plan, GraspPlanMsg) else None,
            assembly=plan if isinstance(plan, AssemblyPlanMsg) else None,
        )
        expected = plan.expected_duration_s if isinstance(plan, PushPlanMsg) else 60.0
        inbox = self.bus.inbox()
        subs = [
            self.bus.subscribe(key(self.cell, "control", CONTROL_TELEMETRY), inbox, "telemetry"),
            self.bus.subscribe(key(self.cell, "control", CONTROL_RESULT), inbox, "result"),
        ]
        try:
            self._require("control")
            ack = self.bus.request(
                key(self.cell, "control", CONTROL_EXECUTE), req, ExecuteAck, timeout_s=10.0
            )
            if not ack.accepted:
                raise RuntimeError(f"the control worker refused: {ack.reason}")
            return self._wait(
                ctx, ack, inbox, on_telemetry, time.monotonic() + 4 * expected + self.exec_margin_s
            )
        finally:
            for s in subs:
                self.bus.undeclare(s)

    def _wait(
        self,
        ctx: JobContext,
        ack: ExecuteAck,
        inbox: Any,
        on_telemetry: Callable[[TelemetryMsg], None],
        deadline: float,
    ) -> ExecResultMsg:
        started = time.monotonic()
        worker = alive_key(self.cell, "control", ack.worker) if ack.worker else None
        stop_sent: float | None = None
        reason_for_stop = ""
        while True:
            item = inbox.get(timeout=0.05)
            if item is not None:
                if item.tag == "telemetry":
                    try:
                        t = decode(TelemetryMsg, item.payload)
                    except ValueError:
                        continue
                    if t.job_id == ctx.job_id:
                        on_telemetry(t)
                else:
                    try:
                        r = decode(ExecResultMsg, item.payload)
                    except ValueError:
                        continue
                    if r.job_id == ctx.job_id:
                        return r
                continue
            now = time.monotonic()
            alive = {
                f"pushpick/alive/{c}/{role}/{i}"
                for c, role, i in self.presence.alive(self.cell, "control")
            }
            if (worker is not None and worker not in alive) or (worker is None and not alive):
                reason = WORKER_LOST.format(role="control")
                with self._lock:
                    self._lost[ctx.job_id] = reason
                log.warning("job %s: %s", ctx.job_id, reason)
                # The orchestrator sees the same liveliness DELETE; give its stop reason a moment
                # to land so the pipeline ends the job with that reason, not a wrapped one.
                grace = time.monotonic() + 0.5
                while ctx.stop_reason() is None and time.monotonic() < grace:
                    time.sleep(0.02)
                return ExecResultMsg(
                    job_id=ctx.job_id, success=False, reason=reason, duration_s=now - started
                )
            if stop_sent is None:
                why = ctx.stop_reason()
                if why:
                    reason_for_stop = why
                    stop_sent = now
                    self.stop(ctx, why)
                elif now > deadline:
                    reason_for_stop = "execution timed out"
                    stop_sent = now
                    self.stop(ctx, reason_for_stop)
            elif now - stop_sent > self.stop_wait_s:
                return ExecResultMsg(
                    job_id=ctx.job_id,
                    success=False,
                    reason=reason_for_stop,
                    duration_s=now - started,
                )

    def stop(self, ctx: JobContext, reason: str) -> None:
        """Ask the control worker to stop whatever it runs for this job (best effort)."""
        try:
            self.bus.request(
                key(self.cell, "control", CONTROL_STOP),
                StopRequest(job_id=ctx.job_id, reason=reason),
                ExecuteAck,
                timeout_s=1.0,
            )
        except BusError as exc:
            log.info("job %s: stop not acknowledged: %s", ctx.job_id, exc)


# ---------------------------------------------------------------------------------------------
# E-stop for the orchestrator (POST /estop, /estop/release)
# ---------------------------------------------------------------------------------------------


def estop(
    bus: Bus, cell: str | None, reason: str, source: str = "orchestrator", timeout_s: float = 2.0
) -> list[EstopReply]:
    """Latch the e-stop of ``cell`` (None: every cell): broadcast, then ask each cell to confirm.

    Returns the confirmations (cells answer only once motion is latched off)."""
    msg = EstopRequest(source=source, reason=reason)
    bus.put(ESTOP_ALL if cell is None else estop_key(cell), msg)
    return bus.request_all(
        key(cell or "*", "cell", CELL_ESTOP), msg, EstopReply, timeout_s=timeout_s
    )


def release_estop(
    bus: Bus, cell: str | None, source: str, reason: str = "", timeout_s: float = 2.0
) -> list[EstopReply]:
    """Release the e-stop latch; each cell logs this bus's subject (its user) and ``source``.

    The subject travels as the last chunk of the key (``…/cell/estop/release/<user>``) and in
    the message; on an authenticated bus the router lets each user query only its own chunk,
    and only the orchestrator and the dashboard at all (``server/bus_security.py``), so a cell
    never sees a release from anyone else, nor one under someone else's name."""
    subject = getattr(bus, "subject", "unauthenticated")
    return bus.request_all(
        estop_release_key(cell or "*", subject),
        EstopReleaseRequest(source=source, reason=reason, subject=subject),
        EstopReply,
        timeout_s=timeout_s,
    )

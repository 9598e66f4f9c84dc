"""The orchestrator: runs every job's ``server.pipeline.run_job`` in its own thread.

One FIFO queue and one runner thread per cell (a cell is one robot: its jobs run one after the
other); each job runs in a thread of its own started by that runner. The orchestrator gives
the pipeline
- an ``emit`` that writes the job's state changes to the store (one event each), streams them
  to SSE listeners and records them to the job's MCAP file; telemetry periods are streamed,
  recorded and measured but not stored as events (they would be thousands per push);
- a ``stop_reason`` fed by cancel, e-stop and the loss of a worker the cell depends on;
- an approver: ``AutoApprover`` or ``OperatorApprover``, which blocks until
  ``POST /jobs/{id}/approve|reject`` (or a stop) decides; an ``auto`` job whose plan is flagged
  waits for an operator too (``flagged_auto = "wait"``) or fails (``"fail"``), and approving a
  flagged plan takes an explicit override and a named operator (``X-Operator``);
- the cell's ``PipelineIO`` from a ``Backend`` (``ZenohBackend`` over the bus; tests give a
  fake), wrapped so that scene estimates, plans and results are recorded and cached.

Everything that reaches hardware goes through the backend; the orchestrator never talks to a
cell except for the e-stop and its release.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from pydantic import BaseModel, ValidationError

from server.logs import job_context
from server.metrics import Metrics
from server.pipeline import (
    AutoApprover,
    Decision,
    JobContext,
    PipelineIO,
    classify_stop,
    run_job,
)
from server.protocol import (
    TERMINAL_STATES,
    CellCommand,
    ExecResultMsg,
    JobEvent,
    JobRequest,
    JobState,
    SceneEstimateMsg,
    TelemetryMsg,
)
from server.recorder import JobRecorder, repair
from server.store import RESTART_REASON, EventRecord, JobRecord, JobStore

log = logging.getLogger("pushpick.orchestrator")

# Roles a cell's jobs depend on; losing one of them stops the cell's running job.
DEPENDS_ON = ("cell", "control", "perception")
_PROGRESS_EVERY_S = 0.5
# Why a job that was executing when its orchestrator died ends (its worker's lease lapsed).
ORCHESTRATOR_LOST = "orchestrator lost"  # progress written to the store at most this often per job


class Conflict(Exception):
    """The request is not allowed in the job's (or cell's) current state: HTTP 409."""


class UnknownCell(LookupError):
    """A cell that is neither configured nor alive on the bus: HTTP 404."""


def request_problem(request: dict[str, Any]) -> str | None:
    """Why a stored request no longer validates as a ``JobRequest`` (None: it does).

    Rows written before the models refused NaN hold a null where a number belongs; such a job
    can neither run nor be shown as it was submitted.
    """
    try:
        JobRequest.model_validate(request)
    except ValidationError as exc:
        errs = exc.errors(include_url=False, include_input=False)
        where = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errs[:3])
        return f"stored request does not validate ({where})"
    return None


class Backend(Protocol):
    """What the orchestrator needs from the world: IO per cell, e-stop, presence."""

    def io(self, cell: str) -> PipelineIO: ...

    def estop(self, cell: str | None, reason: str) -> dict[str, bool]:
        """Latch motion off in ``cell`` (None: every cell); {cell: confirmed}."""
        ...

    def release(self, cell: str | None, source: str) -> dict[str, bool]: ...

    def latches(self, cells: list[str] | None) -> dict[str, bool]:
        """Each answering cell's own e-stop latch (``cells`` None: every cell); {cell: latched}."""
        ...

    def workers(self) -> list[dict[str, Any]]:
        """Live processes: dicts with cell, role, id (and whatever health the backend knows)."""
        ...

    def lost(self) -> list[tuple[str, str, str]]:
        """(cell, role, id) of processes gone since the last call."""
        ...

    def estimate(self, cell: str) -> SceneEstimateMsg:
        """A fresh scene estimate of ``cell`` outside any job (raises when nobody answers)."""
        ...

    def camera_rgb(self, cell: str) -> Any | None:
        """One RGB frame (H×W×3 uint8) of the cell's camera for the recording, or None."""
        ...

    def watch_commands(
        self, cell: str, sink: Callable[[dict[str, Any]], None]
    ) -> Callable[[], None]:
        """Call ``sink`` with every command the cell receives.

        Until the returned function is called.
        """
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class OrchestratorSettings:
    recordings_dir: Path | None  # None: no recording
    max_image_width: int = 320
    approval_timeout_s: float = 0.0  # 0: wait forever
    flagged_auto: str = "wait"  # an auto job's flagged plan: "wait" for an operator, or "fail"
    cells: tuple[str, ...] = ()  # configured cells; a live cell on the bus is known too


class _Control:
    """Per-job stop reason and operator decision, shared by the API threads and the job thread."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._stop: str | None = None
        self._round = 0  # one per awaiting_approval
        self._decided: dict[int, Decision] = {}
        self.flag: str | None = None  # the flag of the plan an operator is asked about now

    def stop(self, reason: str) -> None:
        with self._cv:
            if self._stop is None:
                self._stop = reason
            self._cv.notify_all()

    def stop_reason(self) -> str | None:
        return self._stop

    def new_round(self, flag: str | None) -> None:
        """A plan awaits approval; ``flag`` is why it failed its checks (None: it passed)."""
        with self._cv:
            self._round += 1
            self.flag = flag

    def decide(self, decision: Decision) -> bool:
        """Record the operator's decision for the approval now pending; False if taken already."""
        with self._cv:
            if self._round in self._decided:
                return False
            self._decided[self._round] = decision
            self._cv.notify_all()
            return True

    def wait(self, timeout_s: float) -> Decision:
        deadline = None if timeout_s <= 0 else time.monotonic() + timeout_s
        with self._cv:
            while True:
                if self._stop is not None:
                    # A cancel is the operator's "cancel". Any other stop (e-stop, worker lost,
                    # shutdown) must end the job as that stop classifies: answering "approve"
                    # lets the pipeline's check_stop, which follows every approval before
                    # anything executes, end it with the right state and reason.
                    return (
                        "cancel" if classify_stop(self._stop) == JobState.cancelled else "approve"
                    )
                got = self._decided.get(self._round)
                if got is not None:
                    return got
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    self._stop = f"cancelled: no operator decision within {timeout_s:g} s"
                    return "cancel"
                self._cv.wait(0.5 if left is None else min(left, 0.5))


class OperatorApprover:
    """Blocks the job thread until an operator approves, rejects or a stop arrives."""

    def __init__(self, control: _Control, timeout_s: float) -> None:
        self._control = control
        self._timeout = timeout_s

    def decide(self, ctx: JobContext, plan: BaseModel) -> Decision:
        return self._control.wait(self._timeout)


class _ObservedIO:
    """Wraps a cell's PipelineIO: records and caches what passes, changes nothing."""

    def __init__(
        self, inner: PipelineIO, orch: Orchestrator, job_id: str, cell: str, rec: JobRecorder | None
    ) -> None:
        self._inner = inner
        self._orch = orch
        self._job = job_id
        self._cell = cell
        self._rec = rec

    def perceive(self, ctx: JobContext) -> SceneEstimateMsg:
        scene = self._inner.perceive(ctx)
        if isinstance(scene, SceneEstimateMsg):
            self._orch._scenes[self._cell] = scene
            if self._rec is not None:
                self._rec.log("/perception/estimate", scene, scene.stamp_s)
                self._orch._record_frame(self._cell, self._rec)
        return scene

    def plan(self, ctx: JobContext, scene: Any, spec: Any, pushes_done: int) -> Any:
        plan = self._inner.plan(ctx, scene, spec, pushes_done)
        if isinstance(plan, BaseModel):
            self._orch.store.set_plan(self._job, plan.model_dump(mode="json", by_alias=True))
            if self._rec is not None:
                kind = (
                    type(plan).__name__.removesuffix("Msg").removesuffix("Plan").lower() or "plan"
                )
                self._rec.log(f"/plan/{kind}", plan)
        return plan

    def execute(
        self, ctx: JobContext, plan: Any, on_telemetry: Callable[[TelemetryMsg], None]
    ) -> ExecResultMsg:
        rec = self._rec
        stop_watch = None
        if rec is not None:
            stop_watch = self._orch.backend.watch_commands(
                self._cell,
                lambda c: rec.log_dict("/cell/cmd", CellCommand, c),
            )
        try:
            result = self._inner.execute(ctx, plan, on_telemetry)
        finally:
            if stop_watch is not None:
                stop_watch()
        if isinstance(result, ExecResultMsg) and self._rec is not None:
            self._rec.log("/control/result", result)
        return result

    def stop(self, ctx: JobContext, reason: str) -> None:
        self._inner.stop(ctx, reason)


class _Listener:
    """One SSE client: an asyncio queue fed from job threads through its loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.queue: asyncio.Queue[tuple[str, Any]] = asyncio.Queue(maxsize=10000)

    def push(self, item: tuple[str, Any]) -> None:
        def put() -> None:
            if self.queue.full():  # a client too slow for telemetry: drop telemetry, keep events
                if item[0] == "telemetry":
                    return
                self.queue.get_nowait()
            self.queue.put_nowait(item)

        try:
            self.loop.call_soon_threadsafe(put)
        except RuntimeError:  # the loop is closed: the client is gone
            pass


class Orchestrator:
    def __init__(
        self, store: JobStore, backend: Backend, metrics: Metrics, settings: OrchestratorSettings
    ) -> None:
        self.store = store
        self.backend = backend
        self.metrics = metrics
        self.settings = settings
        self._lock = threading.Lock()
        self._controls: dict[str, _Control] = {}
        self._queues: dict[str, queue.Queue[str | None]] = {}
        self._runners: dict[str, threading.Thread] = {}
        self._running: dict[str, str] = {}  # cell -> job id running now
        self._listeners: dict[str, list[_Listener]] = {}
        self._scenes: dict[str, SceneEstimateMsg] = {}
        self._estopped: set[str] = set()
        self._estop_all = False
        self._latched_jobs: dict[str, str] = {}  # job id -> cell, ended by a latch not released
        # job id -> set once its recorder has written the MCAP summary: a job reads as ended a
        # moment before its recorder is closed, and a download in between would be cut short.
        self._recorders: dict[str, threading.Event] = {}
        self._live_recs: dict[str, JobRecorder] = {}  # job id -> its open recorder
        self._closing = threading.Event()
        self._watcher: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Recover the store (jobs of a dead orchestrator), re-queue queued jobs, watch presence."""
        left = [
            j
            for j in self.store.list_jobs(limit=1_000_000)
            if not j.terminal and j.state != JobState.queued
        ]
        running_before = [j.id for j in left]
        for j in left:
            if j.state == JobState.executing:
                # Its worker held a lease on the dead orchestrator and stopped the motion when it
                # lapsed; the job ends with that reason (what was recorded until then is kept).
                ev = self.store.transition(
                    j.id,
                    JobState.failed,
                    ORCHESTRATOR_LOST,
                    {"stage": "execute", "recovered_by": "restarted orchestrator"},
                    reason=ORCHESTRATOR_LOST,
                )
                self._broadcast(j.id, ev)
        for job_id in self.store.recover():
            job = self.store.get(job_id)
            problem = request_problem(job.request)
            if problem is not None:
                log.warning("job %s failed at start: %s", job_id, problem)
                self._end_unstarted(job_id, JobState.failed, problem)
                continue
            self._enqueue(job)
        for job_id in running_before:
            self._repair_recording(job_id)
        if running_before:
            log.warning(
                "%d job(s) left running by a previous orchestrator failed: %s",
                len(running_before),
                RESTART_REASON,
            )
            # A worker may still be executing one of them: ask it to stop (best effort, off the
            # start-up path; the job is failed already).
            threading.Thread(
                target=self._stop_orphans, args=(running_before,), name="stop-orphans", daemon=True
            ).start()
        # The cells hold the latch, not this process: a restarted orchestrator learns it from them
        # before it accepts a job (and again whenever a cell appears, in the presence watch).
        self._sync_latches(None)
        self._watcher = threading.Thread(
            target=self._watch_presence, name="presence-watch", daemon=True
        )
        self._watcher.start()

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """Stop running jobs and the threads.

        The jobs end ``failed``: the orchestrator is going away.
        """
        self._closing.set()
        with self._lock:
            controls = [self._controls[j] for j in self._running.values() if j in self._controls]
            queues = list(self._queues.values())
        for c in controls:
            c.stop("orchestrator shutting down")
        for q in queues:
            q.put(None)
        deadline = time.monotonic() + timeout_s
        for t in list(self._runners.values()):
            t.join(max(0.0, deadline - time.monotonic()))
        if self._watcher is not None:
            self._watcher.join(1.0)

    # -- jobs --------------------------------------------------------------------------------

    def submit(self, request: JobRequest, idem_key: str | None) -> tuple[JobRecord, bool]:
        """Store and queue a job; (job, created).

        Raises UnknownCell for a cell nobody knows (no runner thread is started for it) and
        Conflict for an e-stopped cell."""
        self.require_known(request.cell)
        if self._estop_all or request.cell in self._estopped:
            raise Conflict(
                f"cell {request.cell} is e-stopped; release it first (POST /estop/release)"
            )
        job, created = self.store.create_job(
            request.model_dump(mode="json", by_alias=True), idem_key
        )
        if created:
            self._broadcast(job.id, self.store.events(job.id)[-1])
            self._enqueue(job)
        return job, created

    def known(self, cell: str) -> bool:
        """The cell is configured, or some process of it is alive on the bus."""
        if cell in self.settings.cells:
            return True
        try:
            return any(w["cell"] == cell for w in self.backend.workers())
        except Exception:  # noqa: BLE001 - presence unknown: only configured cells are known
            return False

    def require_known(self, cell: str | None) -> None:
        """Raise UnknownCell unless ``cell`` is None (every cell) or known."""
        if cell is not None and not self.known(cell):
            raise UnknownCell(f"no cell {cell!r}: it is not configured and nothing of it is alive")

    def approve(
        self, job_id: str, operator: str | None = None, override: bool = False
    ) -> JobRecord:
        """Approve the waiting plan. A flagged plan (it failed its checks) is approved only with
        ``override`` and a named ``operator``; both go into the job's events."""
        return self._decide(job_id, "approve", operator, override)

    def reject(self, job_id: str, operator: str | None = None) -> JobRecord:
        return self._decide(job_id, "reject", operator)

    def cancel(self, job_id: str, operator: str | None = None) -> JobRecord:
        job = self.store.get(job_id)
        if job.terminal:
            raise Conflict(f"job {job_id} is {job.state.value} already")
        self._log_operator(job_id, job.state, "cancel", operator)
        ctl = self._control(job_id)
        ctl.stop("cancelled by the operator")
        with self._lock:
            queued = self._running.get(job.cell) != job_id
        if queued and job.state == JobState.queued:
            # Not started: end it here; the runner skips jobs that are no longer queued.
            self._end_unstarted(
                job_id, JobState.cancelled, "cancelled by the operator before it started"
            )
        return self.store.get(job_id)

    def estop(self, cell: str | None, source: str = "operator") -> dict[str, Any]:
        """Latch motion off, then end every unfinished job of the cell(s) ``estopped``.

        The jobs' stop reasons are set (in memory, microseconds) before the latch request goes
        out: a push cut short by the latch then ends ``estopped``, not ``failed`` with the
        control worker's result, which can arrive before the latch query returns.
        """
        self.require_known(cell)
        reason = f"estop: e-stop by {source}"
        with self._lock:
            if cell is None:
                self._estop_all = True
            else:
                self._estopped.add(cell)
            running = dict(self._running)
        unfinished = [
            job
            for job in self.store.list_jobs(limit=1_000_000)
            if not job.terminal and (cell is None or job.cell == cell)
        ]
        with self._lock:
            self._latched_jobs.update({job.id: job.cell for job in unfinished})
        for job in unfinished:
            self._control(job.id).stop(reason)
        confirmed = self.backend.estop(cell, reason)
        for job in unfinished:
            if running.get(job.cell) != job.id and job.state == JobState.queued:
                self._end_unstarted(job.id, JobState.estopped, reason)
        log.warning("e-stop (%s) by %s: %s", cell or "all cells", source, confirmed)
        return {
            "cells": confirmed,
            "all_confirmed": all(confirmed.values()) if confirmed else False,
        }

    def release(self, cell: str | None, source: str = "operator") -> dict[str, Any]:
        self.require_known(cell)
        released = self.backend.release(cell, source)
        with self._lock:
            if cell is None:
                self._estop_all = False
                self._estopped.clear()
            else:
                self._estopped.discard(cell)
        log.warning("e-stop released (%s) by %s: %s", cell or "all cells", source, released)
        self._record_release(cell, source)
        return {"cells": released, "all_confirmed": all(released.values()) if released else False}

    def _record_release(self, cell: str | None, source: str) -> None:
        """An event on each job the released latch had ended, naming the bus subject the cell
        logged (authenticated by the router: docs/bus.md, Security) and the operator."""
        subjects: dict[str, str] = dict(getattr(self.backend, "released_by", {}) or {})
        with self._lock:
            jobs = {j: c for j, c in self._latched_jobs.items() if cell is None or c == cell}
            for j in jobs:
                self._latched_jobs.pop(j, None)
        for job_id, job_cell in jobs.items():
            subject = subjects.get(job_cell, "in-process")
            try:
                state = self.store.get(job_id).state
                ev = self.store.transition(
                    job_id,
                    state,
                    f"e-stop released by {subject} (operator {source})",
                    {"action": "estop_release", "released_by": subject, "operator": source},
                )
            except Exception:  # noqa: BLE001 - the record of a release never fails the release
                log.exception("recording the e-stop release on job %s", job_id)
                continue
            self._broadcast(job_id, ev)

    def estopped_cells(self) -> dict[str, Any]:
        with self._lock:
            return {"all": self._estop_all, "cells": sorted(self._estopped)}

    def recording(self, job_id: str, wait_s: float = 10.0) -> Path | None:
        """The ended job's finished MCAP file; None when it has none. Conflict while it runs."""
        job = self.store.get(job_id)
        if not job.terminal:
            raise Conflict(
                f"job {job_id} is {job.state.value}; the recording is finished when it ends"
            )
        with self._lock:
            closed = self._recorders.get(job_id)
        if closed is not None and not closed.wait(wait_s):
            raise Conflict(f"job {job_id} ended but its recording is still being written")
        if self.settings.recordings_dir is None:
            return None
        path = self.settings.recordings_dir / f"{job_id}.mcap"
        return path if path.is_file() else None

    def scene(self, cell: str, refresh: bool) -> SceneEstimateMsg | None:
        """The latest scene of ``cell``; a fresh estimate when asked and the cell is idle."""
        with self._lock:
            busy = cell in self._running
        # Only a perception worker that is alive is asked: an unknown cell is "no estimate"
        # (404), not a failure of the service; a live worker that does not answer raises (503).
        alive = any(w["cell"] == cell and w["role"] == "perception" for w in self.backend.workers())
        if (refresh or cell not in self._scenes) and not busy and alive:
            scene = self.backend.estimate(cell)
            if not scene.success:  # e.g. no camera frame yet: a failure to report, not a scene
                raise RuntimeError(scene.reason or "perception returned no estimate")
            self._scenes[cell] = scene
        return self._scenes.get(cell)

    # -- SSE ---------------------------------------------------------------------------------

    def listen(self, job_id: str, loop: asyncio.AbstractEventLoop) -> _Listener:
        lst = _Listener(loop)
        with self._lock:
            self._listeners.setdefault(job_id, []).append(lst)
        return lst

    def unlisten(self, job_id: str, lst: _Listener) -> None:
        with self._lock:
            ls = self._listeners.get(job_id, [])
            if lst in ls:
                ls.remove(lst)
            if not ls:
                self._listeners.pop(job_id, None)

    def _broadcast(self, job_id: str, ev: EventRecord) -> None:
        self._push(job_id, ("event", ev))

    def _push(self, job_id: str, item: tuple[str, Any]) -> None:
        with self._lock:
            ls = list(self._listeners.get(job_id, ()))
        for lst in ls:
            lst.push(item)

    # -- internals ---------------------------------------------------------------------------

    def _control(self, job_id: str) -> _Control:
        with self._lock:
            return self._controls.setdefault(job_id, _Control())

    def _decide(
        self, job_id: str, decision: Decision, operator: str | None = None, override: bool = False
    ) -> JobRecord:
        job = self.store.get(job_id)
        if job.state != JobState.awaiting_approval:
            raise Conflict(f"job {job_id} is {job.state.value}, not awaiting_approval")
        ctl = self._control(job_id)
        flag = ctl.flag
        if job.approval != "operator" and flag is None:
            raise Conflict(f"job {job_id} has approval policy {job.approval}")
        extra: dict[str, Any] = {}
        if flag is not None:
            extra["flag"] = flag
            if decision == "approve":
                if not (override and operator):
                    raise Conflict(
                        f"job {job_id}: the plan is flagged ({flag}); approving it needs "
                        '"override": true in the body and an X-Operator header naming who approves'
                    )
                extra["override"] = True
        if not ctl.decide(decision):
            raise Conflict(f"job {job_id}: this plan was decided already")
        self._log_operator(job_id, job.state, decision, operator, extra)
        return self.store.get(job_id)

    def _log_operator(
        self,
        job_id: str,
        state: JobState,
        action: str,
        operator: str | None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Who did what, in the job's own event log (several operators share every job)."""
        who = operator or "anonymous"
        what = f"{action} by {who}" + (
            " (override of a flagged plan)" if extra and extra.get("override") else ""
        )
        ev = self.store.transition(
            job_id, state, what, {"operator": who, "action": action, **(extra or {})}
        )
        with self._lock:
            rec = self._live_recs.get(job_id)
        if rec is not None:  # the audit of who decided belongs in the recording too
            self._record_event(rec, ev)
        self._broadcast(job_id, ev)
        log.info("operator %s: %s job %s", who, action, job_id, extra={"job_id": job_id})

    def _end_unstarted(self, job_id: str, state: JobState, reason: str) -> None:
        ev = self.store.transition(job_id, state, reason, {"stage": "queued"}, reason=reason)
        self._broadcast(job_id, ev)

    def _enqueue(self, job: JobRecord) -> None:
        with self._lock:
            q = self._queues.get(job.cell)
            if q is None:
                q = self._queues[job.cell] = queue.Queue()
                t = threading.Thread(
                    target=self._runner, args=(job.cell, q), name=f"cell-{job.cell}", daemon=True
                )
                self._runners[job.cell] = t
                t.start()
        q.put(job.id)

    def _runner(self, cell: str, q: queue.Queue[str | None]) -> None:
        """Run the cell's jobs one at a time, each in its own thread."""
        while not self._closing.is_set():
            job_id = q.get()
            if job_id is None:
                return
            try:
                if self.store.get(job_id).state != JobState.queued:
                    continue  # cancelled or e-stopped while waiting
                with self._lock:
                    self._running[cell] = job_id
                t = threading.Thread(
                    target=self._run_job, args=(job_id,), name=f"job-{job_id}", daemon=True
                )
                t.start()
                t.join()
            except Exception as exc:  # noqa: BLE001 - the runner outlives any one job
                log.exception("runner of %s: job %s", cell, job_id)
                self._fail_quietly(job_id, f"internal: {type(exc).__name__}: {exc}")
            finally:
                with self._lock:
                    if self._running.get(cell) == job_id:
                        self._running.pop(cell, None)
                    self._controls.pop(job_id, None)

    def _fail_quietly(self, job_id: str, reason: str) -> None:
        """End ``job_id`` failed with ``reason`` if it is still open; never raises."""
        try:
            if not self.store.get(job_id).terminal:
                self._broadcast(
                    job_id,
                    self.store.transition(
                        job_id, JobState.failed, reason, {"stage": "internal"}, reason=reason
                    ),
                )
        except Exception:  # noqa: BLE001 - the store itself is failing: logged, nothing else to do
            log.exception("could not fail job %s (%s)", job_id, reason)

    def _run_job(self, job_id: str) -> None:
        """The job thread: every exception on the job's path ends the job with its reason."""
        try:
            self._run_job_inner(job_id)
        except Exception as exc:  # noqa: BLE001 - e.g. the recording could not be opened
            log.exception("job %s could not run", job_id)
            self._fail_quietly(job_id, f"internal: {type(exc).__name__}: {exc}")
        finally:
            with self._lock:  # normally released by the job's own end; never left waiting
                self._live_recs.pop(job_id, None)
                closed = self._recorders.pop(job_id, None)
            if closed is not None:
                closed.set()

    def _run_job_inner(self, job_id: str) -> None:
        job = self.store.get(job_id)
        problem = request_problem(job.request)
        if problem is not None:
            self._fail_quietly(job_id, problem)
            return
        request = JobRequest.model_validate(job.request)
        ctl = self._control(job_id)
        rec = None
        if self.settings.recordings_dir is not None:
            rec = JobRecorder(
                self.settings.recordings_dir / f"{job_id}.mcap",
                {"job_id": job_id, "cell": job.cell, "kind": job.kind, "approval": job.approval},
                self.settings.max_image_width,
            )
            with self._lock:
                self._recorders[job_id] = threading.Event()
                self._live_recs[job_id] = rec
            rec.log("/job/request", request)
            # What happened before the job started (``queued``, an operator's early cancel):
            # events logged from now on are recorded as they are stored.
            for ev in self.store.events(job_id):
                self._record_event(rec, ev)
        last_progress = [0.0]

        def emit(state: JobState, message: str, data: dict[str, Any]) -> None:
            if message == "telemetry" and "telemetry" in data:
                self._on_telemetry(job_id, job.cell, data["telemetry"], rec, last_progress)
                return
            if state == JobState.awaiting_approval:
                # set before the state is stored: an approval can only see this round's flag
                ctl.new_round(data.get("flag"))
            terminal = state in TERMINAL_STATES
            ev = self.store.transition(
                job_id,
                state,
                message,
                data,
                reason=message if terminal else None,
                result=data if terminal else None,
            )
            if rec is not None:
                self._record_event(rec, ev)
            self._broadcast(job_id, ev)

        backend_reason = getattr(self.backend, "stop_reason", None)

        def stop_reason() -> str | None:
            # The operator's / e-stop's reason first; then a worker loss the bus IO noticed.
            return ctl.stop_reason() or (
                backend_reason(job.cell, job_id) if backend_reason else None
            )

        ctx = JobContext(
            job_id=job_id,
            cell=job.cell,
            approval=request.approval,
            emit=emit,
            stop_reason=stop_reason,
        )
        operator = OperatorApprover(ctl, self.settings.approval_timeout_s)
        approver = (
            AutoApprover(operator if self.settings.flagged_auto == "wait" else None)
            if request.approval == "auto"
            else operator
        )
        with job_context(job_id, job.cell):
            log.info("job %s (%s) started on %s", job_id, job.kind, job.cell)
            try:
                io: PipelineIO = _ObservedIO(self.backend.io(job.cell), self, job_id, job.cell, rec)
                outcome = run_job(ctx, request.spec, io, approver)
                log.info("job %s ended %s: %s", job_id, outcome.state.value, outcome.reason)
            except Exception as exc:  # noqa: BLE001 - e.g. no IO for the cell; the job must still end
                log.exception("job %s could not run", job_id)
                emit(JobState.failed, f"internal: {type(exc).__name__}: {exc}", {"stage": "start"})
            finally:
                if rec is not None:
                    try:
                        with self._lock:
                            self._live_recs.pop(job_id, None)
                        rec.close()
                    finally:
                        with self._lock:
                            self._recorders.pop(job_id).set()

    @staticmethod
    def _record_event(rec: JobRecorder, ev: EventRecord) -> None:
        rec.log(
            "/job/events",
            JobEvent(seq=ev.seq, ts=ev.ts, state=ev.state, message=ev.message, data=ev.data),
            ev.ts,
        )

    def _on_telemetry(
        self, job_id: str, cell: str, t: dict[str, Any], rec: JobRecorder | None, last: list[float]
    ) -> None:
        solve_ms = t.get("solve_ms")
        if isinstance(solve_ms, int | float):
            self.metrics.mpc_solve.labels(cell=cell).observe(float(solve_ms) / 1000.0)
        if rec is not None:
            stamp = t.get("t_s")
            rec.log_dict(
                "/control/telemetry",
                TelemetryMsg,
                t,
                float(stamp) if isinstance(stamp, int | float) else None,
            )
        now = time.monotonic()
        if now - last[0] >= _PROGRESS_EVERY_S and isinstance(t.get("progress"), int | float):
            last[0] = now
            self.store.set_progress(job_id, float(t["progress"]))
        self._push(job_id, ("telemetry", t))

    def _record_frame(self, cell: str, rec: JobRecorder) -> None:
        try:
            rgb = self.backend.camera_rgb(cell)
            if rgb is not None:
                rec.log_image("/camera/rgb", rgb)
        except Exception as exc:  # noqa: BLE001 - a missing image never fails a job
            log.warning("no camera frame for the recording of %s: %s", cell, exc)

    def _stop_orphans(self, job_ids: list[str]) -> None:
        for job_id in job_ids:
            job = self.store.get(job_id)
            ctx = JobContext(
                job_id,
                job.cell,
                job.approval,  # type: ignore[arg-type]
                lambda *_: None,
                lambda: RESTART_REASON,
            )
            try:
                self.backend.io(job.cell).stop(ctx, RESTART_REASON)
            except Exception as exc:  # noqa: BLE001
                log.info("could not stop the execution of %s on %s: %s", job_id, job.cell, exc)

    def _repair_recording(self, job_id: str) -> None:
        if self.settings.recordings_dir is None:
            return
        p = self.settings.recordings_dir / f"{job_id}.mcap"
        if p.is_file():
            try:
                repair(p)
            except Exception as exc:  # noqa: BLE001
                log.warning("could not repair recording %s: %s", p, exc)

    def _sync_latches(self, cells: list[str] | None) -> None:
        """Take the e-stop latch from the cells (they are its truth). A cell that reports no latch
        while this orchestrator holds one for it (it restarted unlatched) is latched again: only an
        explicit release ends an e-stop."""
        try:
            got = self.backend.latches(cells)
        except Exception as exc:  # noqa: BLE001 - a cell that does not answer now is asked again
            log.warning("could not read the e-stop latch of %s: %s", cells or "the cells", exc)
            return
        relatch = []
        with self._lock:
            for cell, latched in got.items():
                if latched:
                    if cell not in self._estopped:
                        log.warning("cell %s reports its e-stop latched", cell)
                    self._estopped.add(cell)
                elif cell in self._estopped or self._estop_all:
                    relatch.append(cell)
        for cell in relatch:
            log.warning("cell %s came back unlatched while e-stopped: latching it again", cell)
            try:
                self.backend.estop(cell, "estop: kept across the cell's restart")
            except Exception as exc:  # noqa: BLE001
                log.error("could not latch cell %s again: %s", cell, exc)

    def _watch_presence(self) -> None:
        """Stop a cell's running job when a process it depends on disappears; read the latch of
        every cell that appears."""
        cells_seen: set[str] = set()
        while not self._closing.wait(0.05):
            try:
                cells_now = {w["cell"] for w in self.backend.workers() if w["role"] == "cell"}
            except Exception:  # noqa: BLE001
                cells_now = cells_seen
            appeared = sorted(cells_now - cells_seen)
            cells_seen = cells_now
            if appeared:
                self._sync_latches(appeared)
            try:
                lost = self.backend.lost()
            except Exception:  # noqa: BLE001
                continue
            for cell, role, ident in lost:
                log.warning("%s worker of %s lost (%s)", role, cell, ident)
                if role not in DEPENDS_ON:
                    continue
                # Another process of the same role may still serve the cell (a restart).
                if any(w["cell"] == cell and w["role"] == role for w in self.backend.workers()):
                    continue
                with self._lock:
                    job_id = self._running.get(cell)
                if job_id is not None:
                    self._control(job_id).stop(
                        f"{role} worker lost" if role != "cell" else "cell lost"
                    )

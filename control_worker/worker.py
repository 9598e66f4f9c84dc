"""The control worker process: plans on request, and runs pushes, grasps and assembly plans
against one cell over the bus.

Keys served (``server.protocol``): ``control/plan`` (``PlanRequest`` → ``PlanReply``),
``control/execute`` (``ExecuteRequest`` → ``ExecuteAck`` at once; then ``control/telemetry``
every control period and one ``control/result``), ``control/stop``, ``control/health`` and the
liveliness token ``pushpick/alive/<cell>/control/<id>``.

The sequences are not written here: planning is ``control_worker.pick_planning`` and the
per-period push and grasp steps are ``control_worker.push.execution.PushSession`` and
``control_worker.grasp.execution.GraspSession`` (the same code the in-process experiment runs).
This module only moves their inputs and outputs over the bus: it reads ``cell/state`` (never
trusting a state older than a few periods) — the pusher, contact, gripper and tactile readings,
never an object's pose — and the slider's pose from the perception worker's ``perception/track``
(started by a ``perception/track/start`` query naming the plan's object; the newest estimate,
its capture stamp giving the measured delay; one older than ``track_max_age_periods`` or lost
stops the push with ``slider track lost``), sends ``cell/cmd`` with ids and deadlines, and
stops motion (a zero command, then nothing: the cell's watchdog does the rest) when it is
asked to, on an e-stop, when it loses the cell, or when it loses its orchestrator.

The lease: an execution belongs to the orchestrators alive when it was accepted (their
liveliness tokens, ``pushpick/alive/all/orchestrator/<id>``, which Zenoh drops when the process
or its link dies). Every period of the loop checks them; once none is left the execution stops
(``orchestrator lost``) within that period, so the pusher halts within 2 control periods of
the loss. An execution accepted with no orchestrator alive (a script driving the worker
directly) is unsupervised, and the worker logs that it is.

Threads: the bus callbacks only enqueue; the main thread answers queries; one planning thread
(plans take seconds: Monte-Carlo outcome bands) and one execution thread (one execution at a
time per cell) do the work. The worker is handed a bus object by its entry function
(``server.cli.processes.run_control_worker``) and imports only ``server.protocol`` from server.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any

from server.protocol import (
    CELL_CMD,
    CELL_INFO,
    CELL_STATE,
    CONTROL_EXECUTE,
    CONTROL_PLAN,
    CONTROL_RESULT,
    CONTROL_STOP,
    CONTROL_TELEMETRY,
    ESTOP_ALL,
    HEALTH,
    PERCEPTION_TRACK,
    PERCEPTION_TRACK_START,
    AssembleJobSpec,
    CellCommand,
    CellInfo,
    CellState,
    ExecResultMsg,
    ExecuteAck,
    ExecuteRequest,
    GraspPlanMsg,
    HealthMsg,
    PickJobSpec,
    PlanReply,
    PlanRequest,
    PushJobSpec,
    PushPlanMsg,
    StopRequest,
    TrackMsg,
    TrackRequest,
    alive_key,
    alive_selector,
    decode,
    estop_key,
    key,
    process_ident,
)

log = logging.getLogger("pushpick.control")


@dataclass(frozen=True)
class ControlWorkerSettings:
    cell: str = "cell0"
    state_timeout_periods: int = 10  # realtime: a state older than this many periods is a fault
    # lockstep: wall time to wait for the tick's state (a cell that is alive but slow, on a
    # loaded host, is waited for); on either clock one whose liveliness token is gone fails at
    # once ("cell lost", checked every 0.25 s)
    lockstep_state_timeout_s: float = 5.0
    cell_wait_s: float = 10.0  # wait this long for the cell's info before giving up
    mc_runs: int | None = None  # outcome-band Monte-Carlo runs (None: the planner's default)
    ident: str | None = None  # liveliness id (default: control-<host>-<pid>)
    command_valid_periods: float = 5.0  # a velocity/gripper command expires this many periods on
    oneshot_valid_s: float = 2.0  # place, retract, grasp, release expire after this (cell clock)
    apply_timeout_s: float = 5.0  # wall time to wait for the cell to apply a one-shot command
    approach_step_m: float = 0.001  # guarded approach to the pushed face: step, and how far
    approach_max_m: float = 0.010  # beyond the plan's start it may go (> the planner's standoff)
    track_max_age_periods: int = 4  # a slider track older than this (cell clock) stops the push
    lockstep_track_wait_s: float = 5.0  # lockstep: wall time to wait for the tick's track
    track_start_timeout_s: float = 10.0


class ExecutionStopped(Exception):
    """An execution ended early (stop request, e-stop, cell lost): the reason is the message."""


class _Execution:
    """One running execution: its job id and the flag the main thread raises to stop it."""

    def __init__(self, job_id: str, owners: frozenset[str] = frozenset()) -> None:
        self.job_id = job_id
        self.stop_reason: str | None = None
        self.owners = owners  # liveliness ids of the orchestrators holding the lease


class ControlWorker:
    def __init__(self, bus: Any, settings: ControlWorkerSettings) -> None:
        self.bus = bus
        self.s = settings
        self.cell = settings.cell
        self.ident = settings.ident or process_ident("control")
        self.info: CellInfo | None = None
        self.current: _Execution | None = None
        self._lock = threading.Lock()
        self._plans: queue.Queue[Any] = queue.Queue()
        self._execs: queue.Queue[tuple[_Execution, ExecuteRequest]] = queue.Queue()
        self._started = time.monotonic()
        self._cmd_n = 0
        self.tracks_used = 0  # track estimates the push loop acted on
        self.estopped = False
        self.cell_alive = False
        self._sizes: dict[
            str, tuple[float, float]
        ] = {}  # footprints (x, y) of the last planned scene

    # -- cell access ------------------------------------------------------------------------
    def fetch_info(self, timeout_s: float) -> CellInfo:
        """The cell's ``CellInfo``, asked until ``timeout_s`` for a cell still joining (refusing
        an unknown schema: ``decode`` raises)."""
        try:
            return self.bus.request_retried(
                key(self.cell, "cell", CELL_INFO), None, CellInfo, within_s=timeout_s
            )
        except Exception as exc:  # noqa: BLE001 - the bus's error (a worker imports no server.bus)
            raise ExecutionStopped(f"cell {self.cell} not available: {exc}") from exc

    def _command(self, pub: Any, state: CellState | None, job_id: str, kind: str, **kw: Any) -> str:
        assert self.info is not None
        self._cmd_n += 1
        cmd_id = f"{self.ident}-{self._cmd_n}"
        t = state.t_s if state is not None else 0.0
        # A late command must not move the cell after the fact: a per-period command is void a
        # few periods after the state it answers; one-shot moves (place, grasp…) live longer.
        periodic = kind in ("velocity", "gripper", "hold")
        valid_until = t + (
            self.s.command_valid_periods * self.info.period_s
            if periodic
            else self.s.oneshot_valid_s
        )
        pub.put(
            CellCommand(
                cmd_id=cmd_id,
                valid_until_s=valid_until,
                kind=kind,  # type: ignore[arg-type]
                source=f"control/{self.ident}",
                job_id=job_id,
                sent_wall_s=time.time(),
                **kw,
            )
        )
        return cmd_id

    # -- main loop ---------------------------------------------------------------------------
    def run(self, stop: Any) -> None:
        cell = self.cell
        inbox = self.bus.inbox()
        for topic, tag in (
            (CONTROL_PLAN, "plan"),
            (CONTROL_EXECUTE, "execute"),
            (CONTROL_STOP, "stop"),
            (HEALTH, "health"),
        ):
            self.bus.serve(key(cell, "control", topic), inbox, tag)
        self.bus.subscribe(estop_key(cell), inbox, "estop")
        self.bus.subscribe(ESTOP_ALL, inbox, "estop")
        cells = self.bus.presence(alive_selector(cell, "cell"))
        self.orchestrators = self.bus.presence(alive_selector("all", "orchestrator"))
        self.telemetry_pub = self.bus.publisher(key(cell, "control", CONTROL_TELEMETRY))
        self.result_pub = self.bus.publisher(key(cell, "control", CONTROL_RESULT), never_drop=True)
        self.cmd_pub = self.bus.publisher(key(cell, "cell", CELL_CMD), never_drop=True)
        self.state_inbox = self.bus.inbox()
        self.bus.subscribe(key(cell, "cell", CELL_STATE), self.state_inbox, "state")
        self.track_inbox = self.bus.inbox()
        self.bus.subscribe(key(cell, "perception", PERCEPTION_TRACK), self.track_inbox, "track")
        self.cells = cells
        workers = [
            threading.Thread(
                target=self._plan_loop, args=(stop,), daemon=True, name="control-plan"
            ),
            threading.Thread(
                target=self._exec_loop, args=(stop,), daemon=True, name="control-exec"
            ),
        ]
        for w in workers:
            w.start()
        self.bus.declare_alive(alive_key(cell, "control", self.ident))
        log.info("control worker %s serving cell %s", self.ident, cell)
        while not stop.is_set():
            item = inbox.get(timeout=0.1)
            self.cell_alive = bool(cells.alive(cell, "cell"))
            with self._lock:
                if (
                    self.current is None
                ):  # idle: keep only the newest states (the exec thread reads them)
                    self._drop_old_states()
                    for _ in self.track_inbox.drain():
                        pass
            if item is None:
                continue
            try:
                self._handle(item)
            except Exception:  # noqa: BLE001 - a bad request must not take the worker down
                log.exception("control worker: request on %s failed", item.key)
        with self._lock:
            if self.current is not None:
                self.current.stop_reason = "control worker shutting down"
        for w in workers:
            w.join(timeout=5.0)

    def _handle(self, item: Any) -> None:
        if item.tag == "plan":
            self._plans.put(item)  # answered by the planning thread
        elif item.tag == "execute":
            self.bus.reply(item, self._accept(item.payload))
        elif item.tag == "stop":
            try:
                req = decode(StopRequest, item.payload)
            except ValueError as exc:
                self.bus.reply_error(item, f"bad stop request: {exc}")
                return
            with self._lock:
                cur = self.current
                if cur is not None and (not req.job_id or req.job_id == cur.job_id):
                    cur.stop_reason = req.reason or "stop requested"
                    self.bus.reply(
                        item,
                        ExecuteAck(
                            job_id=cur.job_id, accepted=True, reason="stopping", worker=self.ident
                        ),
                    )
                else:
                    self.bus.reply(
                        item,
                        ExecuteAck(
                            job_id=req.job_id,
                            accepted=False,
                            reason="nothing running",
                            worker=self.ident,
                        ),
                    )
        elif item.tag == "estop":
            self.estopped = True
            with self._lock:
                if self.current is not None:
                    self.current.stop_reason = "estop"
        elif item.tag == "health":
            with self._lock:
                job = self.current.job_id if self.current else ""
            status = "estopped" if self.estopped else ("busy" if job else "idle")
            self.bus.reply(
                item,
                HealthMsg(
                    cell=self.cell,
                    role="control",
                    ident=self.ident,
                    pid=os.getpid(),
                    ok=self.cell_alive,
                    status=status if self.cell_alive else "degraded",
                    uptime_s=time.monotonic() - self._started,
                    job_id=job,
                    detail={
                        "cell_alive": self.cell_alive,
                        # what this process listens to: a robot cell's keys and the tracker's,
                        # never sim/truth (tests/test_up.py checks it on a running service)
                        "subscriptions": list(getattr(self.bus, "subscriptions", [])),
                        "tracks_used": self.tracks_used,
                    },
                ),
            )

    def _accept(self, payload: bytes) -> ExecuteAck:
        try:
            req = decode(ExecuteRequest, payload)
        except ValueError as exc:
            return ExecuteAck(
                job_id="", accepted=False, reason=f"bad execute request: {exc}", worker=self.ident
            )
        plans = [p for p in (req.push, req.grasp, req.assembly) if p is not None]
        if len(plans) != 1:
            return ExecuteAck(
                job_id=req.job_id,
                accepted=False,
                reason="exactly one plan expected",
                worker=self.ident,
            )
        with self._lock:
            if self.current is not None:
                return ExecuteAck(
                    job_id=req.job_id,
                    accepted=False,
                    reason=f"busy with job {self.current.job_id}",
                    worker=self.ident,
                )
            owners = frozenset(i for _, _, i in self._orchestrators_alive())
            if not owners:
                log.warning(
                    "job %s: no orchestrator alive, the execution is unsupervised", req.job_id
                )
            ex = _Execution(req.job_id, owners)
            self.current = ex
        self.estopped = False  # a new execution is an explicit operator decision after a release
        self._execs.put((ex, req))
        return ExecuteAck(job_id=req.job_id, accepted=True, reason="started", worker=self.ident)

    # -- planning ------------------------------------------------------------------------------
    def _plan_loop(self, stop: Any) -> None:
        while not stop.is_set():
            try:
                item = self._plans.get(timeout=0.2)
            except queue.Empty:
                continue
            self.bus.reply(item, self.plan(item.payload))

    def plan(self, payload: bytes) -> PlanReply:
        try:
            req = decode(PlanRequest, payload)
        except ValueError as exc:
            return PlanReply(job_id="", success=False, reason=f"bad plan request: {exc}")
        try:
            spec = req.spec
            if isinstance(spec, AssembleJobSpec):
                return PlanReply(job_id=req.job_id, success=True, assembly=_plan_assembly(spec))
            if req.scene is None:
                return PlanReply(
                    job_id=req.job_id,
                    success=False,
                    reason=f"a {spec.kind} plan needs a scene estimate",
                )
            # The push controller needs the pushed box's footprint: keep the estimated sizes.
            self._sizes = {o.id: (o.size_m[0], o.size_m[1]) for o in req.scene.objects if o.success}
            from control_worker import pick_planning

            kwargs: dict[str, Any] = {} if self.s.mc_runs is None else {"mc_runs": self.s.mc_runs}
            if isinstance(spec, PickJobSpec):
                pick = pick_planning.plan_pick(req.scene, spec, **kwargs)
                return PlanReply(
                    job_id=req.job_id, success=pick.success, reason=pick.reason, pick=pick
                )
            if isinstance(spec, PushJobSpec):
                push = pick_planning.plan_push_job(req.scene, spec, **kwargs)
                return PlanReply(
                    job_id=req.job_id, success=push.success, reason=push.reason, push=push
                )
            return PlanReply(
                job_id=req.job_id, success=False, reason=f"unknown job kind {type(spec).__name__}"
            )
        except Exception as exc:  # noqa: BLE001 - the job fails with the reason, the worker lives on
            log.error("planning failed: %s", traceback.format_exc())
            return PlanReply(
                job_id=req.job_id,
                success=False,
                reason=f"planning failed: {type(exc).__name__}: {exc}",
            )

    # -- execution -------------------------------------------------------------------------
    def _exec_loop(self, stop: Any) -> None:
        while not stop.is_set():
            try:
                ex, req = self._execs.get(timeout=0.2)
            except queue.Empty:
                continue
            t0 = time.monotonic()
            try:
                if req.push is not None:
                    result = self.execute_push(ex, req.push)
                elif req.grasp is not None:
                    result = self.execute_grasp(ex, req.grasp)
                else:
                    assert req.assembly is not None
                    result = self.execute_assembly(ex, req.assembly)
            except ExecutionStopped as exc:
                result = ExecResultMsg(
                    job_id=ex.job_id,
                    success=False,
                    reason=str(exc),
                    duration_s=time.monotonic() - t0,
                )
            except Exception as exc:  # noqa: BLE001
                log.error("execution failed: %s", traceback.format_exc())
                result = ExecResultMsg(
                    job_id=ex.job_id,
                    success=False,
                    reason=f"execution failed: {type(exc).__name__}: {exc}",
                    duration_s=time.monotonic() - t0,
                )
            with self._lock:
                self.current = None
            self.result_pub.put(result)

    def _fresh_state(self, ex: _Execution, after_seq: int) -> CellState:
        """The next cell state newer than ``after_seq``; raises ``ExecutionStopped`` on a stop
        request, an e-stop, or a cell that went silent or away."""
        assert self.info is not None
        wait_s = (
            self.s.lockstep_state_timeout_s
            if self.info.clock == "lockstep"
            else self.s.state_timeout_periods * self.info.period_s
        )
        deadline = time.monotonic() + max(wait_s, 0.05)
        next_presence = time.monotonic() + 0.25
        stopped = ""  # the newest state's stop reason: why a live cell may not have advanced
        while True:
            if ex.stop_reason:
                raise ExecutionStopped(ex.stop_reason)
            self._check_lease(ex)
            if time.monotonic() > next_presence:  # a cell whose token went is lost now
                next_presence = time.monotonic() + 0.25
                if not self.cells.alive(self.cell, "cell"):
                    raise ExecutionStopped("cell lost")
            item = self.state_inbox.get(timeout=0.01)
            if item is not None:
                try:
                    s = decode(CellState, item.payload)
                except ValueError:
                    continue
                # drain to the newest: latest wins
                for more in self.state_inbox.drain():
                    try:
                        s2 = decode(CellState, more.payload)
                    except ValueError:
                        continue
                    if s2.seq >= s.seq:
                        s = s2
                if s.estopped:
                    raise ExecutionStopped("estop: the cell is latched")
                if s.seq > after_seq:
                    return s
                stopped = s.stopped_reason
            if time.monotonic() > deadline:
                raise ExecutionStopped(
                    f"cell lost: no fresh state for {wait_s:g} s"
                    + (f"; its last state said motion stopped: {stopped}" if stopped else "")
                )

    def _orchestrators_alive(self) -> list[tuple[str, str, str]]:
        presence = getattr(self, "orchestrators", None)
        return [] if presence is None else presence.alive(role="orchestrator")

    def _check_lease(self, ex: _Execution) -> None:
        """Raise ``ExecutionStopped("orchestrator lost")`` once no orchestrator of the lease is
        alive (checked every pass of the state wait, i.e. many times per period)."""
        if ex.owners and not any(i in ex.owners for _, _, i in self._orchestrators_alive()):
            log.error("job %s: orchestrator lost (lease lapsed): stopping motion", ex.job_id)
            raise ExecutionStopped("orchestrator lost")

    def _drop_old_states(self) -> None:
        items = list(self.state_inbox.drain())
        if items:
            self.state_inbox.put(items[-1])

    def _latest_state(self, ex: _Execution) -> CellState:
        return self._fresh_state(ex, after_seq=-1)

    def _hold(self, state: CellState | None, job_id: str) -> None:
        """Zero velocity now (best effort: the cell's watchdog covers a lost command)."""
        try:
            self._command(self.cmd_pub, state, job_id, "hold")
        except Exception:  # noqa: BLE001
            pass

    def execute_push(self, ex: _Execution, plan: PushPlanMsg) -> ExecResultMsg:
        from control_worker.push.execution import PushExecParams, PushSession

        self.info = self.fetch_info(self.s.cell_wait_s)  # waits for a cell that is still joining
        t_wall = time.monotonic()
        state = self._latest_state(ex)
        size = (plan.size_m[0], plan.size_m[1]) if plan.size_m else self._sizes.get(plan.object_id)
        session = PushSession(plan, ex.job_id, PushExecParams(size_m=size) if size else None)
        faults_before = set(state.faults)
        state, slider_id = self._approach(ex, state, plan, session.pusher_start_W)
        max_periods = int(3 * plan.expected_duration_s / self.info.period_s) + 400
        periods = 0
        pushers: dict[float, tuple[float, float]] = {}  # p_WP by cell time (the robot's log)
        try:
            self._start_track(ex, plan)
            track: TrackMsg | None = None
            while not session.done and periods < max_periods:
                pushers[round(state.t_s, 6)] = (state.p_WP[0], state.p_WP[1])
                track = self._newest_track(ex, state, track)
                assert track.pose is not None
                self.tracks_used += 1
                p_cap = pushers.get(round(track.stamp_s, 6), (state.p_WP[0], state.p_WP[1]))
                v_WP, telemetry = session.step(
                    (track.pose.x, track.pose.y, track.pose.theta), p_cap, state.t_s,
                    capture_s=track.stamp_s,
                )  # fmt: skip
                self.telemetry_pub.put(telemetry)
                if session.done:
                    break
                self._check_lease(ex)  # again after the solve: no motion past a lapsed lease
                self._command(
                    self.cmd_pub,
                    state,
                    ex.job_id,
                    "velocity",
                    v_WP=[float(v_WP[0]), float(v_WP[1])],
                )
                state = self._fresh_state(ex, state.seq)
                for t_old in [t for t in pushers if t < state.t_s - 2.0]:
                    del pushers[t_old]
                periods += 1
        finally:
            self._hold(state, ex.job_id)
            self._command(self.cmd_pub, state, ex.job_id, "retract")
        new_faults = [f for f in state.faults if f not in faults_before]
        details = {
            "wall_s": time.monotonic() - t_wall,
            "periods": periods,
            "slider_id": slider_id,
            "faults": new_faults,
        }
        return session.ended(periods, new_faults, details)

    def _approach(
        self, ex: _Execution, state: CellState, plan: PushPlanMsg, start: tuple[float, float]
    ) -> tuple[CellState, str]:
        """Guarded approach: place the tip at the plan's start (behind the face by the planner's
        standoff), then step it in along the push until the cell reports contact."""
        import numpy as np

        p0 = np.asarray(start, float)
        u = np.array([plan.start.x, plan.start.y]) - p0
        path = np.asarray(plan.pusher_path_W, float)
        if len(path) >= 2 and np.linalg.norm(path[1] - path[0]) > 1e-9:
            u = path[1] - path[0]
        u = u / max(float(np.linalg.norm(u)), 1e-9)
        reason = "no contact"
        for k in range(int(round(self.s.approach_max_m / self.s.approach_step_m)) + 1):
            p = p0 + k * self.s.approach_step_m * u
            cid = self._command(
                self.cmd_pub, state, ex.job_id, "place", p_WP=[float(p[0]), float(p[1])]
            )
            state = self._wait_applied(ex, state, cid)
            assert state.applied is not None
            reason = state.applied.reason or reason
            if not state.applied.ok:
                break  # e.g. inside an object: do not push on
            if state.contact:
                return state, plan.object_id  # the cell feels contact; perception names it
        self._command(self.cmd_pub, state, ex.job_id, "retract")
        raise ExecutionStopped(f"the pusher start touches no face ({reason})")

    def _start_track(self, ex: _Execution, plan: PushPlanMsg) -> None:
        """Ask the perception worker to track the plan's object from the plan's start pose."""
        for _ in self.track_inbox.drain():
            pass  # tracks of an earlier push
        req = TrackRequest(job_id=ex.job_id, object_id=plan.object_id, pose=plan.start)
        try:
            ack = self.bus.request(
                key(self.cell, "perception", PERCEPTION_TRACK_START), req, TrackMsg,
                timeout_s=self.s.track_start_timeout_s,
            )  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - no perception worker: no push
            raise ExecutionStopped(f"slider track lost: no tracker ({exc})") from exc
        if not ack.success:
            raise ExecutionStopped(f"slider track lost: {ack.reason}")

    def _newest_track(self, ex: _Execution, state: CellState, last: TrackMsg | None) -> TrackMsg:
        """The newest good track of this job not newer than ``state``; in lockstep it waits for
        the track of this very tick. Raises ``ExecutionStopped("slider track lost …")`` when the
        track is lost or older than ``track_max_age_periods`` on the cell clock."""
        assert self.info is not None
        lockstep = self.info.clock == "lockstep"
        max_age = self.s.track_max_age_periods * self.info.period_s
        # realtime: the newest there is (waiting only for a first one, up to the age limit)
        deadline = time.monotonic() + (self.s.lockstep_track_wait_s if lockstep else max_age)
        best = last
        while True:
            if ex.stop_reason:
                raise ExecutionStopped(ex.stop_reason)
            for item in self.track_inbox.drain():
                try:
                    m = decode(TrackMsg, item.payload)
                except ValueError:
                    continue
                if m.job_id != ex.job_id:
                    continue
                if m.lost:
                    raise ExecutionStopped(f"slider track lost: {m.reason}")
                if m.success and m.pose is not None and (best is None or m.stamp_s >= best.stamp_s):
                    best = m
            fresh = best is not None and best.stamp_s >= state.t_s - 1e-9
            if fresh or (not lockstep and best is not None) or time.monotonic() > deadline:
                break
            time.sleep(0.002)
        if best is None:
            raise ExecutionStopped("slider track lost: no estimate of the slider")
        age = state.t_s - best.stamp_s
        if age > max_age + 1e-9:
            raise ExecutionStopped(
                f"slider track lost: newest estimate {age:.3f} s old (> {max_age:.3f} s)"
            )
        return best

    def _wait_applied(self, ex: _Execution, state: CellState, cmd_id: str) -> CellState:
        deadline = time.monotonic() + self.s.apply_timeout_s
        while state.applied is None or state.applied.cmd_id != cmd_id:
            if time.monotonic() > deadline:
                raise ExecutionStopped(f"the cell did not apply command {cmd_id} (expired or lost)")
            state = self._fresh_state(ex, state.seq)
        return state

    def execute_grasp(self, ex: _Execution, plan: GraspPlanMsg) -> ExecResultMsg:
        """Approach and close, then the tactile force loop (close, lift, transport, place), then
        release; every period one ``gripper`` command with the loop's ``dt_s``."""
        from control_worker.grasp.execution import GraspSession, grasp_approach
        from control_worker.grasp.force import TactileReading
        from control_worker.grasp.selection import pose3d_from_X

        approach = grasp_approach(plan)
        if approach is None:
            raise ExecutionStopped("no grasp chosen")
        self.info = self.fetch_info(self.s.cell_wait_s)
        if "grasp" not in self.info.capabilities:
            raise ExecutionStopped(
                f"cell {self.cell} cannot grasp (capabilities: {', '.join(self.info.capabilities)})"
            )
        state = self._latest_state(ex)
        cid = self._command(
            self.cmd_pub,
            state,
            ex.job_id,
            "grasp",
            X_WG=pose3d_from_X(approach.X_WG),
            opening_m=approach.opening_m,
            pre_distance_m=approach.pre_distance_m,
        )
        state = self._wait_applied(ex, state, cid)
        assert state.applied is not None
        if not state.applied.ok:
            raise ExecutionStopped(state.applied.reason or "the grasp failed")
        session = GraspSession(plan, ex.job_id)
        dt = session.m.control_period_s

        def reading(v: list[float], i: int) -> TactileReading:
            if len(v) < 8:
                return TactileReading(0.0, (0.0, 0.0), 0.0)
            return TactileReading(v[4 * i], (v[4 * i + 1], v[4 * i + 2]), v[4 * i + 3])

        try:
            while not session.done:
                cmd = session.step(reading(state.tactile, 0), reading(state.tactile, 1))
                if cmd.phase in ("release", "done"):
                    break
                self._check_lease(ex)
                self._command(
                    self.cmd_pub,
                    state,
                    ex.job_id,
                    "gripper",
                    force_n=max(0.0, float(cmd.force_n)),
                    p_WG=list(cmd.p_WG),
                    v_WG=list(cmd.v_WG),
                    a_WG=list(cmd.a_WG),
                    phase=cmd.phase,
                    dt_s=dt,
                )
                state = self._fresh_state(ex, state.seq)
        finally:
            cid = self._command(self.cmd_pub, state, ex.job_id, "release")
        state = self._wait_applied(ex, state, cid)
        assert state.applied is not None
        return session.result(state.applied.ok, state.applied.reason, dict(state.applied.details))

    def execute_assembly(self, ex: _Execution, plan: Any) -> ExecResultMsg:
        raise ExecutionStopped(
            "this cell has no meso-scale probes: assembly plans are not executable here"
        )


def _plan_assembly(spec: AssembleJobSpec) -> Any:
    """The meso planner's plan for the spec (SI in, SI out), as the wire message."""
    from control_worker.meso.params import MesoUncertainty
    from control_worker.meso.planner import MesoTask, plan_assembly
    from server.protocol import AssemblyPlanMsg

    task = MesoTask(
        start=(spec.start.x, spec.start.y, spec.start.theta),
        tol_position=spec.tol_position_m,
        tol_theta=spec.tol_theta_rad,
    )
    plan = plan_assembly(task, MesoUncertainty())
    return AssemblyPlanMsg(success=bool(plan.success), reason=str(plan.reason), plan=plan.as_dict())

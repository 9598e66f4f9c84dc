"""The job state machine, written once (seed 001, Figure 5): perceive → plan → approve → execute.

The orchestrator runs it over Zenoh (``server.bus_io.ZenohPipelineIO``) and the cluttered-scene
experiment runs it in-process against the simulated cell (``server.cli.inprocess``): both give
``run_job`` a ``PipelineIO`` and an ``Approver``, so the sequence exists in this file only.

Sequences
- ``pick``: perceive → plan; while the plan carries a push (at most ``max_pushes``): approve →
  execute the push → perceive again → plan again; then approve the grasp → execute it (grasp,
  lift, transport, place under tactile force control).
- ``push``: perceive → plan → approve → execute.
- ``assemble``: plan → approve → execute (no camera: the meso planner works from the spec).

Stopping. ``ctx.stop_reason()`` is checked between steps; when it returns a reason the machine
calls ``io.stop(ctx, reason)`` and ends the job. The reason's prefix decides the terminal
state: ``"estop…"`` → ``estopped``, ``"cancel…"`` → ``cancelled``, anything else (e.g. "worker
lost: control") → ``failed``. An IO that blocks (``execute``) is expected to watch
``ctx.stop_reason`` itself and return early; the machine classifies the stop afterwards.

Approval. Every plan passes ``approve`` before it executes; ``plan_flag`` says whether it passed
its checks (the planner flags a push whose outcome band touches another object or reaches the
target in too few runs). ``AutoApprover`` (``approval: auto``) approves only plans that passed;
a flagged plan goes to the operator's approver given to it (the job waits, the flag as its
reason) or, without one, the job fails (``[orchestrator] flagged_auto = "fail"``).

Errors. Every exception raised by the IO or the approver ends the job ``failed`` with the step
and the exception text as the reason — never an exception out of ``run_job``.

This module imports only ``server.protocol`` and the standard library (DESIGN.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from pydantic import BaseModel

from server.protocol import (
    AssembleJobSpec,
    AssemblyPlanMsg,
    ExecResultMsg,
    GraspPlanMsg,
    JobState,
    PickJobSpec,
    PickPlanMsg,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
    TelemetryMsg,
)

JobSpecT = PickJobSpec | PushJobSpec | AssembleJobSpec
PlanT = PickPlanMsg | PushPlanMsg | AssemblyPlanMsg
ExecPlanT = PushPlanMsg | GraspPlanMsg | AssemblyPlanMsg
Decision = Literal["approve", "reject", "cancel", "refuse"]  # refuse: flagged, and auto may not


@dataclass
class JobContext:
    """What a step needs to know about the job it belongs to."""

    job_id: str
    cell: str
    approval: Literal["operator", "auto"]
    emit: Callable[
        [JobState, str, dict], None
    ]  # state, message, data → the orchestrator stores/streams it
    stop_reason: Callable[[], str | None]  # non-None when cancelled / e-stopped / a worker was lost


class PipelineIO(Protocol):
    """The one small IO interface between the machine and the workers/cell."""

    def perceive(self, ctx: JobContext) -> SceneEstimateMsg: ...

    def plan(
        self, ctx: JobContext, scene: SceneEstimateMsg | None, spec: JobSpecT, pushes_done: int
    ) -> PlanT: ...

    def execute(
        self, ctx: JobContext, plan: ExecPlanT, on_telemetry: Callable[[TelemetryMsg], None]
    ) -> ExecResultMsg: ...

    def stop(self, ctx: JobContext, reason: str) -> None: ...


class Approver(Protocol):
    def decide(self, ctx: JobContext, plan: BaseModel) -> Decision: ...


def plan_flag(plan: BaseModel) -> str | None:
    """Why ``plan`` did not pass its checks (the planner's flag), or None when it passed."""
    if isinstance(plan, PushPlanMsg) and plan.flagged:
        return plan.flag_reason or "flagged by the planner (no reason given)"
    if isinstance(plan, PickPlanMsg) and plan.push is not None:
        return plan_flag(plan.push)
    return None


class AutoApprover:
    """``approval: auto``: approves a plan that passed its checks. A flagged plan is handed to
    ``flagged`` (an operator's approver: the job waits for a person) or, when that is None,
    refused (the job fails with the flag as its reason)."""

    def __init__(self, flagged: Approver | None = None) -> None:
        self.flagged = flagged

    def decide(self, ctx: JobContext, plan: BaseModel) -> Decision:
        if plan_flag(plan) is None:
            return "approve"
        return "refuse" if self.flagged is None else self.flagged.decide(ctx, plan)


class ApproveAll:
    """Approves every plan, flagged or not: the in-process experiments, which measure what the
    planner and the controller do with each plan (not the service's approval policy)."""

    def decide(self, ctx: JobContext, plan: BaseModel) -> Decision:
        return "approve"


@dataclass(frozen=True)
class JobOutcome:
    """How a job ended: a terminal state, a reason, and what it produced.

    ``result`` always has ``pushes`` (pushes executed) and ``stage`` (the step the job ended in:
    perceive, plan, approve, execute_push, execute_grasp, execute, done); plus ``final`` (the
    last ``ExecResultMsg`` as a dict) when something was executed.
    """

    state: JobState
    reason: str
    result: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.state == JobState.succeeded


class _End(Exception):
    """Ends the job: raised inside the machine, turned into a JobOutcome by run_job."""

    def __init__(self, state: JobState, reason: str) -> None:
        super().__init__(reason)
        self.state = state
        self.reason = reason


def classify_stop(reason: str) -> JobState:
    """Terminal state for a stop reason (see the module docstring)."""
    r = reason.strip().lower()
    if r.startswith("estop") or r.startswith("e-stop"):
        return JobState.estopped
    if r.startswith("cancel"):
        return JobState.cancelled
    return JobState.failed


def _dump(model: BaseModel) -> dict[str, Any]:
    return model.model_dump(mode="json", by_alias=True)


class _Run:
    """One job's run; the steps share ctx, io, approver and the bookkeeping."""

    def __init__(self, ctx: JobContext, io: PipelineIO, approver: Approver) -> None:
        self.ctx, self.io, self.approver = ctx, io, approver
        self.pushes = 0
        self.stage = "start"
        self.final: ExecResultMsg | None = None

    # -- plumbing -------------------------------------------------------------------------------

    def check_stop(self) -> None:
        reason = self.ctx.stop_reason()
        if reason:
            self._safe_stop(reason)
            raise _End(classify_stop(reason), reason)

    def _safe_stop(self, reason: str) -> None:
        try:
            self.io.stop(self.ctx, reason)
        except Exception:  # noqa: BLE001 - stopping is best effort; the job ends anyway
            pass

    def call(self, stage: str, fn: Callable[[], Any]) -> Any:
        """Run one IO step; any exception fails the job with the step and the exception text."""
        self.stage = stage
        try:
            return fn()
        except _End:
            raise
        except Exception as exc:  # noqa: BLE001 - the contract: IO errors fail the job, never escape
            self._safe_stop(f"{stage} failed")
            raise _End(JobState.failed, f"{stage}: {type(exc).__name__}: {exc}") from exc

    # -- steps ----------------------------------------------------------------------------------

    def perceive(self) -> SceneEstimateMsg:
        self.check_stop()
        self.ctx.emit(JobState.perceiving, "perceiving the scene", {})
        scene = self.call("perceive", lambda: self.io.perceive(self.ctx))
        if not isinstance(scene, SceneEstimateMsg):
            raise _End(
                JobState.failed,
                f"perceive: returned {type(scene).__name__}, not a SceneEstimateMsg",
            )
        if not scene.success:
            raise _End(JobState.failed, f"perception failed: {scene.reason or 'no reason given'}")
        return scene

    def plan(self, scene: SceneEstimateMsg | None, spec: JobSpecT, expect: type) -> Any:
        self.check_stop()
        self.ctx.emit(JobState.planning, "planning", {"pushes_done": self.pushes})
        plan: Any = self.call("plan", lambda: self.io.plan(self.ctx, scene, spec, self.pushes))
        if not isinstance(plan, expect):
            raise _End(
                JobState.failed, f"plan: returned {type(plan).__name__}, expected {expect.__name__}"
            )
        if not getattr(plan, "success", False):
            raise _End(
                JobState.failed, f"no plan: {getattr(plan, 'reason', '') or 'no reason given'}"
            )
        return plan

    def approve(self, plan: BaseModel, what: str) -> None:
        self.check_stop()
        self.stage = "approve"
        flag = plan_flag(plan)
        data: dict[str, Any] = {"plan": _dump(plan)}
        message = f"awaiting approval of the {what}"
        if flag is not None:
            data["flag"] = flag
            message += f" (flagged: {flag})"
        self.ctx.emit(JobState.awaiting_approval, message, data)
        decision = self.call("approve", lambda: self.approver.decide(self.ctx, plan))
        if decision == "refuse":
            raise _End(
                JobState.failed,
                f"{what} not executed: flagged: {flag} (auto approval executes only plans that "
                "passed their checks)",
            )
        if decision == "reject":
            raise _End(JobState.rejected, f"{what} rejected by the operator")
        if decision == "cancel":
            self._safe_stop("cancelled at approval")
            raise _End(JobState.cancelled, f"cancelled while awaiting approval of the {what}")
        if decision != "approve":
            raise _End(JobState.failed, f"approver answered {decision!r}")
        self.check_stop()

    def execute(self, plan: ExecPlanT, stage: str, what: str) -> ExecResultMsg:
        self.ctx.emit(JobState.executing, f"executing the {what}", {"stage": stage})

        def on_telemetry(t: TelemetryMsg) -> None:
            self.ctx.emit(JobState.executing, "telemetry", {"telemetry": _dump(t)})

        result = self.call(stage, lambda: self.io.execute(self.ctx, plan, on_telemetry))
        if not isinstance(result, ExecResultMsg):
            raise _End(
                JobState.failed, f"{stage}: returned {type(result).__name__}, not an ExecResultMsg"
            )
        self.final = result
        # A stop that arrived during execution wins over the result it cut short.
        self.check_stop()
        if not result.success:
            if classify_stop(result.reason) is JobState.estopped:
                # The cell's latch ended the motion (an e-stop from the bus or a dashboard that
                # did not go through the orchestrator): the job was e-stopped, not a failure.
                raise _End(JobState.estopped, f"{what} stopped: {result.reason}")
            self._safe_stop(f"{what} failed")
            raise _End(JobState.failed, f"{what} failed: {result.reason or 'no reason given'}")
        return result

    # -- sequences ------------------------------------------------------------------------------

    def pick(self, spec: PickJobSpec) -> None:
        while True:
            scene = self.perceive()
            plan: PickPlanMsg = self.plan(scene, spec, PickPlanMsg)
            if plan.push is None:
                break
            if self.pushes >= spec.max_pushes:
                blocked = plan.grasp.reason or "no feasible grasp"
                raise _End(
                    JobState.failed,
                    f"grasp still blocked after {self.pushes} push(es)"
                    f" (max_pushes={spec.max_pushes}): {blocked}",
                )
            if not plan.push.success:
                raise _End(JobState.failed, f"no push can help: {plan.push.reason}")
            self.approve(plan, f"push of {plan.push.object_id}")
            self.execute(plan.push, "execute_push", f"push of {plan.push.object_id}")
            self.pushes += 1
        grasp = plan.grasp
        if not grasp.success or grasp.chosen is None:
            raise _End(JobState.failed, f"no feasible grasp: {grasp.reason or 'blocked'}")
        self.approve(plan, f"grasp of {grasp.target_id}")
        self.execute(grasp, "execute_grasp", f"grasp of {grasp.target_id}")

    def push(self, spec: PushJobSpec) -> None:
        scene = self.perceive()
        plan: PushPlanMsg = self.plan(scene, spec, PushPlanMsg)
        self.approve(plan, f"push of {plan.object_id}")
        self.execute(plan, "execute_push", f"push of {plan.object_id}")
        self.pushes = 1

    def assemble(self, spec: AssembleJobSpec) -> None:
        plan: AssemblyPlanMsg = self.plan(None, spec, AssemblyPlanMsg)
        self.approve(plan, "assembly plan")
        self.execute(plan, "execute", "assembly plan")


def run_job(ctx: JobContext, spec: JobSpecT, io: PipelineIO, approver: Approver) -> JobOutcome:
    """Step one job through its sequence; always returns a terminal ``JobOutcome``."""
    run = _Run(ctx, io, approver)
    try:
        if isinstance(spec, PickJobSpec):
            run.pick(spec)
        elif isinstance(spec, PushJobSpec):
            run.push(spec)
        elif isinstance(spec, AssembleJobSpec):
            run.assemble(spec)
        else:
            raise _End(JobState.failed, f"unknown job kind {type(spec).__name__}")
        state, reason, stage = JobState.succeeded, "done", "done"
    except _End as end:
        state, reason, stage = end.state, end.reason, run.stage
    except Exception as exc:  # noqa: BLE001 - e.g. ctx.emit raising: still end the job cleanly
        state, reason, stage = JobState.failed, f"internal: {type(exc).__name__}: {exc}", run.stage
    result: dict[str, Any] = {"pushes": run.pushes, "stage": stage}
    if run.final is not None:
        result["final"] = _dump(run.final)
    try:
        ctx.emit(state, reason, result)
    except Exception:  # noqa: BLE001 - the outcome is returned even if the sink failed
        pass
    return JobOutcome(state=state, reason=reason, result=result)

"""The job state machine against an in-memory fake IO (no workers, no sim)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest
from pydantic import BaseModel

from server.pipeline import AutoApprover, JobContext, classify_stop, run_job
from server.protocol import (
    TERMINAL_STATES,
    AssembleJobSpec,
    AssemblyPlanMsg,
    ExecResultMsg,
    GraspCandidateMsg,
    GraspPlanMsg,
    JobState,
    PickJobSpec,
    PickPlanMsg,
    Pose2D,
    Pose3D,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
    TelemetryMsg,
)

POSE = Pose3D(p=[0.0, 0.0, 0.04], q_wxyz=[1.0, 0.0, 0.0, 0.0])


def grasp(feasible: bool) -> GraspPlanMsg:
    cand = GraspCandidateMsg(
        X_WG=POSE,
        azimuth_rad=0.0,
        elevation_rad=1.57,
        feasible=feasible,
        clearance_m=0.01 if feasible else -0.01,
    )
    return GraspPlanMsg(
        target_id="apple",
        candidates=[cand],
        chosen=0 if feasible else None,
        width_m=0.08,
        success=feasible,
        reason="" if feasible else "blocked by brick_0",
    )


def push_plan(obj: str = "brick_0") -> PushPlanMsg:
    p = Pose2D(x=0.0, y=0.0, theta=0.0)
    return PushPlanMsg(
        object_id=obj,
        start=p,
        target=Pose2D(x=0.05, y=0.0, theta=0.0),
        pusher_start_W=[-0.05, 0.0],
        waypoints_W=[[0.05, 0.0]],
        pusher_path_W=[[-0.05, 0.0], [0.0, 0.0]],
        predicted=[p],
        push_length_m=0.05,
        expected_duration_s=10.0,
        success=True,
    )


@dataclass
class FakeIO:
    """Blocked for the first `blocked_rounds` plans, then a feasible grasp."""

    blocked_rounds: int = 0
    fail_on: str = ""
    flag: str = ""  # non-empty: every push plan is flagged with this reason
    exec_ok: bool = True
    exec_reason: str = "dropped"
    calls: list[str] = field(default_factory=list)
    stopped: list[str] = field(default_factory=list)
    rounds: int = 0

    def perceive(self, ctx: JobContext) -> SceneEstimateMsg:
        self.calls.append("perceive")
        if self.fail_on == "perceive":
            raise RuntimeError("camera unplugged")
        return SceneEstimateMsg(cell=ctx.cell, stamp_s=0.0, objects=[], success=True)

    def plan(self, ctx: JobContext, scene: Any, spec: Any, pushes_done: int) -> Any:
        self.calls.append(f"plan{pushes_done}")
        if isinstance(spec, AssembleJobSpec):
            return AssemblyPlanMsg(success=True, plan={"primitives": []})
        push = push_plan(spec.object_id if isinstance(spec, PushJobSpec) else "brick_0")
        if self.flag:
            push = push.model_copy(update={"flagged": True, "flag_reason": self.flag})
        if isinstance(spec, PushJobSpec):
            return push
        blocked = self.rounds < self.blocked_rounds
        self.rounds += 1
        return PickPlanMsg(
            target_id="apple",
            grasp=grasp(not blocked),
            push=push if blocked else None,
            success=True,
        )

    def execute(self, ctx: JobContext, plan: Any, on_telemetry: Any) -> ExecResultMsg:
        self.calls.append(f"exec:{type(plan).__name__}")
        on_telemetry(
            TelemetryMsg(
                job_id=ctx.job_id,
                seq=0,
                t_s=0.0,
                x=[0, 0, 0, 0],
                x_ref=[0, 0, 0, 0],
                u=[0.005, 0.0],
                mode="ST",
                costs={},
                statuses={},
                solve_ms=1.0,
                progress=0.5,
            )
        )
        return ExecResultMsg(
            job_id=ctx.job_id,
            success=self.exec_ok,
            reason="ok" if self.exec_ok else self.exec_reason,
            duration_s=1.0,
        )

    def stop(self, ctx: JobContext, reason: str) -> None:
        self.stopped.append(reason)


class Scripted:
    def __init__(self, *answers: str) -> None:
        self.answers = list(answers)
        self.seen: list[BaseModel] = []

    def decide(self, ctx: JobContext, plan: BaseModel) -> Any:
        self.seen.append(plan)
        return self.answers.pop(0)


def make_ctx(
    stop: list[str | None] | None = None,
) -> tuple[JobContext, list[tuple[JobState, str, dict]]]:
    events: list[tuple[JobState, str, dict]] = []
    stops = stop or []

    def stop_reason() -> str | None:
        return stops.pop(0) if stops else None

    ctx = JobContext("j1", "cell0", "auto", lambda s, m, d: events.append((s, m, d)), stop_reason)
    return ctx, events


def test_pick_without_push_goes_straight_to_grasp() -> None:
    ctx, events = make_ctx()
    io = FakeIO()
    out = run_job(ctx, PickJobSpec(), io, AutoApprover())
    assert out.state == JobState.succeeded and out.result["pushes"] == 0
    assert io.calls == ["perceive", "plan0", "exec:GraspPlanMsg"]
    states = [e[0] for e in events]
    assert states[:3] == [JobState.perceiving, JobState.planning, JobState.awaiting_approval]
    assert states[-1] == JobState.succeeded
    assert any(e[1] == "telemetry" for e in events)


def test_pick_pushes_then_perceives_again_then_grasps() -> None:
    ctx, _ = make_ctx()
    io = FakeIO(blocked_rounds=2)
    out = run_job(ctx, PickJobSpec(max_pushes=3), io, AutoApprover())
    assert out.state == JobState.succeeded and out.result["pushes"] == 2
    assert io.calls == [
        "perceive",
        "plan0",
        "exec:PushPlanMsg",
        "perceive",
        "plan1",
        "exec:PushPlanMsg",
        "perceive",
        "plan2",
        "exec:GraspPlanMsg",
    ]


def test_pick_fails_when_pushes_run_out() -> None:
    ctx, _ = make_ctx()
    io = FakeIO(blocked_rounds=5)
    out = run_job(ctx, PickJobSpec(max_pushes=1), io, AutoApprover())
    assert out.state == JobState.failed
    assert "after 1 push" in out.reason and "blocked by brick_0" in out.reason
    # grasp-only mode (max_pushes=0) never executes anything
    io0 = FakeIO(blocked_rounds=5)
    out0 = run_job(make_ctx()[0], PickJobSpec(max_pushes=0), io0, AutoApprover())
    assert out0.state == JobState.failed and io0.calls == ["perceive", "plan0"]


@pytest.mark.parametrize(
    ("answer", "state"),
    [("reject", JobState.rejected), ("cancel", JobState.cancelled), ("maybe", JobState.failed)],
)
def test_approval_decisions(answer: str, state: JobState) -> None:
    ctx, _ = make_ctx()
    io = FakeIO()
    out = run_job(ctx, PickJobSpec(), io, Scripted(answer))
    assert out.state == state
    assert not any(c.startswith("exec") for c in io.calls)


def test_operator_sees_push_plan_then_grasp_plan() -> None:
    ctx, events = make_ctx()
    appr = Scripted("approve", "approve")
    out = run_job(ctx, PickJobSpec(), FakeIO(blocked_rounds=1), appr)
    assert out.success
    assert [type(p).__name__ for p in appr.seen] == ["PickPlanMsg", "PickPlanMsg"]
    first = [e for e in events if e[0] == JobState.awaiting_approval][0]
    assert first[2]["plan"]["push"]["object_id"] == "brick_0"


@pytest.mark.parametrize(
    ("reason", "state"),
    [
        ("estop: operator", JobState.estopped),
        ("cancelled by user", JobState.cancelled),
        ("worker lost: control", JobState.failed),
    ],
)
def test_stop_reason_between_steps(reason: str, state: JobState) -> None:
    ctx, _ = make_ctx(stop=[None, None, reason])  # stop noticed at the third check
    io = FakeIO()
    out = run_job(ctx, PickJobSpec(), io, AutoApprover())
    assert out.state == state and out.reason == reason
    assert io.stopped == [reason]
    assert classify_stop(reason) == state


def test_io_exceptions_and_failed_results_end_the_job_failed() -> None:
    out = run_job(make_ctx()[0], PickJobSpec(), FakeIO(fail_on="perceive"), AutoApprover())
    assert (
        out.state == JobState.failed
        and "camera unplugged" in out.reason
        and out.result["stage"] == "perceive"
    )
    io = FakeIO(exec_ok=False)
    out = run_job(make_ctx()[0], PickJobSpec(), io, AutoApprover())
    assert (
        out.state == JobState.failed
        and "dropped" in out.reason
        and out.result["stage"] == "execute_grasp"
    )
    assert out.result["final"]["success"] is False and io.stopped


def test_execution_ended_by_the_cells_estop_latch_is_estopped() -> None:
    # The latch can reach the cell (bus broadcast) before any stop reason reaches the job.
    out = run_job(
        make_ctx()[0],
        PushJobSpec(object_id="brick_1"),
        FakeIO(exec_ok=False, exec_reason="estop"),
        AutoApprover(),
    )
    assert out.state == JobState.estopped and "estop" in out.reason


def test_push_and_assemble_sequences() -> None:
    io = FakeIO()
    out = run_job(make_ctx()[0], PushJobSpec(object_id="brick_1"), io, AutoApprover())
    assert out.success and io.calls == ["perceive", "plan0", "exec:PushPlanMsg"]
    io = FakeIO()
    out = run_job(make_ctx()[0], AssembleJobSpec(), io, AutoApprover())
    assert out.success and io.calls == ["plan0", "exec:AssemblyPlanMsg"]
    assert out.state in TERMINAL_STATES


@pytest.mark.parametrize("spec", [PushJobSpec(object_id="brick_0"), PickJobSpec(max_pushes=1)])
def test_auto_approval_refuses_a_flagged_plan(spec: Any) -> None:
    io = FakeIO(blocked_rounds=1, flag="touches brick_1")
    ctx, events = make_ctx()
    out = run_job(ctx, spec, io, AutoApprover())
    assert out.state == JobState.failed and "flagged: touches brick_1" in out.reason
    assert not [c for c in io.calls if c.startswith("exec")]
    waiting = [d for s, _, d in events if s == JobState.awaiting_approval]
    assert waiting and waiting[-1]["flag"] == "touches brick_1"


def test_auto_approval_hands_a_flagged_plan_to_the_operator() -> None:
    operator = Scripted("reject")
    io = FakeIO(flag="too few runs reach the target")
    out = run_job(make_ctx()[0], PushJobSpec(object_id="b"), io, AutoApprover(operator))
    assert out.state == JobState.rejected and len(operator.seen) == 1
    plain = Scripted()  # an unflagged plan never reaches the operator
    out = run_job(make_ctx()[0], PushJobSpec(object_id="b"), FakeIO(), AutoApprover(plain))
    assert out.success and not plain.seen

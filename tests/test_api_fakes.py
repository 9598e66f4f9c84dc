"""An in-memory fake world for the orchestrator tests: a PipelineIO and a Backend, no bus.

The fake IO answers like the workers would (wire messages from ``server.protocol``), executes
a push as ``periods`` telemetry periods of ``period_s`` wall seconds each and watches
``ctx.stop_reason`` every period, as the real ``ZenohPipelineIO`` must. Knobs let a test make
a step fail or block.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from server.app import create_app
from server.config import load_config
from server.pipeline import JobContext
from server.protocol import (
    AssemblyPlanMsg,
    ExecResultMsg,
    GraspCandidateMsg,
    GraspPlanMsg,
    ObjectEstimateMsg,
    PickPlanMsg,
    Pose2D,
    Pose3D,
    PushPlanMsg,
    SceneEstimateMsg,
    TelemetryMsg,
)


def _obj(oid: str, kind: str, x: float, y: float) -> ObjectEstimateMsg:
    return ObjectEstimateMsg(
        id=oid,
        kind=kind,
        X_WO=Pose3D(p=[x, y, 0.03], q_wxyz=[1, 0, 0, 0]),
        size_m=[0.06, 0.06, 0.06],
        confidence=0.9,  # type: ignore[arg-type]
    )


def push_plan(object_id: str = "brick_0") -> PushPlanMsg:
    return PushPlanMsg(
        object_id=object_id,
        start=Pose2D(x=0.4, y=0.0, theta=0.0),
        target=Pose2D(x=0.5, y=0.05, theta=0.0),
        pusher_start_W=[0.35, 0.0],
        waypoints_W=[[0.5, 0.05]],
        pusher_path_W=[[0.35, 0.0], [0.45, 0.05]],
        predicted=[Pose2D(x=0.4, y=0.0, theta=0.0), Pose2D(x=0.5, y=0.05, theta=0.0)],
        push_length_m=0.11,
        expected_duration_s=2.0,
        success=True,
    )


def grasp_plan(target: str = "apple_0") -> GraspPlanMsg:
    cand = GraspCandidateMsg(
        X_WG=Pose3D(p=[0.3, 0.1, 0.1], q_wxyz=[1, 0, 0, 0]),
        azimuth_rad=0.0,
        elevation_rad=0.5,
        feasible=True,
        clearance_m=0.02,
    )
    return GraspPlanMsg(target_id=target, candidates=[cand], chosen=0, width_m=0.08, success=True)


class FakeIO:
    def __init__(self, world: FakeBackend, cell: str) -> None:
        self.world, self.cell = world, cell

    def perceive(self, ctx: JobContext) -> SceneEstimateMsg:
        if self.world.fail_perceive:
            raise RuntimeError("perception worker did not answer")
        return SceneEstimateMsg(
            cell=self.cell,
            stamp_s=time.time(),
            objects=[_obj("apple_0", "apple", 0.3, 0.1), _obj("brick_0", "brick", 0.4, 0.0)],
            success=True,
        )

    def plan(self, ctx: JobContext, scene: Any, spec: Any, pushes_done: int) -> Any:
        if spec.kind == "pick":
            push = push_plan() if pushes_done < self.world.pushes_needed else None
            grasp = grasp_plan(spec.target if spec.target != "auto" else "apple_0")
            return PickPlanMsg(target_id=grasp.target_id, grasp=grasp, push=push, success=True)
        if spec.kind == "push":
            plan = push_plan(spec.object_id)
            if self.world.flag:  # the outcome band's verdict, as the planner would flag it
                plan = plan.model_copy(update={"flagged": True, "flag_reason": self.world.flag})
            return plan
        return AssemblyPlanMsg(success=True, plan={"primitives": ["dual_tip_push"], "n": 1})

    def execute(
        self, ctx: JobContext, plan: Any, on_telemetry: Callable[[TelemetryMsg], None]
    ) -> ExecResultMsg:
        t0 = time.monotonic()
        n = self.world.periods
        for i in range(n):
            reason = ctx.stop_reason()
            if reason:
                return ExecResultMsg(
                    job_id=ctx.job_id,
                    success=False,
                    reason=reason,
                    duration_s=time.monotonic() - t0,
                )
            with self.world.lock:
                self.world.commands.append((self.cell, ctx.job_id, i))
            on_telemetry(
                TelemetryMsg(
                    job_id=ctx.job_id,
                    seq=i,
                    t_s=i * 0.05,
                    x=[0.4 + 0.001 * i, 0.0, 0.0, 0.0],
                    x_ref=[0.4 + 0.001 * i, 0.0, 0.0, 0.0],
                    u=[0.05, 0.0],
                    mode="ST",
                    costs={"ST": 1.0, "SL": 2.0, "SR": None},
                    statuses={"ST": "solved"},
                    solve_ms=3.0 + (i % 3),
                    progress=(i + 1) / n,
                )
            )
            time.sleep(self.world.period_s)
        return ExecResultMsg(
            job_id=ctx.job_id,
            success=not self.world.fail_execute,
            reason="done" if not self.world.fail_execute else "slider lost",
            duration_s=time.monotonic() - t0,
            final=Pose2D(x=0.5, y=0.05, theta=0.0),
        )

    def stop(self, ctx: JobContext, reason: str) -> None:
        with self.world.lock:
            self.world.stops.append((self.cell, ctx.job_id, reason))


class FakeBackend:
    """Cells that always answer; presence set by the test."""

    def __init__(
        self, cells: tuple[str, ...] = ("cell0",), periods: int = 5, period_s: float = 0.01
    ) -> None:
        self.lock = threading.Lock()
        self.periods, self.period_s = periods, period_s
        self.pushes_needed = 0
        self.fail_perceive = False
        self.fail_execute = False
        self.no_frame = False  # the perception worker answers estimates without a camera frame
        self.flag = ""  # non-empty: push plans come back flagged with this reason
        self.commands: list[tuple[str, str, int]] = []
        self.stops: list[tuple[str, str, str]] = []
        self.latched: set[str] = set()
        self.alive = {(c, r, f"{r}-{c}") for c in cells for r in ("cell", "control", "perception")}
        self._lost: list[tuple[str, str, str]] = []
        self.closed = False

    def io(self, cell: str) -> FakeIO:
        return FakeIO(self, cell)

    def estop(self, cell: str | None, reason: str) -> dict[str, bool]:
        cells = [cell] if cell else sorted({c for c, _, _ in self.alive})
        self.latched |= set(cells)
        return {c: True for c in cells}

    def release(self, cell: str | None, source: str) -> dict[str, bool]:
        cells = [cell] if cell else sorted(self.latched)
        self.latched -= set(cells)
        return {c: True for c in cells}

    def latches(self, cells: list[str] | None) -> dict[str, bool]:
        with self.lock:
            live = {c for c, r, _ in self.alive if r == "cell"}
        return {c: c in self.latched for c in sorted(live) if cells is None or c in cells}

    def workers(self) -> list[dict[str, Any]]:
        with self.lock:
            return [{"cell": c, "role": r, "id": i} for c, r, i in sorted(self.alive)]

    def kill(self, cell: str, role: str) -> None:
        with self.lock:
            for w in [w for w in self.alive if w[0] == cell and w[1] == role]:
                self.alive.discard(w)
                self._lost.append(w)

    def lost(self) -> list[tuple[str, str, str]]:
        with self.lock:
            out, self._lost = self._lost, []
            return out

    def estimate(self, cell: str) -> SceneEstimateMsg:
        if not any(c == cell and r == "perception" for c, r, _ in self.alive):
            raise RuntimeError(f"no perception worker for {cell}")
        if self.no_frame:  # what the perception worker answers before the camera's first frame
            return SceneEstimateMsg(
                cell=cell, stamp_s=0.0, objects=[], success=False, reason="no frame from the cell"
            )
        return FakeIO(self, cell).perceive(None)  # type: ignore[arg-type]

    def camera_rgb(self, cell: str) -> Any:
        rng = np.random.default_rng(0)
        return rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)

    def watch_commands(
        self, cell: str, sink: Callable[[dict[str, Any]], None]
    ) -> Callable[[], None]:
        sink(
            {"cmd_id": f"{cell}-place", "valid_until_s": 1.0, "kind": "place", "p_WP": [0.35, 0.0]}
        )
        return lambda: None

    def close(self) -> None:
        self.closed = True


KEY = "test-key-0123456789"


def make_client(tmp: Path, backend: FakeBackend, key: str | None = KEY) -> TestClient:
    """A TestClient of the orchestrator app over ``backend``, its store in ``tmp``."""
    cfg = load_config(env={}, overrides={"orchestrator.data_dir": str(tmp)})
    return TestClient(
        create_app(cfg, backend, api_key=key), headers={"X-API-Key": key} if key else {}
    )

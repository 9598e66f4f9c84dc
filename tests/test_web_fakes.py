"""Test doubles for the dashboard tests, plus tests that they themselves are honest.

- ``FakeOrchestrator``: a FastAPI app on a real uvicorn server (127.0.0.1, port chosen at
  runtime) that serves the documented REST endpoints with schema-valid data built from
  ``server.protocol`` models, and a Zenoh peer (loopback, multicast off) that publishes the
  ``TelemetryMsg`` of each push every control period and obeys the e-stop between periods.
- ``ViserClient``: a Python client that speaks viser's websocket protocol (the pinned version's
  subprotocol, zstd-msgpack frames with binary buffers), sends the first camera message, keeps
  a model of the GUI and the scene, and clicks buttons, sets values, clicks scene nodes.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import msgspec
import numpy as np
import uvicorn
import viser
import websockets.sync.client
import zstandard
from fastapi import FastAPI, Header, HTTPException, Response
from fastapi.responses import StreamingResponse

from server import protocol as P

API_KEY = "test-key-123"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(pred: Callable[[], Any], timeout: float = 10.0, every: float = 0.02) -> Any:
    """Poll ``pred`` until it returns something truthy; raise with the last value on timeout."""
    end = time.monotonic() + timeout
    val = None
    while time.monotonic() < end:
        val = pred()
        if val:
            return val
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout} s (last value {val!r})")


# ---------------------------------------------------------------------------------------------
# Canned but schema-valid data
# ---------------------------------------------------------------------------------------------


def _pose3(x: float, y: float, z: float, yaw: float = 0.0) -> P.Pose3D:
    return P.Pose3D(p=[x, y, z], q_wxyz=[math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def fake_scene(cell: str) -> P.SceneEstimateMsg:
    objs = [
        P.ObjectEstimateMsg(
            id="apple_0",
            kind="apple",
            X_WO=_pose3(0.40, 0.05, 0.04),
            size_m=[0.08, 0.08, 0.08],
            confidence=0.93,
        ),
        P.ObjectEstimateMsg(
            id="apple_1",
            kind="apple",
            X_WO=_pose3(0.52, -0.16, 0.04),
            size_m=[0.078, 0.078, 0.078],
            confidence=0.88,
        ),
        P.ObjectEstimateMsg(
            id="apple_2",
            kind="apple",
            X_WO=_pose3(0.22, -0.20, 0.04),
            size_m=[0.08, 0.08, 0.08],
            confidence=0.81,
        ),
        P.ObjectEstimateMsg(
            id="brick_0",
            kind="brick",
            X_WO=_pose3(0.30, 0.05, 0.025, 0.2),
            size_m=[0.06, 0.12, 0.05],
            confidence=0.95,
        ),
        P.ObjectEstimateMsg(
            id="brick_1",
            kind="brick",
            X_WO=_pose3(0.22, -0.08, 0.025),
            size_m=[0.12, 0.06, 0.05],
            confidence=0.90,
        ),
    ]
    # Camera above the table looking down (OpenCV frame: z forward = -z of W).
    X_WC = P.Pose3D(p=[0.35, -0.45, 0.55], q_wxyz=[0.0, 0.9239, 0.0, 0.0])
    return P.SceneEstimateMsg(cell=cell, stamp_s=1.0, objects=objs, success=True, X_WC=X_WC)


def fake_plan(target: str, rng: np.random.Generator) -> P.PickPlanMsg:
    """apple_0: every grasp blocked by brick_0, so a push plan; apple_1: a direct grasp;
    apple_2: a push plan the planner flagged."""
    scene = {o.id: o for o in fake_scene("x").objects}
    t = scene[target]
    cands = []
    for k in range(8):
        az = 2 * math.pi * k / 8
        p = [t.X_WO.p[0] + 0.12 * math.cos(az), t.X_WO.p[1] + 0.12 * math.sin(az), 0.06]
        feasible = target == "apple_1" and k % 2 == 0
        cands.append(
            P.GraspCandidateMsg(
                X_WG=P.Pose3D(p=p, q_wxyz=[1, 0, 0, 0]),
                azimuth_rad=az,
                elevation_rad=0.3,
                feasible=feasible,
                clearance_m=0.02 if feasible else 0.004,
                blocked_by=[] if feasible else ["brick_0"],
            )
        )
    chosen = 0 if target == "apple_1" else None
    grasp = P.GraspPlanMsg(
        target_id=target,
        candidates=cands,
        chosen=chosen,
        width_m=0.085 if chosen is not None else None,
        success=chosen is not None,
        reason="" if chosen is not None else "every candidate blocked by brick_0",
    )
    if target == "apple_1":
        return P.PickPlanMsg(target_id=target, grasp=grasp, success=True)
    obst = "brick_0" if target == "apple_0" else "brick_1"
    o = scene[obst]
    x0, y0 = o.X_WO.p[0], o.X_WO.p[1]
    n = 20
    pred = [
        P.Pose2D(x=x0, y=y0 - 0.12 * i / (n - 1), theta=0.2 * (1 - i / (n - 1))) for i in range(n)
    ]
    band = [
        [
            P.Pose2D(x=p.x + float(e[0]) * i / n, y=p.y, theta=p.theta + float(e[1]))
            for i, p in enumerate(pred)
        ]
        for e in rng.normal(0, 0.01, size=(12, 2))
    ]
    flagged = target == "apple_2"
    push = P.PushPlanMsg(
        object_id=obst,
        start=pred[0],
        target=pred[-1],
        pusher_start_W=[x0, y0 + 0.08],
        waypoints_W=[[x0, y0 - 0.12]],
        pusher_path_W=[[x0, y0 + 0.08 - 0.12 * i / 9] for i in range(10)],
        predicted=pred,
        band=P.OutcomeBand(trajectories=band, success_fraction=0.4 if flagged else 0.92, runs=12),
        push_length_m=0.12,
        expected_duration_s=2.4,
        flagged=flagged,
        flag_reason="predicted success 40% is below 80%" if flagged else "",
        success=True,
    )
    return P.PickPlanMsg(target_id=target, grasp=grasp, push=push, success=True)


MESO_PLAN = {  # the shape of control_worker.meso.planner.MesoPlan.as_dict()
    "success": True,
    "reason": "",
    "part": {"length_m": 2.0e-3, "width_m": 0.9e-3},
    "slot": {"walls_m": [[[-0.5e-3, 1e-3], [-0.5e-3, -1e-3]], [[0.5e-3, 1e-3], [0.5e-3, -1e-3]]]},
    "start_X_WP": {"x_m": 2.06e-3, "y_m": 92e-6, "theta_rad": 0.087},
    "goal_X_WP": {"x_m": 0.0, "y_m": 0.0, "theta_rad": math.pi / 2},
    "steps": [
        {
            "primitive": "y-translation",
            "phase": "tilt",
            "probes": {
                "dtp_tips_start_m": [[3e-3, 1e-3], [3e-3, -1e-3]],
                "dtp_tips_end_m": [[2.5e-3, 1e-3], [2.5e-3, -1e-3]],
                "stp_m": None,
            },
            "predicted_X_WP": {"x_m": 1.6e-3, "y_m": 10e-6, "theta_rad": 0.5},
        },
        {
            "primitive": "rotation",
            "phase": "rotate",
            "probes": {
                "dtp_tips_start_m": [[2e-3, 1e-3], [2e-3, -1e-3]],
                "dtp_tips_end_m": [[1e-3, 1e-3], [1e-3, -1e-3]],
                "stp_m": [1e-3, -1e-3],
            },
            "predicted_X_WP": {"x_m": 0.0, "y_m": 0.0, "theta_rad": 1.5},
        },
    ],
}


def fake_frame(cell: str, width: int = 160, height: int = 120) -> tuple[P.FrameHeader, bytes]:
    """A ``cell/frame`` reply: the table plane z = 0 seen by the fake scene's camera."""
    X_WC = fake_scene(cell).X_WC
    assert X_WC is not None
    K = np.array([[150.0, 0, width / 2], [0, 150.0, height / 2], [0, 0, 1]])
    w, x, y, z = X_WC.q_wxyz
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    v, u = np.mgrid[0:height, 0:width]
    rays_W = (
        np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
        @ R.T
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(rays_W[..., 2] < 0, -X_WC.p[2] / rays_W[..., 2], np.nan).astype("<f4")
    rgb = np.full((height, width, 3), 200, np.uint8)
    arrays = [
        P.ArrayHeader(
            dtype="uint8",
            shape=[height, width, 3],
            encoding="rgb8",
            stamp_s=1.0,
            frame="C",
            offset=0,
        ),
        P.ArrayHeader(
            dtype="float32",
            shape=[height, width],
            encoding="depth_m_f32",
            stamp_s=1.0,
            frame="C",
            offset=rgb.nbytes,
        ),
    ]
    header = P.FrameHeader(
        cell=cell, camera="rgbd", stamp_s=1.0, K=K.tolist(), X_WC=X_WC, arrays=arrays
    )
    return header, rgb.tobytes() + depth.tobytes()


# ---------------------------------------------------------------------------------------------
# The fake orchestrator
# ---------------------------------------------------------------------------------------------


class _Uvicorn:
    """A real uvicorn server in a thread; ``port`` is the bound one (0 asks the OS)."""

    def __init__(self, app: FastAPI, port: int = 0) -> None:
        self.server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        wait_until(lambda: self.server.started, timeout=10)
        self.port = int(self.server.servers[0].sockets[0].getsockname()[1])

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


class FakeOrchestrator:
    """Documented endpoints, canned scene/plans, pushes that publish telemetry on Zenoh."""

    def __init__(self, period_s: float = 0.02, periods: int = 60) -> None:
        import zenoh

        self.period_s = period_s
        self.periods = periods
        self.jobs: dict[str, dict[str, Any]] = {}
        self.audit: list[tuple[str, str, str]] = []  # (action, job id, X-Operator)
        self.lock = threading.Lock()
        self.estop = threading.Event()
        self.estop_latched = threading.Event()
        self.estop_seq: dict[str, int] = {}  # job -> last telemetry seq published before the latch
        self.last_seq: dict[str, int] = {}
        self.rng = np.random.default_rng(7)
        self.refreshed: set[str] = set()
        # The world as perception sees it: a picked fruit leaves the table when
        # ``remove_picked`` is set, and the stored estimate changes only on a refresh.
        self.remove_picked = False
        self.picked: set[str] = set()
        self.scenes: dict[str, P.SceneEstimateMsg] = {}
        # Other cells' and jobs' telemetry interleaved with every period of a push (what a
        # dashboard subscribed to every cell receives).
        self.crosstalk = False
        self.telemetry: dict[str, list[dict[str, Any]]] = {}  # what the SSE stream replays
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_port()}"
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([self.zenoh_endpoint]))
        self.session = zenoh.open(c)

        def on_frame(query: Any) -> None:  # the cell's RGB-D frame query
            header, payload = fake_frame("cell0")
            query.reply(query.key_expr, payload, attachment=P.encode(header))

        self.frame_q = self.session.declare_queryable(
            P.key("cell0", "cell", P.CELL_FRAME), on_frame
        )
        self.bus_estops: list[P.EstopRequest] = []  # what reached the broadcast e-stop key
        self.estop_sub = self.session.declare_subscriber(
            P.ESTOP_ALL,
            lambda smp: self.bus_estops.append(P.decode(P.EstopRequest, smp.payload.to_bytes())),
        )
        self.app = self._build()
        self.http = _Uvicorn(self.app)
        self.url = f"http://127.0.0.1:{self.http.port}"

    def close(self) -> None:
        self.estop.set()
        self.http.stop()
        self.session.close()

    def restart_http(self) -> None:
        """Bring the REST API back on the same port after ``http.stop()``."""
        self.http = _Uvicorn(self.app, port=self.http.port)

    # -- the job "pipeline" ---------------------------------------------------------------------
    def _set(self, job_id: str, **kw: Any) -> None:
        with self.lock:
            self.jobs[job_id].update(kw, updated_at=time.time())

    def _plan_soon(self, job_id: str, target: str) -> None:
        def run() -> None:
            time.sleep(0.1)
            self._set(job_id, state="planning")
            time.sleep(0.1)
            plan = fake_plan(target, self.rng)
            plan_d = plan.model_dump(mode="json", by_alias=True)
            if self.jobs[job_id]["approval"] == "auto":
                self._set(job_id, plan=plan_d, state="executing")
                self._execute(job_id, plan)
            else:
                self._set(job_id, plan=plan_d, state="awaiting_approval")

        threading.Thread(target=run, daemon=True).start()

    def _execute(self, job_id: str, plan: P.PickPlanMsg) -> None:
        cell = self.jobs[job_id]["cell"]
        pub = self.session.declare_publisher(P.key(cell, "control", "telemetry"))
        push = plan.push
        x0 = push.start if push else P.Pose2D(x=0.0, y=0.0, theta=0.0)
        modes = ["ST"] * 20 + ["SL"] * 8 + ["ST"] * 12 + ["SR"] * 6
        try:
            for k in range(self.periods):
                if self.estop.is_set():  # obeyed between periods: at most the current one completes
                    self.estop_seq[job_id] = self.last_seq.get(job_id, -1)
                    self.estop_latched.set()
                    self._set(job_id, state="estopped", reason="e-stop")
                    return
                if self.jobs[job_id]["state"] == "cancelled":
                    return
                s = k / (self.periods - 1)
                ref = [x0.x, x0.y - 0.12 * s, x0.theta * (1 - s), 0.0]
                meas = [
                    ref[0] + 0.004 * math.sin(k / 5),
                    ref[1] + 0.002,
                    ref[2] + 0.01 * math.cos(k / 7),
                    0.003 * math.sin(k / 4),
                ]
                mode = modes[k % len(modes)]
                costs: dict[str, float | None] = {
                    "ST": 1.0 + 0.1 * math.sin(k / 3),
                    "SL": 1.3 + 0.1 * s,
                    "SR": None if k % 10 == 0 else 1.6,
                }
                tel = P.TelemetryMsg(
                    job_id=job_id,
                    seq=k,
                    t_s=k * self.period_s,
                    x=meas,
                    x_ref=ref,
                    u=[0.05, 0.01 * math.sin(k / 6)],
                    mode=mode,
                    costs=costs,
                    statuses={"ST": "solved", "SL": "solved", "SR": "infeasible"},
                    solve_ms=3.0 + (k % 7) * 0.4,
                    progress=(k + 1) / self.periods,
                )
                pub.put(P.encode(tel))
                if self.crosstalk:
                    for c, jid, dx in (("cell1", "job-of-cell1", 1.0), (cell, "stale-job", -1.0)):
                        far = tel.model_copy(
                            update={
                                "job_id": jid,
                                "x": [meas[0] + dx, *meas[1:]],
                                "seq": 10_000 + k,
                            }
                        )
                        self.session.put(P.key(c, "control", "telemetry"), P.encode(far))
                self.telemetry.setdefault(job_id, []).append(tel.model_dump(mode="json"))
                self.last_seq[job_id] = k
                self._set(job_id, progress=tel.progress)
                time.sleep(self.period_s)
            if self.remove_picked:
                self.picked.add(self.jobs[job_id]["fruit"])
            self._set(
                job_id,
                state="succeeded",
                reason="pushed brick and picked the fruit",
                progress=1.0,
                result={"success": True, "duration_s": self.periods * self.period_s},
            )
        finally:
            pub.undeclare()

    def _assemble(self, body: P.JobRequest) -> dict[str, Any]:
        jid = uuid.uuid4().hex[:8]
        now = time.time()
        plan = P.AssemblyPlanMsg(success=True, plan=MESO_PLAN).model_dump(
            mode="json", by_alias=True
        )
        with self.lock:
            self.jobs[jid] = {
                "id": jid,
                "kind": "assemble",
                "cell": body.cell,
                "approval": body.approval,
                "request": body.model_dump(mode="json"),
                "state": "awaiting_approval",
                "reason": "",
                "plan": plan,
                "progress": 0.0,
                "result": None,
                "created_at": now,
                "updated_at": now,
            }
        return self.jobs[jid]

    # -- the app -----------------------------------------------------------------------------------
    def _build(self) -> FastAPI:
        app = FastAPI()

        def auth(key: str | None) -> None:
            if key != API_KEY:
                raise HTTPException(401, "missing or bad API key")

        def job(job_id: str) -> dict[str, Any]:
            if job_id not in self.jobs:
                raise HTTPException(404, f"no job {job_id}")
            return self.jobs[job_id]

        @app.get("/healthz")
        def healthz() -> dict[str, Any]:
            return {"ok": True, "estop": self.estop.is_set()}

        @app.post("/jobs", status_code=201)
        def submit(body: P.JobRequest, x_api_key: str | None = Header(None)) -> dict[str, Any]:
            auth(x_api_key)
            if self.estop.is_set():
                raise HTTPException(409, "e-stop is latched")
            if isinstance(body.spec, P.AssembleJobSpec):
                return self._assemble(body)
            if not isinstance(body.spec, P.PickJobSpec):
                raise HTTPException(422, "the fake plans pick and assemble jobs")
            target = body.spec.target if body.spec.target != "auto" else "apple_1"
            if target not in {o.id for o in fake_scene(body.cell).objects if o.kind == "apple"}:
                raise HTTPException(422, f"unknown fruit {target}")
            jid = uuid.uuid4().hex[:8]
            now = time.time()
            with self.lock:
                self.jobs[jid] = {
                    "id": jid,
                    "kind": "pick",
                    "fruit": target,
                    "cell": body.cell,
                    "approval": body.approval,
                    "request": body.model_dump(mode="json"),
                    "state": "queued",
                    "reason": "",
                    "plan": None,
                    "progress": 0.0,
                    "result": None,
                    "created_at": now,
                    "updated_at": now,
                }
            self._plan_soon(jid, target)
            return self.jobs[jid]

        @app.get("/jobs")
        def jobs(x_api_key: str | None = Header(None)) -> list[dict[str, Any]]:
            auth(x_api_key)
            with self.lock:
                return [dict(j, plan=None) for j in self.jobs.values()]  # summaries: no plan

        @app.get("/jobs/{job_id}")
        def get_job(job_id: str, x_api_key: str | None = Header(None)) -> dict[str, Any]:
            auth(x_api_key)
            return job(job_id)

        def transition(job_id: str, action: str, who: str | None) -> dict[str, Any]:
            j = job(job_id)
            if j["state"] in {s.value for s in P.TERMINAL_STATES} or (
                action != "cancel" and j["state"] != "awaiting_approval"
            ):
                raise HTTPException(409, f"job {job_id} is {j['state']}, cannot {action}")
            self.audit.append((action, job_id, who or ""))
            if action == "approve":
                self._set(job_id, state="executing")
                plan = P.PickPlanMsg.model_validate(j["plan"])
                threading.Thread(target=self._execute, args=(job_id, plan), daemon=True).start()
            else:
                self._set(
                    job_id,
                    state="rejected" if action == "reject" else "cancelled",
                    reason=f"{action}ed by operator",
                )
            return self.jobs[job_id]

        for action in ("approve", "reject", "cancel"):

            def route(
                job_id: str,
                x_api_key: str | None = Header(None),
                x_operator: str | None = Header(None),
                _a: str = action,
            ) -> dict[str, Any]:
                auth(x_api_key)
                return transition(job_id, _a, x_operator)

            app.post(f"/jobs/{{job_id}}/{action}")(route)

        @app.get("/estop")
        def estop_status(x_api_key: str | None = Header(None)) -> dict[str, Any]:
            auth(x_api_key)
            return {"all": self.estop.is_set(), "cells": ["cell0"] if self.estop.is_set() else []}

        @app.post("/estop")
        def estop(
            body: dict[str, Any] | None = None, x_api_key: str | None = Header(None)
        ) -> dict[str, Any]:
            auth(x_api_key)
            self.audit.append(("estop", "", (body or {}).get("source", "")))
            self.estop.set()
            running = [j for j in self.jobs.values() if j["state"] == "executing"]
            if running:  # answer once motion is latched off, like the cell's e-stop query
                self.estop_latched.wait(2.0)
            return {"latched": True}

        @app.post("/estop/release")
        def release(
            body: dict[str, Any] | None = None, x_api_key: str | None = Header(None)
        ) -> dict[str, Any]:
            auth(x_api_key)
            self.estop.clear()
            self.estop_latched.clear()
            # Like the orchestrator: release every cell's latch on the bus (an explicit request).
            req = P.EstopReleaseRequest(source=(body or {}).get("source") or "fake-orchestrator")
            for _ in self.session.get(
                P.key("*", "cell", P.CELL_ESTOP_RELEASE), payload=P.encode(req), timeout=3.0
            ):
                pass
            return {"latched": False}

        @app.get("/workers")
        def workers(x_api_key: str | None = Header(None)) -> list[dict[str, Any]]:
            auth(x_api_key)
            return [
                {"cell": c, "role": r, "id": f"{r}-{c}", "alive": True}
                for c in ("cell0", "cell1")
                for r in ("cell", "perception", "control")
            ]

        @app.get("/scene")
        def scene(
            cell: str = "cell0", refresh: bool = False, x_api_key: str | None = Header(None)
        ) -> dict[str, Any]:
            auth(x_api_key)
            if refresh:
                self.refreshed.add(cell)
            if cell not in self.refreshed:  # like the service: no estimate until perception ran
                raise HTTPException(404, f"no scene estimate of {cell} yet")
            if refresh or cell not in self.scenes:
                est = fake_scene(cell)
                kept = [o for o in est.objects if o.id not in self.picked]
                self.scenes[cell] = est.model_copy(update={"objects": kept})
            return self.scenes[cell].model_dump(mode="json", by_alias=True)

        @app.get("/jobs/{job_id}/events")
        def events(job_id: str, x_api_key: str | None = Header(None)) -> StreamingResponse:
            auth(x_api_key)
            job(job_id)

            def gen() -> Iterator[str]:
                sent = 0
                while True:
                    ended = self.jobs[job_id]["state"] in {s.value for s in P.TERMINAL_STATES}
                    new = self.telemetry.get(job_id, [])[sent:]
                    for t in new:
                        yield f"event: telemetry\ndata: {json.dumps(t)}\n\n"
                    sent += len(new)
                    if ended:
                        data = json.dumps({"state": self.jobs[job_id]["state"]})
                        yield f"event: job\nid: 1\ndata: {data}\n\n"
                        return
                    yield ": keep-alive\n\n"
                    time.sleep(0.05)

            return StreamingResponse(gen(), media_type="text/event-stream")

        @app.get("/jobs/{job_id}/recording")
        def recording(job_id: str, x_api_key: str | None = Header(None)) -> Response:
            auth(x_api_key)
            j = job(job_id)
            return Response(
                content=b"\x89MCAP0\r\n" + json.dumps(j).encode(),
                media_type="application/octet-stream",
            )

        return app


# ---------------------------------------------------------------------------------------------
# A client that speaks viser's websocket protocol
# ---------------------------------------------------------------------------------------------


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """Messages of one server frame: zstd msgpack, then 8-byte aligned raw buffers that replace
    ``{"__binary_index": i, "dtype": ...}`` placeholders."""
    n_raw = int.from_bytes(frame[:8], "little")
    n_z = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_z], max_output_size=n_raw)
    )
    bufs = []
    off = 16 + n_z
    for n in inner.get("binaryBufferLengths", ()):
        off += (8 - off % 8) % 8
        bufs.append(frame[off : off + n])
        off += n

    def fill(v: Any) -> Any:
        if isinstance(v, dict):
            if "__binary_index" in v:
                return np.frombuffer(
                    bufs[v["__binary_index"]], dtype=np.dtype(v.get("dtype", "<f8"))
                )
            return {k: fill(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fill(x) for x in v]
        return v

    return [fill(m) for m in inner["messages"]]


class ViserClient:
    """One headless "browser": connects, replays, sends its camera, then tracks GUI and scene."""

    def __init__(self, port: int) -> None:
        self.ws = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )  # type: ignore[list-item]
        self.gui: dict[str, dict[str, Any]] = {}
        self.scene: dict[str, dict[str, Any]] = {}
        self.notifications: list[dict[str, Any]] = []
        self.downloads: list[dict[str, Any]] = []
        self.lights: list[dict[str, Any]] = []  # EnableLightsMessage: enabled, cast_shadow
        self.lock = threading.RLock()  # _read holds it over a frame, _apply per message
        self.replayed = threading.Event()
        self.closed = False
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        assert self.replayed.wait(10), "no ReplayDoneMessage from the dashboard"
        # A client counts as connected only after its first camera message.
        self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": [0.5, -0.8, 0.8],
                "fov": 1.0,
                "near": 0.01,
                "far": 100.0,
                "image_height": 800,
                "image_width": 1280,
                "look_at": [0.3, 0.0, 0.0],
                "up_direction": [0.0, 0.0, 1.0],
            }
        )

    def close(self) -> None:
        self.closed = True
        self.ws.close()
        self.thread.join(timeout=5)

    def send(self, msg: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(msg))

    def _read(self) -> None:
        try:
            while True:
                raw = self.ws.recv()
                if isinstance(raw, bytes):
                    with self.lock:  # one frame is one update: readers never see half of it
                        for m in decode_frame(raw):
                            self._apply(m)
        except Exception:
            if not self.closed:
                raise

    def _apply(self, m: dict[str, Any]) -> None:
        t = m["type"]
        with self.lock:
            if t == "ReplayDoneMessage":
                self.replayed.set()
            elif t.startswith("Gui") and "uuid" in m and "props" in m:
                self.gui[m["uuid"]] = {
                    "type": t,
                    "props": dict(m["props"]),
                    "value": m.get("value"),
                    "container": m.get("container_uuid"),
                }
            elif t == "GuiUpdateMessage" and m["uuid"] in self.gui:
                for k, v in m["updates"].items():
                    if k == "value":
                        self.gui[m["uuid"]]["value"] = v
                    else:
                        self.gui[m["uuid"]]["props"][k] = v
            elif t == "GuiRemoveMessage":
                self.gui.pop(m["uuid"], None)
            elif t in ("NotificationShowMessage", "NotificationUpdateMessage"):
                self.notifications.append(dict(m["props"]))
            elif t == "FileTransferStartDownload":
                self.downloads.append(m)
            elif t == "EnableLightsMessage":
                self.lights.append(m)
            elif "name" in m and "props" in m and t.endswith("Message") and not t.startswith("Gui"):
                self.scene[m["name"]] = {"type": t, "props": dict(m["props"]), "visible": True}
            elif t == "SceneNodeUpdateMessage" and m["name"] in self.scene:
                self.scene[m["name"]]["props"].update(m["updates"])
            elif t == "SetPositionMessage" and m["name"] in self.scene:
                self.scene[m["name"]]["position"] = tuple(m["position"])
            elif t == "SetOrientationMessage" and m["name"] in self.scene:
                self.scene[m["name"]]["wxyz"] = tuple(m["wxyz"])
            elif t == "SetSceneNodeVisibilityMessage" and m["name"] in self.scene:
                self.scene[m["name"]]["visible"] = m["visible"]
            elif t == "RemoveSceneNodeMessage":
                self.scene.pop(m["name"], None)

    # -- queries ---------------------------------------------------------------------------------
    def find(self, label: str, kind: str | None = None) -> dict[str, Any]:
        """The GUI element with ``label`` (markdown: none; use ``markdown_containing``)."""
        with self.lock:
            hits = [
                dict(g, uuid=u)
                for u, g in self.gui.items()
                if g["props"].get("label") == label and (kind is None or g["type"] == kind)
            ]
        assert hits, f"no GUI element labelled {label!r}"
        return hits[0]

    def markdown(self) -> list[str]:
        with self.lock:
            return [
                g["props"].get("_markdown", "")
                for g in self.gui.values()
                if g["type"] == "GuiMarkdownMessage"
            ]

    def markdown_containing(self, text: str) -> str | None:
        return next((md for md in self.markdown() if text in md), None)

    def uplot(self, title: str) -> list[np.ndarray]:
        with self.lock:
            for g in self.gui.values():
                if g["type"] == "GuiUplotMessage" and g["props"].get("title") == title:
                    return [np.asarray(a) for a in g["props"]["data"]]
        raise AssertionError(f"no chart titled {title!r}")

    def titles(self) -> list[str]:
        with self.lock:
            return [n.get("title", "") for n in self.notifications]

    # -- actions -----------------------------------------------------------------------------------
    def click(self, label: str) -> None:
        self.send(
            {
                "type": "GuiUpdateMessage",
                "uuid": self.find(label)["uuid"],
                "updates": {"value": True},
            }
        )

    def set_value(self, label: str, value: Any) -> None:
        self.send(
            {
                "type": "GuiUpdateMessage",
                "uuid": self.find(label)["uuid"],
                "updates": {"value": value},
            }
        )

    def click_node(self, name: str) -> None:
        self.send(
            {
                "type": "SceneNodeClickMessage",
                "name": name,
                "instance_index": None,
                "ray_origin": [0.4, 0.05, 1.0],
                "ray_direction": [0.0, 0.0, -1.0],
                "screen_pos": [0.5, 0.5],
                "modifier": None,
                "owner": "",
            }
        )


# ---------------------------------------------------------------------------------------------
# The fakes are honest: their data validates against the wire contract
# ---------------------------------------------------------------------------------------------


def test_fake_data_is_schema_valid() -> None:
    rng = np.random.default_rng(0)
    P.decode(P.SceneEstimateMsg, P.encode(fake_scene("cell0")))
    for t in ("apple_0", "apple_1", "apple_2"):
        plan = fake_plan(t, rng)
        assert P.PickPlanMsg.model_validate(plan.model_dump(mode="json", by_alias=True)) == plan
    assert fake_plan("apple_1", rng).push is None and fake_plan("apple_2", rng).push.flagged  # type: ignore[union-attr]

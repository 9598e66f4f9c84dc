"""The REST API of the orchestrator (FastAPI, served by uvicorn on 127.0.0.1:8000 by default).

Every operation except ``/healthz`` needs ``X-API-Key``; the key is generated on first start
and stored with the data (``<data_dir>/api_key``, mode 0600) unless the config sets one, and is
compared in constant time, before the body is read. ``/docs`` (Swagger UI) and
``/openapi.json`` are served without the key to loopback clients only (the machine that runs the
service); Swagger's *Authorize* sends the key to every operation. From any other host
``/openapi.json`` needs the key and ``/docs`` is 404.

Errors: 401 missing or wrong key; 404 unknown job, or a cell that is neither configured nor
alive; 405 a method the path does not have (``Allow`` lists every one; ``OPTIONS`` answers 204
with it); 409 a transition the job's state does not allow (approve when not awaiting approval,
cancel of a finished job, a job for an e-stopped cell); 413 a body over 64 KiB; 422 a bad body
or parameter (NaN and ±Infinity included), or an ``Idempotency-Key`` reused with another body;
503 a worker did not answer. Every status is declared in the OpenAPI schema.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import os
import secrets
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any, Literal

from fastapi import APIRouter, Body, Depends, FastAPI, Header, HTTPException, Path, Query, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.security import APIKeyHeader
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ConfigDict, Field
from pydantic.json_schema import models_json_schema
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.config import Config
from server.metrics import CONTENT_TYPE, Metrics
from server.orchestrator import (
    Backend,
    Conflict,
    Orchestrator,
    OrchestratorSettings,
    UnknownCell,
    request_problem,
)
from server.protocol import (
    TERMINAL_STATES,
    JobEvent,
    JobRequest,
    JobSpec,
    JobState,
    SceneEstimateMsg,
    TelemetryMsg,
    json_safe,
)
from server.store import IdempotencyConflict, JobNotFound, JobRecord, JobStore

API_KEY_FILE = "api_key"
VERSION = "0.1.0"
MAX_BODY_BYTES = 64 * 1024  # a job request is a few hundred bytes; 64 KiB is generous
PUBLIC_PATHS = frozenset({"/healthz"})
LOOPBACK_PATHS = frozenset({"/docs", "/openapi.json"})  # no key from the service's own host

# -- API key ----------------------------------------------------------------------------------


def api_key_for(cfg: Config) -> str:
    """The service's API key: from the config, else the stored one, else a new one (stored)."""
    if cfg.orchestrator.api_key:
        return cfg.orchestrator.api_key
    d = cfg.data_path
    d.mkdir(parents=True, exist_ok=True)
    p = d / API_KEY_FILE
    if p.is_file():
        key = p.read_text().strip()
        if key:
            return key
    key = secrets.token_urlsafe(32)
    # O_EXCL: when two processes start at once, one writes and the other reads its key.
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return p.read_text().strip()
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    return key


# -- response models --------------------------------------------------------------------------


class ErrorBody(BaseModel):
    detail: str


class JobView(BaseModel):
    """A job as the API shows it: state, plan, progress, result, reason, timestamps (Unix s).

    A stored job whose request no longer validates (written by an older version) is shown with
    ``corrupt`` set to why, ``spec`` null and the stored request in ``raw_request``."""

    model_config = ConfigDict(extra="forbid")
    id: str
    kind: Literal["pick", "push", "assemble"] | None = Field(description="null: corrupt row")
    cell: str
    approval: Literal["operator", "auto"] | None = Field(description="null: corrupt row")
    spec: JobSpec | None = Field(description="null when the stored request is corrupt")
    corrupt: str = Field(default="", description="why the stored request does not validate")
    raw_request: dict[str, Any] | None = Field(
        default=None, description="the stored request as it is, when it is corrupt"
    )
    state: JobState
    reason: str = Field(description="why the job ended (empty while it runs)")
    plan: dict[str, Any] | None = Field(description="the latest plan (what an operator approves)")
    progress: float = Field(ge=0.0, le=1.0)
    result: dict[str, Any] | None
    created_at: float
    updated_at: float
    started_at: float | None
    ended_at: float | None


class WorkerView(BaseModel):
    cell: str
    role: str
    id: str
    health: dict[str, Any] | None = None


class EstopBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    cell: str | None = Field(
        default=None, pattern=r"^[A-Za-z0-9_\-]{1,32}$", description="None: every cell"
    )
    source: str = Field(
        default="operator", min_length=1, max_length=64, description="who asks (logged)"
    )


class ApproveBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    override: bool = Field(
        default=False,
        description="approve a plan that failed its checks (flagged); needs an X-Operator header, "
        "and both are recorded in the job's events",
    )


class EstopResult(BaseModel):
    cells: dict[str, bool] = Field(
        description="cell -> the cell confirmed the latch (or its release)"
    )
    all_confirmed: bool


class EstopStatus(BaseModel):
    all: bool
    cells: list[str]


class Health(BaseModel):
    ok: bool
    version: str


def _view(job: JobRecord) -> JobView:
    problem = request_problem(job.request)
    spec = JobRequest.model_validate(job.request).spec if problem is None else None
    return JobView(
        id=job.id,
        kind=job.kind if job.kind in ("pick", "push", "assemble") else None,  # type: ignore[arg-type]
        cell=job.cell,
        approval=job.approval if job.approval in ("operator", "auto") else None,  # type: ignore[arg-type]
        spec=spec,
        corrupt=problem or "",
        raw_request=job.request if problem is not None else None,
        state=job.state,
        reason=job.reason,
        plan=job.plan,
        progress=job.progress,
        result=job.result,
        created_at=job.created_at,
        updated_at=job.updated_at,
        started_at=job.started_at,
        ended_at=job.ended_at,
    )


def _event(ev: Any) -> dict[str, Any]:
    return JobEvent(
        seq=ev.seq, ts=ev.ts, state=ev.state, message=ev.message, data=ev.data
    ).model_dump(mode="json")


def _err(description: str) -> dict[str, Any]:
    """An error response documented as JSON explicitly: on streaming and file routes FastAPI
    would otherwise document it with the route's own media type."""
    return {
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}},
    }


_E401: dict[int | str, dict[str, Any]] = {401: _err("missing or wrong X-API-Key")}
_E404: dict[int | str, dict[str, Any]] = {404: _err("no job with this id")}
_E404_CELL: dict[int | str, dict[str, Any]] = {
    404: _err("the cell is neither configured nor alive on the bus")
}
_E413: dict[int | str, dict[str, Any]] = {413: _err(f"the body is over {MAX_BODY_BYTES} bytes")}
_E409: dict[int | str, dict[str, Any]] = {409: _err("not allowed in the job's current state")}
_E503: dict[int | str, dict[str, Any]] = {503: _err("no worker or cell answered")}
_E422: dict[int | str, dict[str, Any]] = {
    422: {
        "description": "Validation Error",
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/HTTPValidationError"}}
        },
    }
}


def _sse_event(name: str, model: str) -> dict[str, Any]:
    return {
        "type": "object",
        "required": ["event", "data"],
        "properties": {
            "event": {"const": name},
            "id": {"type": "string"},
            "data": {
                "type": "string",
                "contentMediaType": "application/json",
                "contentSchema": {"$ref": f"#/components/schemas/{model}"},
            },
        },
    }


# One item of the event stream (OpenAPI 3.2 ``itemSchema`` of a sequential media type).
_SSE_ITEM: dict[str, Any] = {
    "oneOf": [_sse_event("job", "JobEvent"), _sse_event("telemetry", "TelemetryMsg")]
}

# An optional body is documented as optional, not as "object or null": generated clients
# (openapi-python-client) then leave it out when it is not given instead of failing on it.
_OPTIONAL_ESTOP = Body(default_factory=lambda: EstopBody())
_OPTIONAL_APPROVE = Body(default_factory=lambda: ApproveBody())

JobId = Path(min_length=1, max_length=64, description="job id")
CellName = r"^[A-Za-z0-9_\-]{1,32}$"


def _is_loopback(scope: Scope) -> bool:
    client = scope.get("client")
    try:
        return client is not None and ipaddress.ip_address(client[0]).is_loopback
    except ValueError:  # "testclient" and other non-addresses
        return False


async def _send_json(
    send: Send, status: int, body: dict[str, Any], headers: list[tuple[bytes, bytes]]
) -> None:
    data = json.dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": data})


class Gate:
    """ASGI middleware in front of every route, before anything reads the body:

    1. the API key (401), so a malformed body without a key is a 401, not a parser's 422;
    2. methods: ``OPTIONS`` answers 204 and a method the path lacks 405, both with an ``Allow``
       that lists every method of the path (Starlette's own 405 names one route's only);
    3. the body size (413 over ``MAX_BODY_BYTES``), from ``Content-Length`` and, for a body
       without one (chunked), counted as it streams in; the body is then handed on buffered.
    """

    def __init__(self, app: ASGIApp, key: bytes, routes: Callable[[], list[Any]]) -> None:
        self.app, self.key, self.routes = app, key, routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        headers = dict(scope["headers"])
        if path not in PUBLIC_PATHS and not (path in LOOPBACK_PATHS and _is_loopback(scope)):
            got = headers.get(b"x-api-key")
            if got is None or not secrets.compare_digest(got, self.key):
                await _send_json(
                    send,
                    401,
                    {"detail": "missing or wrong X-API-Key"},
                    [(b"www-authenticate", b"APIKey")],
                )
                return
        allowed = self._allowed(scope)
        method: str = scope["method"]
        if allowed and (method == "OPTIONS" or method not in allowed):
            allow = ", ".join(sorted(allowed | {"OPTIONS"}))
            if method == "OPTIONS":
                await send(
                    {
                        "type": "http.response.start",
                        "status": 204,
                        "headers": [(b"allow", allow.encode())],
                    }
                )
                await send({"type": "http.response.body", "body": b""})
            else:
                await _send_json(
                    send,
                    405,
                    {"detail": f"{method} is not allowed on {path}; allowed: {allow}"},
                    [(b"allow", allow.encode())],
                )
            return
        length = headers.get(b"content-length")
        if length is not None:
            if not length.isdigit():
                await _send_json(send, 400, {"detail": "bad Content-Length"}, [])
                return
            if int(length) > MAX_BODY_BYTES:
                await self._too_large(send)
                return
        if length is None and b"transfer-encoding" not in headers:
            await self.app(scope, receive, send)
            return
        body = bytearray()
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                return  # the client went away
            body += msg.get("body", b"")
            if len(body) > MAX_BODY_BYTES:
                await self._too_large(send)
                return
            if not msg.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()  # e.g. http.disconnect, which a stream waits for

        await self.app(scope, replay, send)

    def _allowed(self, scope: Scope) -> set[str]:
        """Every method of the routes whose path matches (empty: no route has this path)."""
        out: set[str] = set()
        for route in self.routes():
            methods = getattr(route, "methods", None)
            if not methods:
                continue
            match, _ = route.matches({**scope, "method": next(iter(methods))})
            if match == Match.FULL:
                out |= set(methods)
        return out

    @staticmethod
    async def _too_large(send: Send) -> None:
        await _send_json(
            send, 413, {"detail": f"the request body is over {MAX_BODY_BYTES} bytes"}, []
        )


def create_app(
    cfg: Config,
    backend: Backend | Callable[[], Backend] | None = None,
    api_key: str | None = None,
) -> FastAPI:
    """The app; its lifespan opens the store (recovering it), the backend and the job threads.

    ``backend`` defaults to the Zenoh bus (``server.bus_backend.ZenohBackend``) built from
    ``cfg``; tests pass a fake or a factory of one.
    """
    key = api_key or api_key_for(cfg)
    key_bytes = key.encode()
    header = APIKeyHeader(
        name="X-API-Key", auto_error=False, description="the key printed by `pushpick up`"
    )

    def require_key(x_api_key: str | None = Depends(header)) -> None:
        if x_api_key is None or not secrets.compare_digest(x_api_key.encode(), key_bytes):
            raise HTTPException(
                401, "missing or wrong X-API-Key", headers={"WWW-Authenticate": "APIKey"}
            )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        data = cfg.data_path
        data.mkdir(parents=True, exist_ok=True)
        store = JobStore(data / "jobs.sqlite3")
        if backend is None:
            from server.bus_backend import ZenohBackend

            be: Backend = ZenohBackend.from_config(cfg)
        elif callable(backend) and not hasattr(backend, "io"):
            be = backend()
        else:
            be = backend  # type: ignore[assignment]
        metrics = Metrics(store.count_by, lambda: _alive_counts(be))
        store.on_end = metrics.job_ended
        if hasattr(be, "latency_sink"):
            be.latency_sink = lambda c, r, op, sec: metrics.bus_latency.labels(
                cell=c, role=r, op=op
            ).observe(sec)
        orch = Orchestrator(
            store,
            be,
            metrics,
            OrchestratorSettings(
                recordings_dir=(data / "recordings") if cfg.recording.enabled else None,
                max_image_width=cfg.recording.max_image_width,
                approval_timeout_s=cfg.orchestrator.approval_timeout_s,
                flagged_auto=cfg.orchestrator.flagged_auto,
                cells=tuple(cfg.cell_names),
            ),
        )
        app.state.orch = orch
        app.state.store = store
        app.state.metrics = metrics
        orch.start()
        try:
            yield
        finally:
            await asyncio.to_thread(orch.shutdown)
            be.close()
            store.close()

    app = FastAPI(
        title="pushpick orchestrator",
        version=VERSION,
        description=__doc__,
        lifespan=lifespan,
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
        # operationId = the route's name (submit_job, get_job, ...): generated clients get
        # those names instead of FastAPI's default submit_jobs_post.
        generate_unique_id_function=lambda route: route.name,
    )
    api = APIRouter(dependencies=[Depends(require_key)], responses=_E401)
    # FastAPI nests an included router's routes; Gate matches paths against both lists.
    app.add_middleware(Gate, key=key_bytes, routes=lambda: [*app.router.routes, *api.routes])

    def orch_of(request: Request) -> Orchestrator:
        return request.app.state.orch

    async def existing_job(request: Request, job_id: str = JobId) -> str:
        """404 before a streaming response starts (a generator cannot change its status)."""
        await asyncio.to_thread(request.app.state.store.get, job_id)
        return job_id

    @app.exception_handler(JobNotFound)
    async def _not_found(request: Request, exc: JobNotFound) -> JSONResponse:
        return JSONResponse({"detail": f"no job {exc.args[0]}"}, status_code=404)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, which may hold NaN: not JSON, it became a 500.
        return JSONResponse({"detail": json_safe(jsonable_encoder(exc.errors()))}, status_code=422)

    @app.exception_handler(UnknownCell)
    async def _unknown_cell(request: Request, exc: UnknownCell) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(request: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(IdempotencyConflict)
    async def _idem(request: Request, exc: IdempotencyConflict) -> JSONResponse:
        return JSONResponse(
            {"detail": f"Idempotency-Key {exc.args[0]!r} was used with a different request body"},
            status_code=422,
        )

    # -- public -----------------------------------------------------------------------------

    @app.get(
        "/healthz", response_model=Health, tags=["service"], summary="liveness (no API key needed)"
    )
    async def healthz() -> Health:
        return Health(ok=True, version=VERSION)

    # -- jobs -------------------------------------------------------------------------------

    @api.post(
        "/jobs",
        status_code=201,
        response_model=JobView,
        tags=["jobs"],
        summary="submit a pick, push or assemble job",
        responses={
            200: {
                "model": JobView,
                "description": "replay: this Idempotency-Key created the job before",
            },
            404: _err("the cell is neither configured nor alive on the bus"),
            409: _err("the cell is e-stopped"),
            **_E413,
            422: {"description": "bad body, or the Idempotency-Key was used with another body"},
        },
    )
    async def submit_job(
        body: JobRequest,
        request: Request,
        response: Response,
        idempotency_key: str | None = Header(
            default=None,
            alias="Idempotency-Key",
            min_length=1,
            max_length=200,
            description="resubmitting with the same key and body returns the first job, unchanged",
        ),
    ) -> JobView:
        job, created = await asyncio.to_thread(orch_of(request).submit, body, idempotency_key)
        response.headers["Location"] = f"/jobs/{job.id}"
        if not created:
            response.status_code = 200
            response.headers["Idempotent-Replayed"] = "true"
        return _view(job)

    @api.get(
        "/jobs", response_model=list[JobView], tags=["jobs"], summary="list jobs, newest first"
    )
    async def list_jobs(
        request: Request,
        state: JobState | None = None,
        kind: Literal["pick", "push", "assemble"] | None = None,
        cell: str | None = Query(default=None, pattern=r"^[A-Za-z0-9_\-]{1,32}$"),
        limit: int = Query(default=100, ge=1, le=1000),
        offset: int = Query(default=0, ge=0, le=1_000_000_000),
    ) -> list[JobView]:
        store: JobStore = request.app.state.store
        jobs = await asyncio.to_thread(
            store.list_jobs, state.value if state else None, kind, cell, limit, offset
        )
        return [_view(j) for j in jobs]

    @api.get(
        "/jobs/{job_id}", response_model=JobView, tags=["jobs"], responses=_E404, summary="one job"
    )
    async def get_job(request: Request, job_id: str = JobId) -> JobView:
        return _view(await asyncio.to_thread(request.app.state.store.get, job_id))

    for action, doc in (
        ("approve", "approve the plan awaiting approval (execution starts)"),
        ("reject", "reject the plan awaiting approval (the job ends rejected)"),
        ("cancel", "cancel a queued or running job (motion is stopped first)"),
    ):
        _add_transition(api, orch_of, action, doc)

    @api.get(
        "/jobs/{job_id}/events",
        response_class=EventSourceResponse,
        tags=["jobs"],
        responses={
            **_E404,
            **_E422,
            200: {
                "description": "server-sent events: `job` (id = event seq, data = JobEvent) for "
                "every stored event, `telemetry` (data = TelemetryMsg) every control period; the "
                "stream ends after the terminal event. Resume with Last-Event-ID.",
                "content": {"text/event-stream": {"itemSchema": _SSE_ITEM}},
            },
        },
        summary="stream the job's events (SSE)",
    )
    async def stream_job_events(
        request: Request,
        job_id: str = Depends(existing_job),
        last_event_id: str | None = Header(default=None, alias="Last-Event-ID", max_length=18),
        after: int = Query(default=0, ge=0, le=2**62, description="replay events with seq > after"),
        follow: bool = Query(default=True, description="false: send the stored events and end"),
    ) -> AsyncIterator[ServerSentEvent]:
        orch = orch_of(request)
        store: JobStore = request.app.state.store
        last = after
        if last_event_id is not None and last_event_id.isdigit():
            last = max(last, int(last_event_id))
        lst = orch.listen(job_id, asyncio.get_running_loop())
        try:
            # The store is the truth and the listener only wakes us: a job event whose seq skips
            # ahead (two threads broadcast outside the store's lock) is preceded by the stored
            # events it skipped. The stream ends on the terminal *event*, not when the job reads
            # as ended, so what was queued before it (telemetry, the terminal event) still goes out.
            ended = (await asyncio.to_thread(store.get, job_id)).terminal
            for ev in await asyncio.to_thread(store.events, job_id, last):
                last = ev.seq
                yield ServerSentEvent(data=_event(ev), event="job", id=str(ev.seq))
                if ev.state in TERMINAL_STATES:
                    return
            if ended or not follow:
                return
            while True:
                kind, item = await lst.queue.get()
                if kind == "telemetry":
                    yield ServerSentEvent(data=item, event="telemetry")
                    continue
                if item.seq <= last:
                    continue
                skipped = (
                    await asyncio.to_thread(store.events, job_id, last)
                    if item.seq > last + 1
                    else []
                )
                for ev in [e for e in skipped if e.seq < item.seq] + [item]:
                    last = ev.seq
                    yield ServerSentEvent(data=_event(ev), event="job", id=str(ev.seq))
                    if ev.state in TERMINAL_STATES:
                        return
        finally:
            orch.unlisten(job_id, lst)

    @api.get(
        "/jobs/{job_id}/recording",
        tags=["jobs"],
        response_class=FileResponse,
        responses={
            200: {
                "description": "the job's MCAP file (opens in Foxglove)",
                "content": {
                    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
                },
            },
            **_E404,
            409: _err("the job is still running (the file is not finished)"),
            **_E422,
        },
        summary="download the job's MCAP recording",
    )
    async def get_job_recording(request: Request, job_id: str = JobId) -> FileResponse:
        path = await asyncio.to_thread(orch_of(request).recording, job_id)
        if path is None:
            raise HTTPException(404, f"job {job_id} has no recording")
        return FileResponse(path, media_type="application/octet-stream", filename=f"{job_id}.mcap")

    # -- cells, workers, scene --------------------------------------------------------------

    @api.get(
        "/workers",
        response_model=list[WorkerView],
        tags=["service"],
        summary="live processes (liveliness)",
    )
    async def list_workers(request: Request) -> list[WorkerView]:
        ws = await asyncio.to_thread(orch_of(request).backend.workers)
        return [WorkerView(**w) for w in ws]

    @api.get(
        "/scene",
        response_model=SceneEstimateMsg,
        tags=["service"],
        responses={**_E503, 404: _err("no estimate of this cell yet")},
        summary="the latest scene estimate of a cell",
    )
    async def get_scene(
        request: Request,
        cell: str = Query(default="cell0", pattern=r"^[A-Za-z0-9_\-]{1,32}$"),
        refresh: bool = Query(
            default=False, description="ask perception for a new estimate (idle cell only)"
        ),
    ) -> SceneEstimateMsg:
        try:
            got = await asyncio.to_thread(orch_of(request).scene, cell, refresh)
        except Exception as exc:  # noqa: BLE001 - a worker that does not answer is a 503, not a 500
            raise HTTPException(503, f"no scene estimate from {cell}: {exc}") from None
        if got is None:
            raise HTTPException(404, f"no scene estimate of {cell} yet")
        return got

    @api.post(
        "/estop",
        response_model=EstopResult,
        tags=["safety"],
        responses={**_E503, **_E404_CELL, **_E413},
        summary="e-stop one or every cell",
    )
    async def estop(request: Request, body: EstopBody = _OPTIONAL_ESTOP) -> EstopResult:
        return await _latch_call(orch_of(request), body, release=False)

    @api.post(
        "/estop/release",
        response_model=EstopResult,
        tags=["safety"],
        responses={**_E503, **_E404_CELL, **_E413},
        summary="release the e-stop latch",
    )
    async def release_estop(request: Request, body: EstopBody = _OPTIONAL_ESTOP) -> EstopResult:
        return await _latch_call(orch_of(request), body, release=True)

    @api.get(
        "/estop",
        response_model=EstopStatus,
        tags=["safety"],
        summary="cells the orchestrator holds e-stopped",
    )
    async def get_estop(request: Request) -> EstopStatus:
        return EstopStatus(**orch_of(request).estopped_cells())

    @api.get(
        "/metrics",
        tags=["service"],
        response_class=Response,
        responses={
            200: {
                "content": {CONTENT_TYPE.split(";")[0]: {"schema": {"type": "string"}}},
                "description": "Prometheus text format",
            }
        },
        summary="Prometheus metrics",
    )
    async def get_metrics(request: Request) -> Response:
        body = await asyncio.to_thread(request.app.state.metrics.render)
        return Response(body, media_type=CONTENT_TYPE)

    # The key is checked by Gate (loopback clients need none here); not in the router, whose
    # dependency would ask every client for it.
    @app.get("/openapi.json", include_in_schema=False)
    async def openapi(request: Request) -> JSONResponse:
        return JSONResponse(request.app.openapi())

    @app.get("/docs", include_in_schema=False)
    async def docs(request: Request) -> HTMLResponse:
        if not _is_loopback(request.scope):
            raise HTTPException(404, "Not Found")
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="pushpick orchestrator",
            swagger_ui_parameters={"persistAuthorization": True},
        )

    app.include_router(api)
    base_openapi = app.openapi

    def openapi_with_required_tags() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = _require_discriminators(base_openapi())
            comps = doc.setdefault("components", {}).setdefault("schemas", {})
            comps["ErrorBody"] = ErrorBody.model_json_schema()
            # The SSE items' data (not a response model, so FastAPI does not list them).
            _, defs = models_json_schema(
                [(JobEvent, "serialization"), (TelemetryMsg, "serialization")],
                ref_template="#/components/schemas/{model}",
                by_alias=True,
            )
            for name, sch in defs.get("$defs", {}).items():
                comps.setdefault(name, sch)
            # A body that is not even text (bad UTF-8) is answered 400 by FastAPI before validation.
            for item in doc.get("paths", {}).values():
                for op in item.values():
                    if isinstance(op, dict) and "requestBody" in op:
                        op["responses"].setdefault("400", _err("the body could not be parsed"))
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi_with_required_tags  # type: ignore[method-assign]
    return app


async def _latch_call(orch: Orchestrator, body: EstopBody, release: bool) -> EstopResult:
    """Set or release the e-stop latch off the event loop: an unknown cell is a 404, a latch
    the cells did not confirm a 503."""
    orch.require_known(body.cell)
    call, what = (orch.release, "release") if release else (orch.estop, "e-stop")
    try:
        res = await asyncio.to_thread(call, body.cell, body.source)
    except Exception as exc:  # noqa: BLE001 - a bus that does not confirm is a 503, not a 500
        raise HTTPException(503, f"{what} not confirmed: {exc}") from None
    return EstopResult(**res)


def _require_discriminators(doc: dict[str, Any]) -> dict[str, Any]:
    """Mark each discriminated union's tag (``kind``) required in its member schemas.

    pydantic refuses a union member without its tag even when the member model gives the tag
    a default, but the generated schema does not list it as required; clients generated from
    the schema (and schemathesis) would send bodies the API then rejects.
    """
    comps = doc.get("components", {}).get("schemas", {})

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            disc = node.get("discriminator")
            if isinstance(disc, dict) and "propertyName" in disc:
                for ref in disc.get("mapping", {}).values():
                    member = comps.get(ref.rsplit("/", 1)[-1])
                    if member is not None:
                        req = member.setdefault("required", [])
                        if disc["propertyName"] not in req:
                            req.append(disc["propertyName"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(doc)
    return doc


def _add_transition(
    api: APIRouter, orch_of: Callable[[Request], Orchestrator], action: str, doc: str
) -> None:
    operator_header = Header(
        default=None,
        alias="X-Operator",
        max_length=64,
        description="who acts (e.g. the dashboard's client id); logged in the job's events",
    )

    async def transition(
        request: Request, job_id: str = JobId, operator: str | None = operator_header
    ) -> JobView:
        orch = orch_of(request)
        job = await asyncio.to_thread(getattr(orch, action), job_id, operator)
        return _view(job)

    async def approve(
        request: Request,
        job_id: str = JobId,
        operator: str | None = operator_header,
        body: ApproveBody = _OPTIONAL_APPROVE,
    ) -> JobView:
        override = body.override
        job = await asyncio.to_thread(orch_of(request).approve, job_id, operator, override)
        return _view(job)

    if action == "approve":
        transition = approve  # type: ignore[assignment]

    transition.__name__ = f"{action}_job"
    api.add_api_route(
        f"/jobs/{{job_id}}/{action}",
        transition,
        methods=["POST"],
        name=f"{action}_job",
        response_model=JobView,
        tags=["jobs"],
        responses={**_E404, **_E409, **(_E413 if action == "approve" else {})},
        summary=doc,
    )


def _alive_counts(backend: Backend) -> dict[tuple[str, str], int]:
    out: dict[tuple[str, str], int] = {}
    try:
        for w in backend.workers():
            k = (w["cell"], w["role"])
            out[k] = out.get(k, 0) + 1
    except Exception:  # noqa: BLE001 - a scrape never fails on presence
        pass
    return out

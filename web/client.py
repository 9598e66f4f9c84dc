"""A small httpx client of the orchestrator's public REST API, as the dashboard uses it.

Every call returns an ``ApiResult`` instead of raising: the dashboard turns a failure (the
orchestrator is down, a 409 for a job that is no longer waiting, a 401 for a bad key) into a
visible notification, never a stack trace. Job resources are read tolerantly (``JobView``)
because the dashboard only needs a handful of their fields.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx
from pydantic import BaseModel, ValidationError

from server import protocol as P


@dataclass(frozen=True)
class ApiResult:
    """Outcome of one REST call: ``ok`` with ``data``, or a one-line ``error``."""

    ok: bool
    status: int | None
    data: Any = None
    error: str = ""


@dataclass(frozen=True)
class JobView:
    """The fields of a job resource (``GET /jobs/{id}``) that the dashboard shows."""

    id: str
    state: str
    kind: str
    cell: str
    target: str
    reason: str
    progress: float | None
    plan: dict[str, Any] | None
    result: dict[str, Any] | None
    created: str
    updated: str
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def terminal(self) -> bool:
        return self.state in {s.value for s in P.TERMINAL_STATES}

    @property
    def waiting(self) -> bool:
        return self.state == P.JobState.awaiting_approval.value


def _first(d: dict[str, Any], *names: str, default: Any = None) -> Any:
    for n in names:
        if n in d and d[n] is not None:
            return d[n]
    return default


def parse_job(d: dict[str, Any]) -> JobView:
    """Read a job resource; names the orchestrator may use for the same thing are accepted."""
    spec = d.get("spec") or (d.get("request") or {}).get("spec") or {}
    target = (
        spec.get("target") if isinstance(spec.get("target"), str) else spec.get("object_id", "")
    )
    plan = _first(d, "plan", "pending_plan")
    result = _first(d, "result", "outcome")
    progress = _first(d, "progress")
    return JobView(
        id=str(_first(d, "id", "job_id", default="")),
        state=str(_first(d, "state", "status", default="unknown")),
        kind=str(_first(d, "kind", default=spec.get("kind", ""))),
        cell=str(_first(d, "cell", default=(d.get("request") or {}).get("cell", ""))),
        target=str(target or ""),
        reason=str(_first(d, "reason", "message", default="")),
        progress=float(progress) if isinstance(progress, int | float) else None,
        plan=plan if isinstance(plan, dict) else None,
        result=result if isinstance(result, dict) else None,
        created=str(_first(d, "created_at", "created", default="")),
        updated=str(_first(d, "updated_at", "updated", default="")),
        raw=d,
    )


def parse_plan(d: dict[str, Any] | None) -> BaseModel | None:
    """The wire model of a plan dict: pick, push or assembly plan, or None if none fits."""
    if not d:
        return None
    models: list[type[BaseModel]] = [P.PickPlanMsg, P.PushPlanMsg, P.GraspPlanMsg]
    assembly = getattr(P, "AssemblyPlanMsg", None)
    if assembly is not None:
        models.append(assembly)
    for model in models:
        try:
            return model.model_validate(d)
        except ValidationError:
            continue
    return None


class ApiClient:
    """Synchronous client of the REST API; one instance per dashboard (httpx pools connections)."""

    def __init__(
        self,
        base_url: str,
        api_key: str,
        timeout_s: float = 3.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(
            base_url=self.base_url,
            headers={"X-API-Key": api_key},
            timeout=timeout_s,
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    # -- the one IO method: everything goes through here ------------------------------------
    def request(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        headers: dict[str, str] | None = None,
        params: dict[str, str] | None = None,
    ) -> ApiResult:
        try:
            r = self._http.request(method, path, json=json, headers=headers, params=params)
        except httpx.TimeoutException:
            return ApiResult(
                False, None, error=f"orchestrator at {self.base_url} did not answer in time"
            )
        except httpx.HTTPError as exc:
            return ApiResult(
                False,
                None,
                error=f"orchestrator at {self.base_url} unreachable ({type(exc).__name__})",
            )
        try:
            body: Any = r.json() if r.content else None
        except ValueError:
            body = r.text
        if r.is_success:
            return ApiResult(True, r.status_code, data=body)
        return ApiResult(
            False, r.status_code, data=body, error=f"HTTP {r.status_code}: {_detail(body)}"
        )

    # -- endpoints ----------------------------------------------------------------------------
    def healthz(self) -> ApiResult:
        return self.request("GET", "/healthz")

    def jobs(self) -> ApiResult:
        """``data`` becomes a list of ``JobView`` (accepts a bare list or ``{"jobs": [...]}``)."""
        res = self.request("GET", "/jobs")
        if not res.ok:
            return res
        items = (
            res.data.get("jobs", res.data.get("items", []))
            if isinstance(res.data, dict)
            else res.data
        )
        if not isinstance(items, list):
            return ApiResult(False, res.status, error="GET /jobs: unexpected body")
        return ApiResult(
            True, res.status, data=[parse_job(j) for j in items if isinstance(j, dict)]
        )

    def job(self, job_id: str) -> ApiResult:
        res = self.request("GET", f"/jobs/{job_id}")
        if res.ok and isinstance(res.data, dict):
            return ApiResult(True, res.status, data=parse_job(res.data))
        return res

    def submit_pick(
        self, cell: str, target: str, approval: str = "operator", client: str = ""
    ) -> ApiResult:
        body = P.JobRequest.model_validate(
            {"cell": cell, "approval": approval, "spec": {"kind": "pick", "target": target}}
        ).model_dump(mode="json")
        res = self.request("POST", "/jobs", json=body, headers=_who(client))
        if res.ok and isinstance(res.data, dict):
            return ApiResult(True, res.status, data=parse_job(res.data))
        return res

    def transition(self, job_id: str, action: str, client: str = "") -> ApiResult:
        """``approve``, ``reject`` or ``cancel``; a 409 means the job is not in a state for it."""
        if action not in ("approve", "reject", "cancel"):
            raise ValueError(f"unknown job action {action!r}")
        return self.request("POST", f"/jobs/{job_id}/{action}", headers=_who(client))

    def estop(self, client: str = "", cell: str | None = None) -> ApiResult:
        """Latch every cell (or ``cell``) off; answered once the cells confirmed."""
        return self.request("POST", "/estop", json=_estop_body(client, cell), headers=_who(client))

    def estop_release(self, client: str = "", cell: str | None = None) -> ApiResult:
        return self.request(
            "POST", "/estop/release", json=_estop_body(client, cell), headers=_who(client)
        )

    def estop_status(self) -> ApiResult:
        """``data`` True when any cell is held e-stopped (``GET /estop``), None if unknown."""
        res = self.request("GET", "/estop")
        if not res.ok or not isinstance(res.data, dict):
            return ApiResult(res.ok, res.status, data=None, error=res.error)
        return ApiResult(
            True, res.status, data=bool(res.data.get("all")) or bool(res.data.get("cells"))
        )

    def workers(self) -> ApiResult:
        return self.request("GET", "/workers")

    def scene(self, cell: str, refresh: bool = False) -> ApiResult:
        """Latest estimate of ``cell`` as a ``SceneEstimateMsg`` (``data`` None when there is none
        yet); ``refresh`` asks perception for a new one (slow; the orchestrator refuses it while
        the cell is busy)."""
        params = {"cell": cell} if cell else {}
        if refresh:
            params["refresh"] = "true"
        res = self.request("GET", "/scene", params=params or None)
        if res.status == 404:
            return ApiResult(True, 404, data=None)  # no estimate yet
        if not res.ok or res.data is None:
            return res
        body = res.data
        if isinstance(body, dict) and "objects" not in body:
            # A map of cell -> estimate, or a wrapper {"scene": ...}.
            body = body.get("scene", body.get(cell))
        if body is None:
            return ApiResult(True, res.status, data=None)
        try:
            return ApiResult(True, res.status, data=P.SceneEstimateMsg.model_validate(body))
        except ValidationError as exc:
            return ApiResult(
                False,
                res.status,
                error=f"GET /scene: not a scene estimate ({exc.error_count()} errors)",
            )

    def stream_events(self, job_id: str, read_timeout_s: float = 30.0) -> Iterator[tuple[str, str]]:
        """(event, data) of ``GET /jobs/{id}/events`` (server-sent events) until the server ends
        the stream (the job ended); raises ``httpx.HTTPError`` on a broken connection."""
        timeout = httpx.Timeout(self._http.timeout.connect, read=read_timeout_s)
        with self._http.stream("GET", f"/jobs/{job_id}/events", timeout=timeout) as r:
            r.raise_for_status()
            event, data = "message", list[str]()
            for line in r.iter_lines():
                if not line:  # a blank line ends one event
                    if data:
                        yield event, "\n".join(data)
                    event, data = "message", []
                elif not line.startswith(":"):  # ':' lines are keep-alive comments
                    k, _, v = line.partition(":")
                    v = v[1:] if v.startswith(" ") else v
                    if k == "event":
                        event = v
                    elif k == "data":
                        data.append(v)

    def recording(self, job_id: str) -> ApiResult:
        """The job's MCAP file; ``data`` is its bytes."""
        try:
            r = self._http.get(f"/jobs/{job_id}/recording")
        except httpx.HTTPError as exc:
            return ApiResult(
                False,
                None,
                error=f"orchestrator at {self.base_url} unreachable ({type(exc).__name__})",
            )
        if not r.is_success:
            return ApiResult(False, r.status_code, error=f"HTTP {r.status_code}")
        return ApiResult(True, r.status_code, data=r.content)

    def recording_url(self, job_id: str) -> str:
        return f"{self.base_url}/jobs/{job_id}/recording"


def _estop_body(client: str, cell: str | None) -> dict[str, Any]:
    body: dict[str, Any] = {"source": (client or "dashboard")[:64]}
    if cell:
        body["cell"] = cell
    return body


def _who(client: str) -> dict[str, str] | None:
    # Who did what: the orchestrator may log this header; the dashboard logs it too.
    return {"X-Operator": client} if client else None


def _detail(body: Any) -> str:
    if isinstance(body, dict) and "detail" in body:
        d = body["detail"]
        if isinstance(d, list):  # FastAPI validation errors
            return "; ".join(str(e.get("msg", e)) if isinstance(e, dict) else str(e) for e in d)
        return str(d)
    return str(body)[:200] if body else "no detail"

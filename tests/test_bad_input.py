"""Bad input and limits: what the REST API and the bus models refuse, and a store that no bad
row can break. Each test names the failure it guards against."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from test_api import PUSH, TERMINAL, submit, wait_state
from test_api_fakes import KEY, FakeBackend, make_client

from server import protocol as P
from server.app import MAX_BODY_BYTES
from server.store import JobStore

NAN_PUSH = (
    '{"approval":"operator","spec":{"kind":"push","object_id":"brick_0",'
    '"target":{"x":NaN,"y":0,"theta":0}}}'
)


def _post_raw(c: TestClient, body: str | bytes, **headers: str):
    return c.post("/jobs", content=body, headers={"Content-Type": "application/json", **headers})


# -- 1. non-finite numbers ----------------------------------------------------------------------


def test_nan_push_is_refused_and_the_job_list_keeps_working(client: TestClient) -> None:
    # The reproduction: it was a 500, the job stored with x = null and every later
    # GET /jobs a 500.
    r = _post_raw(client, NAN_PUSH)
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == "x" for e in r.json()["detail"])
    assert client.get("/jobs").status_code == 200
    assert client.get("/jobs").json() == []  # nothing was stored


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_422_in_every_float_of_a_request(
    client: TestClient, literal: str
) -> None:
    bodies = [
        f'{{"spec":{{"kind":"push","object_id":"b","target":{{"x":0.1,"y":{literal}}}}}}}',
        f'{{"spec":{{"kind":"push","object_id":"b","waypoints_W":[[0.1,{literal}]]}}}}',
        f'{{"spec":{{"kind":"assemble","tol_position_m":{literal}}}}}',
        f'{{"spec":{{"kind":"assemble","start":{{"x":0.001,"y":0,"theta":{literal}}}}}}}',
    ]
    for body in bodies:
        assert _post_raw(client, body).status_code == 422, body
    assert client.get("/jobs").json() == []


def test_bus_models_refuse_non_finite_numbers() -> None:
    nan = float("nan")
    with pytest.raises(ValidationError):
        P.CellCommand(cmd_id="c", valid_until_s=1.0, kind="velocity", v_WP=[nan, 0.0])
    with pytest.raises(ValidationError):
        P.decode(P.CellCommand, '{"cmd_id":"c","valid_until_s":Infinity,"kind":"hold"}')
    with pytest.raises(ValidationError):
        P.Pose2D(x=0.0, y=float("inf"), theta=0.0)
    with pytest.raises(ValidationError):
        P.TelemetryMsg(
            job_id="j", seq=0, t_s=0.0, x=[0.0] * 4, x_ref=[0.0] * 4, u=[0.0, 0.0],
            mode="ST", costs={"ST": nan}, statuses={}, solve_ms=1.0, progress=0.0,
        )  # fmt: skip
    with pytest.raises(ValidationError):
        P.decode(P.EstopReply, '{"cell":"c","latched":true,"t_s":NaN,"v_WP":[0,0]}')


def test_request_bounds_show_in_the_openapi(client: TestClient) -> None:
    comps = client.get("/openapi.json").json()["components"]["schemas"]
    push = comps["PushJobSpec"]["properties"]
    assert push["object_id"]["maxLength"] == P.NAME_MAX
    wps = next(a for a in push["waypoints_W"]["anyOf"] if a.get("type") == "array")
    assert wps["maxItems"] == P.WAYPOINTS_MAX
    assert wps["items"]["items"]["maximum"] == P.COORD_MAX_M
    tgt = comps["PushTarget"]["properties"]
    assert tgt["x"]["minimum"] == -P.COORD_MAX_M and tgt["y"]["maximum"] == P.COORD_MAX_M
    assert comps["PickJobSpec"]["properties"]["target"]["maxLength"] == P.NAME_MAX
    pose = comps["Pose2D"]["properties"]
    assert pose["theta"]["maximum"] == P.ANGLE_MAX_RAD
    asm = comps["AssembleJobSpec"]["properties"]
    assert asm["tol_position_m"]["maximum"] == 0.01
    # An unbounded id would let a 20 MB string into the store: its length is bounded.
    r = client.post("/jobs", json={"spec": {"kind": "push", "object_id": "b" * 1000}})
    assert r.status_code == 422


# -- 2. a stored row that no longer validates --------------------------------------------------


def _store_nan_job(db: Path) -> str:
    """A job as the old version stored the NaN request: queued, with x = null."""
    s = JobStore(db)
    req = {
        "cell": "cell0",
        "approval": "operator",
        "spec": {"kind": "push", "object_id": "brick_0", "target": {"x": None, "y": 0, "theta": 0}},
    }
    job, _ = s.create_job(req)
    s.close()
    return job.id


def test_a_corrupt_stored_job_is_listed_and_failed_at_start(
    tmp_path: Path, world: FakeBackend
) -> None:
    job_id = _store_nan_job(tmp_path / "jobs.sqlite3")
    # and one written straight into SQLite, not even through the store
    db = sqlite3.connect(tmp_path / "jobs.sqlite3")
    db.execute(
        "INSERT INTO jobs(id, kind, cell, approval, request, state, created_at, updated_at)"
        " VALUES ('raw0', 'push', 'cell0', 'auto', ?, 'executing', 1.0, 1.0)",
        (json.dumps({"cell": "cell0", "approval": "auto", "spec": {"kind": "push"}}),),
    )
    db.commit()
    db.close()
    with make_client(tmp_path, world) as c:
        r = c.get("/jobs")
        assert r.status_code == 200, r.text
        jobs = {j["id"]: j for j in r.json()}
        bad = jobs[job_id]
        assert bad["state"] == "failed" and "does not validate" in bad["reason"]
        assert "spec.push.target.x" in bad["corrupt"] and bad["spec"] is None
        assert bad["raw_request"]["spec"]["target"] == {"x": None, "y": 0, "theta": 0}
        assert jobs["raw0"]["state"] == "failed" and jobs["raw0"]["corrupt"]
        one = c.get(f"/jobs/{job_id}")
        assert one.status_code == 200 and one.json()["corrupt"] == bad["corrupt"]
        assert c.post(f"/jobs/{job_id}/cancel").status_code == 409  # ended, not a 500
        ev = c.get(f"/jobs/{job_id}/events?follow=false")
        assert ev.status_code == 200 and '"state":"failed"' in ev.text.replace(" ", "")
        # and the service still runs jobs
        assert wait_state(c, submit(c, PUSH)["id"], TERMINAL)["state"] == "succeeded"


def test_every_exception_on_a_job_path_ends_the_job(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A recorder opened outside the job thread's try would raise in the thread and leave the
    # job queued for ever (re-queued at every restart).
    import server.orchestrator as orch

    def broken(*a: object, **k: object) -> None:
        raise OSError("disk full")

    raised: list[BaseException | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: raised.append(args.exc_value))
    monkeypatch.setattr(orch, "JobRecorder", broken)
    job = submit(client, PUSH)
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "failed" and "OSError: disk full" in done["reason"]
    assert raised == []
    monkeypatch.undo()
    assert wait_state(client, submit(client, PUSH)["id"], TERMINAL)["state"] == "succeeded"


# -- 3. limits, auth first, unknown cells --------------------------------------------------------


def test_a_body_over_64_kib_is_413_by_length_and_by_stream(client: TestClient) -> None:
    big = json.dumps({"spec": {"kind": "pick", "target": "x" * (MAX_BODY_BYTES + 10)}})
    assert _post_raw(client, big).status_code == 413

    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer
        for i in range(0, len(big), 4096):
            yield big[i : i + 4096].encode()

    r = _post_raw(client, chunks())
    assert r.status_code == 413
    assert r.json()["detail"] == f"the request body is over {MAX_BODY_BYTES} bytes"
    assert client.get("/jobs").json() == []
    small = json.dumps({"spec": PUSH})

    def few() -> Iterator[bytes]:
        yield small[:10].encode()
        yield small[10:].encode()

    assert _post_raw(client, few()).status_code == 201  # a streamed small body still works


def test_auth_is_checked_before_the_body_is_parsed(client: TestClient) -> None:
    bare = TestClient(client.app)
    for body in ("{not json", NAN_PUSH, "x" * (MAX_BODY_BYTES + 1)):
        r = bare.post("/jobs", content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 401, (body[:20], r.status_code)
        assert r.json() == {"detail": "missing or wrong X-API-Key"}


def test_unknown_cell_is_404_and_starts_no_runner(client: TestClient) -> None:
    before = {t.name for t in threading.enumerate()}
    r = client.post("/jobs", json={"cell": "nowhere", "spec": PUSH})
    assert r.status_code == 404 and "nowhere" in r.json()["detail"]
    assert client.get("/jobs").json() == []
    assert client.post("/estop", json={"cell": "nowhere"}).status_code == 404
    assert client.post("/estop/release", json={"cell": "nowhere"}).status_code == 404
    time.sleep(0.1)
    assert "cell-nowhere" not in {t.name for t in threading.enumerate()} - before
    assert "nowhere" not in client.app.state.orch._runners
    # a cell that is alive but not configured is known (cell1 of the fake world)
    assert client.post("/jobs", json={"cell": "cell1", "spec": PUSH}).status_code == 201


# -- 4. API conventions ------------------------------------------------------------------------


def test_push_target_theta_is_refused_with_the_reason(client: TestClient) -> None:
    spec = {**PUSH, "target": {"x": 0.5, "y": 0.05, "theta": 0.3}}
    r = client.post("/jobs", json={"spec": spec})
    assert r.status_code == 422
    assert "keeps its current orientation" in json.dumps(r.json())
    ok = client.post(
        "/jobs", json={"spec": {**PUSH, "target": {"x": 0.5, "y": 0.05, "theta": None}}}
    )
    assert ok.status_code == 201


def test_options_and_405_carry_the_complete_allow(client: TestClient) -> None:
    r = client.options("/jobs")
    assert r.status_code == 204 and r.headers["allow"] == "GET, OPTIONS, POST"
    r = client.put("/jobs")
    assert r.status_code == 405 and r.headers["allow"] == "GET, OPTIONS, POST"
    r = client.options("/estop")
    assert r.headers["allow"] == "GET, OPTIONS, POST"
    assert client.options("/jobs/abc/approve").headers["allow"] == "OPTIONS, POST"
    assert client.options("/nothing-here").status_code == 404


def test_clean_operation_ids_and_the_sse_media_type(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    ids = {op["operationId"] for item in doc["paths"].values() for op in item.values()}
    assert {
        "submit_job", "get_job", "list_jobs", "cancel_job", "approve_job", "reject_job",
        "stream_job_events", "get_job_recording", "list_workers", "get_scene", "estop",
        "release_estop", "get_estop", "get_metrics", "healthz",
    } == ids  # fmt: skip
    ok = doc["paths"]["/jobs/{job_id}/events"]["get"]["responses"]["200"]["content"]
    assert list(ok) == ["text/event-stream"]
    item = ok["text/event-stream"]["itemSchema"]["oneOf"]
    refs = {i["properties"]["data"]["contentSchema"]["$ref"].rsplit("/", 1)[1] for i in item}
    assert refs == {"JobEvent", "TelemetryMsg"} <= set(doc["components"]["schemas"])


def test_docs_on_loopback_with_the_key_scheme(client: TestClient) -> None:
    local = TestClient(client.app, client=("127.0.0.1", 50000))
    page = local.get("/docs")
    assert page.status_code == 200 and "swagger-ui" in page.text and "/openapi.json" in page.text
    doc = local.get("/openapi.json").json()  # Swagger loads it before Authorize
    assert doc["components"]["securitySchemes"]["APIKeyHeader"] == {
        "type": "apiKey",
        "in": "header",
        "name": "X-API-Key",
        "description": "the key printed by `pushpick up`",
    }
    assert doc["paths"]["/jobs"]["post"]["security"] == [{"APIKeyHeader": []}]
    assert local.get("/jobs").status_code == 401  # an operation still needs the key
    remote = TestClient(client.app, client=("192.0.2.7", 50000))
    assert remote.get("/docs").status_code == 401
    assert remote.get("/docs", headers={"X-API-Key": KEY}).status_code == 404
    assert remote.get("/openapi.json").status_code == 401

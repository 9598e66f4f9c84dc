"""REST API of the orchestrator against the in-memory fake world (no bus, no processes)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from test_api_fakes import KEY, FakeBackend, make_client

from server.app import create_app
from server.config import load_config
from server.protocol import JobState

TERMINAL = {"succeeded", "failed", "cancelled", "rejected", "estopped"}


def wait_state(c: TestClient, job_id: str, states: set[str], timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        job = c.get(f"/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} stuck in {job['state']} (wanted {states})")
        time.sleep(0.01)


def submit(c: TestClient, spec: dict, approval: str = "auto", cell: str = "cell0", **kw) -> dict:
    r = c.post("/jobs", json={"cell": cell, "approval": approval, "spec": spec}, **kw)
    assert r.status_code in (200, 201), r.text
    return r.json()


PUSH = {"kind": "push", "object_id": "brick_0", "target": {"x": 0.5, "y": 0.05}}


def test_auth_everywhere_but_healthz(client: TestClient) -> None:
    assert client.get("/healthz", headers={"X-API-Key": ""}).status_code == 200
    schema = client.get("/openapi.json").json()
    routes = [
        (m, p.replace("{job_id}", "0" * 16)) for p, ops in schema["paths"].items() for m in ops
    ]
    assert len(routes) >= 14
    for method, path in [*routes, ("get", "/openapi.json")]:
        for headers in ({"X-API-Key": ""}, {"X-API-Key": KEY + "x"}):
            r = client.request(method, path, headers=headers)
            if path == "/healthz":
                assert r.status_code == 200
            else:
                assert r.status_code == 401, (method, path, r.status_code)
                assert r.json()["detail"] == "missing or wrong X-API-Key"
    # Without the header at all (TestClient's default header removed)
    bare = TestClient(client.app)
    assert bare.get("/jobs").status_code == 401
    assert bare.get("/healthz").status_code == 200


def test_generated_key_is_stored_and_reused(tmp_path: Path, world: FakeBackend) -> None:
    from server.app import api_key_for

    cfg = load_config(env={}, overrides={"orchestrator.data_dir": str(tmp_path)})
    k1 = api_key_for(cfg)
    assert len(k1) >= 32 and api_key_for(cfg) == k1
    assert (tmp_path / "api_key").stat().st_mode & 0o777 == 0o600
    with TestClient(create_app(cfg, world)) as c:
        assert c.get("/jobs", headers={"X-API-Key": k1}).status_code == 200
        assert c.get("/jobs", headers={"X-API-Key": "nope"}).status_code == 401


def test_push_job_auto_succeeds_with_the_full_event_log(
    client: TestClient, world: FakeBackend
) -> None:
    job = submit(client, PUSH)
    assert (
        job["state"] == "queued" and job["kind"] == "push" and job["spec"]["object_id"] == "brick_0"
    )
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "succeeded", done
    assert done["reason"] == "done" and done["progress"] == 1.0
    assert done["plan"]["object_id"] == "brick_0"
    assert done["result"]["final"]["success"] is True
    assert done["started_at"] >= done["created_at"] and done["ended_at"] >= done["started_at"]
    states = [e["data"]["state"] for e in _sse(client, job["id"]) if e["event"] == "job"]
    assert states == [
        "queued",
        "perceiving",
        "planning",
        "awaiting_approval",
        "executing",
        "succeeded",
    ]
    assert len([c for c in world.commands if c[1] == job["id"]]) == world.periods


def test_operator_approval_waits_then_approve_executes(client: TestClient) -> None:
    job = submit(client, PUSH, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    time.sleep(0.1)
    assert client.get(f"/jobs/{job['id']}").json()["state"] == "awaiting_approval"  # still waiting
    assert client.post(f"/jobs/{job['id']}/approve").status_code == 200
    assert wait_state(client, job["id"], TERMINAL)["state"] == "succeeded"
    r = client.post(f"/jobs/{job['id']}/approve")
    assert r.status_code == 409 and "not awaiting_approval" in r.json()["detail"]
    assert client.post(f"/jobs/{job['id']}/cancel").status_code == 409


def test_who_approved_is_logged_in_the_job_events(client: TestClient) -> None:
    job = submit(client, PUSH, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    assert (
        client.post(
            f"/jobs/{job['id']}/approve", headers={"X-Operator": "dashboard-client-7"}
        ).status_code
        == 200
    )
    assert wait_state(client, job["id"], TERMINAL)["state"] == "succeeded"
    acts = [e for e in _events_now(client, job["id"]) if "operator" in e["data"]]
    assert [(e["data"]["operator"], e["data"]["action"]) for e in acts] == [
        ("dashboard-client-7", "approve")
    ]
    assert acts[0]["message"] == "approve by dashboard-client-7"


def test_pick_with_a_push_needs_two_approvals(client: TestClient, world: FakeBackend) -> None:
    world.pushes_needed = 1
    job = submit(client, {"kind": "pick", "target": "apple_0"}, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    assert client.get(f"/jobs/{job['id']}").json()["plan"]["push"]["object_id"] == "brick_0"
    client.post(f"/jobs/{job['id']}/approve")
    # the second approval is for the grasp, after the push and a new perception
    deadline = time.monotonic() + 10
    while True:
        events = [
            e
            for e in _events_now(client, job["id"])
            if e["message"].startswith("awaiting approval")
        ]
        if len(events) == 2:
            break
        assert time.monotonic() < deadline
        time.sleep(0.01)
    j = wait_state(client, job["id"], {"awaiting_approval"})
    assert j["plan"]["push"] is None and j["plan"]["grasp"]["target_id"] == "apple_0"
    client.post(f"/jobs/{job['id']}/approve")
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "succeeded" and done["result"]["pushes"] == 1


def test_reject_and_cancel(client: TestClient, world: FakeBackend) -> None:
    a = submit(client, PUSH, approval="operator")
    wait_state(client, a["id"], {"awaiting_approval"})
    assert client.post(f"/jobs/{a['id']}/reject").status_code == 200
    ra = wait_state(client, a["id"], TERMINAL)
    assert ra["state"] == "rejected" and "rejected" in ra["reason"]

    b = submit(client, PUSH, approval="operator")
    wait_state(client, b["id"], {"awaiting_approval"})
    queued = submit(client, PUSH, approval="operator")  # waits behind b (one job per cell)
    assert client.get(f"/jobs/{queued['id']}").json()["state"] == "queued"
    assert client.post(f"/jobs/{queued['id']}/cancel").status_code == 200
    rq = wait_state(client, queued["id"], TERMINAL)
    assert rq["state"] == "cancelled" and "before it started" in rq["reason"]
    client.post(f"/jobs/{b['id']}/cancel")
    rb = wait_state(client, b["id"], TERMINAL)
    assert rb["state"] == "cancelled"
    assert client.post(f"/jobs/{b['id']}/cancel").status_code == 409


def test_cancel_during_execution_stops_motion(client: TestClient, world: FakeBackend) -> None:
    world.periods, world.period_s = 2000, 0.005
    job = submit(client, PUSH)
    wait_state(client, job["id"], {"executing"})
    client.post(f"/jobs/{job['id']}/cancel")
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "cancelled" and done["reason"] == "cancelled by the operator"
    assert any(s[1] == job["id"] for s in world.stops)  # io.stop reached the cell
    assert len([c for c in world.commands if c[1] == job["id"]]) < 2000


def test_estop_ends_running_and_queued_jobs_and_latches(
    client: TestClient, world: FakeBackend
) -> None:
    world.periods, world.period_s = 2000, 0.005
    running = submit(client, PUSH)
    wait_state(client, running["id"], {"executing"})
    queued = submit(client, PUSH)
    waiting = submit(client, PUSH, approval="operator", cell="cell1")
    wait_state(client, waiting["id"], {"awaiting_approval"})
    r = client.post("/estop", json={"source": "test"})
    assert r.status_code == 200 and r.json()["all_confirmed"] is True
    assert world.latched == {"cell0", "cell1"}
    for j in (running, queued, waiting):
        end = wait_state(client, j["id"], TERMINAL)
        assert end["state"] == "estopped", end
        assert end["reason"].startswith("estop")
    r = client.post("/jobs", json={"cell": "cell0", "approval": "auto", "spec": PUSH})
    assert r.status_code == 409 and "e-stopped" in r.json()["detail"]
    assert client.get("/estop").json()["all"] is True
    assert client.post("/estop/release", json={"source": "test"}).json()["all_confirmed"] is True
    world.periods = 3
    again = submit(client, PUSH)
    assert wait_state(client, again["id"], TERMINAL)["state"] == "succeeded"


def test_the_cells_latch_survives_an_orchestrator_restart(
    tmp_path: Path, world: FakeBackend
) -> None:
    with make_client(tmp_path, world) as c:
        assert c.post("/estop", json={"cell": "cell1", "source": "test"}).status_code == 200
    assert world.latched == {"cell1"}  # the cell holds the latch; the orchestrator is gone
    with make_client(tmp_path, world) as c:
        assert c.get("/estop").json() == {"all": False, "cells": ["cell1"]}
        r = c.post("/jobs", json={"cell": "cell1", "approval": "auto", "spec": PUSH})
        assert r.status_code == 409 and "e-stopped" in r.json()["detail"]
        assert c.post("/estop/release", json={"cell": "cell1", "source": "test"}).status_code == 200
        assert c.get("/estop").json() == {"all": False, "cells": []}
        job = submit(c, PUSH, cell="cell1")
        assert wait_state(c, job["id"], TERMINAL)["state"] == "succeeded"


def test_a_cell_that_comes_back_unlatched_is_latched_again(
    client: TestClient, world: FakeBackend
) -> None:
    assert client.post("/estop", json={"cell": "cell0", "source": "test"}).status_code == 200
    world.kill("cell0", "cell")
    world.latched.discard("cell0")  # a restarted cell process starts without its latch
    time.sleep(0.2)
    with world.lock:
        world.alive.add(("cell0", "cell", "cell-cell0-2"))
    deadline = time.monotonic() + 5.0
    while "cell0" not in world.latched:
        assert time.monotonic() < deadline, "the orchestrator did not latch the cell again"
        time.sleep(0.02)
    assert client.get("/estop").json()["cells"] == ["cell0"]


FLAG = "the band touches brick_1 in 3 of 16 runs"


def test_auto_approval_does_not_execute_a_flagged_plan(
    client: TestClient, world: FakeBackend
) -> None:
    world.flag = FLAG
    job = submit(client, PUSH)
    waiting = wait_state(client, job["id"], {"awaiting_approval"})
    time.sleep(0.3)  # it stays there: nothing executes without an operator
    assert client.get(f"/jobs/{job['id']}").json()["state"] == "awaiting_approval"
    assert not [c for c in world.commands if c[1] == job["id"]]
    ev = client.get(f"/jobs/{job['id']}/events", params={"follow": "false"}).text
    assert FLAG in ev and waiting["plan"]["flagged"] is True
    # approving it over REST needs an explicit override and a named operator
    r = client.post(f"/jobs/{job['id']}/approve", headers={"X-Operator": "ann"})
    assert r.status_code == 409 and "flagged" in r.json()["detail"], r.text
    r = client.post(f"/jobs/{job['id']}/approve", json={"override": True})
    assert r.status_code == 409 and "X-Operator" in r.json()["detail"], r.text
    assert not [c for c in world.commands if c[1] == job["id"]]
    r = client.post(
        f"/jobs/{job['id']}/approve", json={"override": True}, headers={"X-Operator": "ann"}
    )
    assert r.status_code == 200, r.text
    assert wait_state(client, job["id"], TERMINAL)["state"] == "succeeded"
    assert [c for c in world.commands if c[1] == job["id"]]
    events = [
        json.loads(line[5:])
        for line in client.get(
            f"/jobs/{job['id']}/events", params={"follow": "false"}
        ).text.splitlines()
        if line.startswith("data:")
    ]
    approved = [e for e in events if e["data"].get("action") == "approve"]
    assert len(approved) == 1
    assert approved[0]["data"] == {
        "operator": "ann",
        "action": "approve",
        "flag": FLAG,
        "override": True,
    }


def test_an_unflagged_auto_job_cannot_be_approved_over_rest(
    client: TestClient, world: FakeBackend
) -> None:
    world.periods, world.period_s = 2000, 0.005
    job = submit(client, PUSH)
    wait_state(client, job["id"], {"executing"})
    assert client.post(f"/jobs/{job['id']}/approve").status_code == 409


def test_flagged_auto_fail_fails_the_job_with_the_flag(tmp_path: Path, world: FakeBackend) -> None:
    world.flag = FLAG
    cfg = load_config(
        env={},
        overrides={"orchestrator.data_dir": str(tmp_path), "orchestrator.flagged_auto": "fail"},
    )
    with TestClient(create_app(cfg, world, api_key=KEY), headers={"X-API-Key": KEY}) as c:
        job = submit(c, PUSH)
        end = wait_state(c, job["id"], TERMINAL)
    assert end["state"] == "failed" and FLAG in end["reason"], end
    assert not [c for c in world.commands if c[1] == job["id"]]


def test_lost_control_worker_fails_the_running_job(client: TestClient, world: FakeBackend) -> None:
    world.periods, world.period_s = 2000, 0.005
    job = submit(client, PUSH)
    wait_state(client, job["id"], {"executing"})
    world.kill("cell0", "control")
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "failed" and done["reason"] == "control worker lost"
    assert {w["role"] for w in client.get("/workers").json() if w["cell"] == "cell0"} == {
        "cell",
        "perception",
    }


def test_io_failure_fails_the_job_with_the_reason(client: TestClient, world: FakeBackend) -> None:
    world.fail_perceive = True
    job = submit(client, PUSH)
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "failed" and "perception worker did not answer" in done["reason"]
    world.fail_perceive, world.fail_execute = False, True
    job = submit(client, {"kind": "assemble"})
    done = wait_state(client, job["id"], TERMINAL)
    assert done["state"] == "failed" and "slider lost" in done["reason"]


def test_idempotency_key(client: TestClient) -> None:
    h = {"Idempotency-Key": "abc-1"}
    r1 = client.post("/jobs", json={"approval": "operator", "spec": PUSH}, headers=h)
    r2 = client.post(
        "/jobs", json={"spec": PUSH, "approval": "operator"}, headers=h
    )  # same body, other order
    assert r1.status_code == 201 and r2.status_code == 200
    assert r1.json()["id"] == r2.json()["id"] and r2.headers["Idempotent-Replayed"] == "true"
    r3 = client.post("/jobs", json={"approval": "auto", "spec": PUSH}, headers=h)
    assert r3.status_code == 422 and "different request body" in r3.json()["detail"]
    assert len(client.get("/jobs").json()) == 1


def test_not_found_and_bad_bodies(client: TestClient) -> None:
    for method, path in [
        ("get", "/jobs/nope"),
        ("post", "/jobs/nope/approve"),
        ("get", "/jobs/nope/events"),
        ("get", "/jobs/nope/recording"),
    ]:
        assert client.request(method, path).status_code == 404
    for body in [
        {},
        {"spec": {"kind": "fly"}},
        {"spec": PUSH, "cell": "bad cell!"},
        {"spec": {"kind": "pick", "max_pushes": 99}},
        {"spec": PUSH, "extra": 1},
    ]:
        r = client.post("/jobs", json=body)
        assert r.status_code == 422 and r.json()["detail"], body
    assert client.get("/jobs?limit=0").status_code == 422


def test_list_filters_and_scene_and_workers(client: TestClient, world: FakeBackend) -> None:
    a = submit(client, PUSH)
    b = submit(client, {"kind": "assemble"}, cell="cell1")
    wait_state(client, a["id"], TERMINAL)
    wait_state(client, b["id"], TERMINAL)
    assert [j["id"] for j in client.get("/jobs").json()] == [b["id"], a["id"]]  # newest first
    assert [j["id"] for j in client.get("/jobs?kind=push").json()] == [a["id"]]
    assert [j["id"] for j in client.get("/jobs?cell=cell1&state=succeeded").json()] == [b["id"]]
    scene = client.get("/scene?cell=cell0").json()
    assert {o["id"] for o in scene["objects"]} == {"apple_0", "brick_0"}
    assert client.get("/scene?cell=nowhere").status_code == 404
    roles = {(w["cell"], w["role"]) for w in client.get("/workers").json()}
    assert ("cell1", "control") in roles and len(roles) == 6


def test_a_failed_scene_estimate_is_a_503_with_its_reason_and_not_kept(
    client: TestClient, world: FakeBackend
) -> None:
    world.no_frame = True
    r = client.get("/scene?cell=cell0")
    assert r.status_code == 503 and "no frame from the cell" in r.json()["detail"], r.text
    world.no_frame = False  # the camera's first frame arrived: the next request asks again
    scene = client.get("/scene?cell=cell0").json()
    assert {o["id"] for o in scene["objects"]} == {"apple_0", "brick_0"}


def test_sse_streams_telemetry_and_resumes(client: TestClient, world: FakeBackend) -> None:
    job = submit(client, PUSH, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    got: list[dict] = []
    with client.stream("GET", f"/jobs/{job['id']}/events") as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        lines = r.iter_lines()
        got += _read_until(
            lines, lambda ev: ev["event"] == "job" and ev["data"]["state"] == "awaiting_approval"
        )
        client.post(f"/jobs/{job['id']}/approve")
        got += _read_until(
            lines, lambda ev: ev["event"] == "job" and ev["data"]["state"] in TERMINAL
        )
    tele = [e for e in got if e["event"] == "telemetry"]
    assert len(tele) == world.periods and tele[-1]["data"]["progress"] == 1.0
    assert tele[0]["data"]["costs"]["SR"] is None  # NaN became null on the wire
    ids = [int(e["id"]) for e in got if e["event"] == "job"]
    assert ids == list(range(1, len(ids) + 1))
    resumed = _sse(client, job["id"], headers={"Last-Event-ID": "3"})
    assert [int(e["id"]) for e in resumed] == ids[3:]


def test_sse_sends_stored_events_a_broadcast_skipped_in_order(client: TestClient) -> None:
    """Two threads broadcast outside the store's lock, so the stream may hear of seq n+1 before
    seq n: it sends n from the store first, then n+1, and each only once."""
    job = submit(client, PUSH, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    store, orch = client.app.state.store, client.app.state.orch  # type: ignore[attr-defined]
    with client.stream("GET", f"/jobs/{job['id']}/events") as r:
        lines = r.iter_lines()
        first = _read_until(
            lines, lambda ev: ev["event"] == "job" and ev["data"]["state"] == "awaiting_approval"
        )
        store.transition(job["id"], JobState.awaiting_approval, "note A")  # its broadcast is late
        b = store.transition(job["id"], JobState.awaiting_approval, "note B")
        orch._broadcast(job["id"], b)
        got = _read_until(
            lines, lambda ev: ev["event"] == "job" and ev["data"]["message"] == "note B"
        )
        client.post(f"/jobs/{job['id']}/reject")
        got += _read_until(
            lines, lambda ev: ev["event"] == "job" and ev["data"]["state"] in TERMINAL
        )
    msgs = [e["data"]["message"] for e in got if e["event"] == "job"]
    assert msgs[:2] == ["note A", "note B"] and msgs.count("note A") == 1
    ids = [int(e["id"]) for e in first + got if e["event"] == "job"]
    assert ids == list(range(1, len(ids) + 1))


def test_recording_is_a_complete_mcap(client: TestClient) -> None:
    from mcap.reader import make_reader

    job = submit(client, PUSH, approval="operator")
    wait_state(client, job["id"], {"awaiting_approval"})
    assert client.get(f"/jobs/{job['id']}/recording").status_code == 409  # still running
    client.post(f"/jobs/{job['id']}/approve")
    wait_state(client, job["id"], TERMINAL)
    r = client.get(f"/jobs/{job['id']}/recording")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    import io

    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    topics = {ch.topic for ch in summary.channels.values()}
    assert {
        "/job/events",
        "/perception/estimate",
        "/plan/push",
        "/control/telemetry",
        "/control/result",
        "/cell/cmd",
        "/camera/rgb",
    } <= topics
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas["SceneEstimateMsg"].encoding == "jsonschema"
    assert "properties" in json.loads(schemas["PushPlanMsg"].data)
    msgs = {}
    for _, ch, m in reader.iter_messages():
        msgs.setdefault(ch.topic, []).append(json.loads(m.data))
    assert [e["state"] for e in msgs["/job/events"]][-1] == "succeeded"
    assert len(msgs["/control/telemetry"]) == 5
    img = msgs["/camera/rgb"][0]
    assert img["format"] == "jpeg"
    import base64

    import cv2
    import numpy as np

    dec = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert dec.shape == (240, 320, 3)  # 640x480 downsampled to the configured 320 wide
    assert {m.name for m in reader.iter_metadata()} >= {"job"}


def test_a_recording_fetched_the_moment_its_job_ends_is_whole(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The job reads as ended before its recorder has written the MCAP summary; a download in
    that window waits for the summary rather than serving a cut-short file."""
    from mcap.reader import make_reader

    from server.recorder import JobRecorder

    close = JobRecorder.close

    def slow_close(self: JobRecorder) -> None:
        time.sleep(0.5)
        close(self)

    monkeypatch.setattr(JobRecorder, "close", slow_close)
    job = submit(client, PUSH)
    wait_state(client, job["id"], TERMINAL)
    r = client.get(f"/jobs/{job['id']}/recording")
    assert r.status_code == 200
    import io

    summary = make_reader(io.BytesIO(r.content)).get_summary()
    assert summary is not None and "/job/events" in {ch.topic for ch in summary.channels.values()}


def test_metrics(client: TestClient) -> None:
    job = submit(client, PUSH)
    wait_state(client, job["id"], TERMINAL)
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert 'pushpick_jobs{kind="push",state="succeeded"} 1.0' in text
    assert 'pushpick_job_duration_seconds_count{kind="push",state="succeeded"} 1.0' in text
    assert 'pushpick_mpc_solve_seconds_count{cell="cell0"} 5.0' in text
    assert 'pushpick_workers_alive{cell="cell1",role="control"} 1.0' in text
    assert "pushpick_bus_latency_seconds" in text


def test_restart_keeps_jobs_and_events(tmp_path: Path) -> None:
    """A stopped orchestrator's finished jobs and events are all there after a restart; the
    one it was running ends failed (graceful stop) — the SIGKILL case is in test_up."""
    w = FakeBackend(periods=3, period_s=0.001)
    with make_client(tmp_path, w) as c:
        done = submit(c, PUSH)
        wait_state(c, done["id"], TERMINAL)
        pending = submit(c, PUSH, approval="operator")
        wait_state(c, pending["id"], {"awaiting_approval"})
        before = _events_now(c, done["id"])
    with make_client(tmp_path, FakeBackend()) as c:
        assert _events_now(c, done["id"]) == before
        p = c.get(f"/jobs/{pending['id']}").json()
        assert p["state"] == "failed" and p["reason"] == "orchestrator shutting down"
        assert c.get(f"/jobs/{done['id']}/recording").status_code == 200


def _events_now(c: TestClient, job_id: str) -> list[dict]:
    """The stored events of a job, finished or not (follow=false ends the stream)."""
    return [e["data"] for e in _sse(c, job_id, follow=False) if e["event"] == "job"]


def _sse(
    c: TestClient, job_id: str, headers: dict | None = None, follow: bool = True
) -> list[dict]:
    """All events of a finished job's stream (it closes after the terminal event)."""
    with c.stream(
        "GET", f"/jobs/{job_id}/events?follow={str(follow).lower()}", headers=headers or {}
    ) as r:
        assert r.status_code == 200
        return _read_until(r.iter_lines(), lambda ev: False)


def _read_until(lines: Iterator[str], stop) -> list[dict]:
    out: list[dict] = []
    cur: dict = {}
    for line in lines:
        if line == "":
            if "data" in cur:
                ev = {
                    "event": cur.get("event", "message"),
                    "id": cur.get("id"),
                    "data": json.loads(cur["data"]),
                }
                out.append(ev)
                if stop(ev):
                    return out
            cur = {}
            continue
        if line.startswith(":"):
            continue
        k, _, v = line.partition(":")
        cur[k] = v[1:] if v.startswith(" ") else v
    return out


def test_jobs_of_a_dead_orchestrator_fail_and_their_motion_is_stopped(tmp_path: Path) -> None:
    from server.store import JobStore

    s = JobStore(tmp_path / "jobs.sqlite3")  # what a SIGKILLed orchestrator leaves behind
    req = {"cell": "cell0", "approval": "auto", "spec": PUSH}
    running, _ = s.create_job(req)
    s.transition(running.id, JobState.executing, "executing the push")
    queued, _ = s.create_job(req)
    s.close()
    w = FakeBackend(periods=2, period_s=0.001)
    with make_client(tmp_path, w) as c:
        r = c.get(f"/jobs/{running.id}").json()
        # it was executing: its worker's lease lapsed with the old orchestrator
        assert r["state"] == "failed" and r["reason"] == "orchestrator lost"
        assert wait_state(c, queued.id, TERMINAL)["state"] == "succeeded"  # queued jobs still run
        deadline = time.monotonic() + 5
        while not any(st[1] == running.id for st in w.stops):
            assert time.monotonic() < deadline, "the orphaned execution was not stopped"
            time.sleep(0.01)

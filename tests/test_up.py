"""End to end: a scripted httpx client against a real ``pushpick up --cells 4`` on free ports.

One instance serves every test of this module (starting 4 cells × 3 processes is the slow
part); the tests run in file order and the orchestrator-restart test comes last.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh

from server.bus_security import PERMISSIONS
from server.service_bench import push_spec
from tests.up_service import UpService

REPO = Path(__file__).resolve().parents[1]
TERMINAL = {"succeeded", "failed", "cancelled", "rejected", "estopped"}
CELLS = 4
JOBS = 20  # the concurrent push jobs, five per cell
pytestmark = pytest.mark.timeout(600)


class Service(UpService):
    def __init__(self, tmp: Path) -> None:
        # The planner's own outcome band (16 runs, a plan passes with ≥ 14 successes): a band
        # of fewer runs cannot state a success fraction that clears the flag, and every auto
        # push would wait. A flagged plan fails its auto job instead of waiting for an operator
        # nobody plays.
        super().__init__(tmp, CELLS, env={"PUSHPICK_ORCHESTRATOR_FLAGGED_AUTO": "fail"})


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    s = Service(tmp_path_factory.mktemp("up"))
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()
        children = (
            [c["pid"] for c in s.state["children"].values() if c["pid"]]
            if (s.tmp / "data" / "up.json").exists()
            else []
        )
        time.sleep(1.0)
        leftover = [p for p in children if _alive(p)]
        for p in leftover:
            os.kill(p, signal.SIGKILL)
        assert not leftover, f"children still running after the launcher stopped: {leftover}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie of the (gone) launcher counts as stopped
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def wait_state(c: httpx.Client, job_id: str, states: set[str], timeout_s: float = 180.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        job = c.get(f"/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        assert time.monotonic() < deadline, f"job {job_id} stuck in {job['state']}: {job}"
        time.sleep(0.1)


def events(c: httpx.Client, job_id: str, after: int = 0) -> list[dict]:
    out, cur = [], {}
    params = {"follow": "false", "after": str(after)}
    with c.stream("GET", f"/jobs/{job_id}/events", params=params) as r:
        assert r.status_code == 200
        for line in r.iter_lines():
            if not line:
                if cur.get("event") == "job":
                    out.append(json.loads(cur["data"]))
                cur = {}
            elif not line.startswith(":"):
                k, _, v = line.partition(":")
                cur[k] = v.lstrip(" ")
    return out


def submit(c: httpx.Client, cell: str, spec: dict, approval: str = "auto") -> dict:
    r = c.post("/jobs", json={"cell": cell, "approval": approval, "spec": spec})
    assert r.status_code == 201, r.text
    return r.json()


def test_up_prints_urls_key_and_starts_everything(svc: Service) -> None:
    assert svc.ready["api_url"] == f"http://127.0.0.1:{svc.port}"
    assert len(svc.ready["api_key"]) >= 32
    assert svc.ready["api_key"] == (svc.tmp / "data" / "api_key").read_text().strip()
    assert svc.ready["cells"] == [f"cell{i}" for i in range(CELLS)]
    with svc.client() as c:
        roles = {(w["cell"], w["role"]) for w in c.get("/workers").json()}
    assert {
        (f"cell{i}", r) for i in range(CELLS) for r in ("cell", "control", "perception")
    } <= roles
    if svc.ready["dashboard_url"]:
        r = httpx.get(svc.ready["dashboard_url"], timeout=10)
        assert r.status_code == 200


def test_401_without_the_key_everywhere_but_healthz(svc: Service) -> None:
    with svc.client() as c:
        paths = c.get("/openapi.json").json()["paths"]
    with svc.client(key="") as anon, svc.client(key="wrong-key") as wrong:
        assert anon.get("/healthz").status_code == 200
        for path, ops in paths.items():
            p = path.replace("{job_id}", "0123456789abcdef")
            for method in ops:
                for cl in (anon, wrong):
                    r = cl.request(method.upper(), p)
                    if path == "/healthz":
                        assert r.status_code == 200
                    else:
                        assert r.status_code == 401, (method, path, r.status_code)
        # The schema and the Swagger page are served without the key to loopback clients only
        # (server/app.py LOOPBACK_PATHS), so Swagger can load before Authorize sends the key.
        assert anon.get("/openapi.json").status_code == 200
        assert anon.get("/docs").status_code == 200


def test_pick_auto_succeeds_in_the_sim(svc: Service) -> None:
    with svc.client() as c:
        job = submit(c, "cell0", {"kind": "pick", "target": "auto"})
        done = wait_state(c, job["id"], TERMINAL)
        assert done["state"] == "succeeded", done
        states = [e["state"] for e in events(c, job["id"])]
        assert states[0] == "queued" and states[-1] == "succeeded" and "executing" in states
        scene = c.get("/scene", params={"cell": "cell0"}).json()
        assert scene["cell"] == "cell0" and scene["objects"]
        rec = c.get(f"/jobs/{job['id']}/recording")
        assert rec.status_code == 200 and rec.content[:8] == b"\x89MCAP0\r\n"


def test_pick_with_operator_approval_waits_until_approved(svc: Service) -> None:
    with svc.client() as c:
        job = submit(c, "cell1", {"kind": "pick", "target": "auto"}, approval="operator")
        wait_state(c, job["id"], {"awaiting_approval"})
        time.sleep(1.0)
        assert c.get(f"/jobs/{job['id']}").json()["state"] == "awaiting_approval"
        while True:  # a pick may ask for a push and then the grasp: approve each plan
            j = wait_state(c, job["id"], TERMINAL | {"awaiting_approval"})
            if j["state"] in TERMINAL:
                break
            # the operator overrides a flagged plan (a coarse band may flag one); recorded
            r = c.post(
                f"/jobs/{job['id']}/approve", json={"override": True}, headers={"X-Operator": "t"}
            )
            assert r.status_code in (200, 409)  # 409: decided already, the job moved on
            time.sleep(0.2)
        assert j["state"] == "succeeded", j
        assert c.post(f"/jobs/{job['id']}/approve").status_code == 409


def scene(c: httpx.Client, cell: str, timeout_s: float = 180.0) -> dict:
    """A fresh scene estimate; a perception worker slowed by a loaded machine answers 503 (its
    query timed out) and is asked again."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = c.get("/scene", params={"cell": cell, "refresh": "true"})
        if r.status_code == 200:
            return r.json()
        assert r.status_code == 503 and time.monotonic() < deadline, (r.status_code, r.text)
        time.sleep(1.0)


def _worker_detail(
    c: httpx.Client, cell: str, role: str, want: str, at_least: int = 1, timeout_s: float = 20.0
) -> dict:
    """The health detail of a cell's worker once it reports ``want`` as ``at_least`` (or the
    last one at the timeout): the listing's health can be a snapshot taken mid-push."""
    deadline = time.monotonic() + timeout_s
    while True:
        ws = [w for w in c.get("/workers").json() if w["cell"] == cell and w["role"] == role]
        detail = (ws[0]["health"] or {}).get("detail", {}) if ws else {}
        if (detail.get(want) or 0) >= at_least or time.monotonic() > deadline:
            return detail
        time.sleep(0.5)


def push_with_override(c: httpx.Client, cell: str) -> tuple[dict, list[str]]:
    """A short push of the cell's first brick, approved by an operator with an override (the
    band may flag the plan; its execution is what the callers test): the ended job and the
    states it went through."""
    job = submit(c, cell, push_spec(scene(c, cell)), approval="operator")
    wait_state(c, job["id"], {"awaiting_approval"}, timeout_s=300)
    r = c.post(f"/jobs/{job['id']}/approve", json={"override": True}, headers={"X-Operator": "t"})
    assert r.status_code == 200, r.text
    done = wait_state(c, job["id"], TERMINAL, timeout_s=400)
    return done, [e["state"] for e in events(c, job["id"])]


def test_a_push_runs_on_tracks_and_no_worker_subscribes_to_object_poses(svc: Service) -> None:
    """After a push job executed on cell2, neither worker has subscribed to anything but a
    robot cell's keys and each other's (the cell's state has no object pose; sim/truth is
    never among them)."""
    with svc.client() as c:
        done, states = push_with_override(c, "cell2")
        assert "executing" in states, (done["state"], done["reason"])
        control = _worker_detail(c, "cell2", "control", "tracks_used", at_least=11)
        perception = _worker_detail(c, "cell2", "perception", "frames_tracked", at_least=11)
    # The push ran on the perception worker's track over the authenticated bus (an ACL that
    # kept the track from the control worker would stop every push "slider track lost").
    assert "slider track lost" not in (done["reason"] or ""), done["reason"]
    why = (done["state"], done["reason"])
    assert control["tracks_used"] > 10, (why, control)
    assert perception["frames_tracked"] > 10, (why, perception)
    for role, detail in (("control", control), ("perception", perception)):
        allowed = PERMISSIONS[role].subscribe
        for sub in detail["subscriptions"]:
            assert any(zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(sub)) for a in allowed), sub
    assert set(control["subscriptions"]) == {
        "pushpick/cell2/cell/state",
        "pushpick/cell2/perception/track",
        "pushpick/cell2/estop",
        "pushpick/all/estop",
    }
    assert set(perception["subscriptions"]) == {
        "pushpick/cell2/control/result",
        "pushpick/cell2/cell/camera",
    }


def test_20_concurrent_push_jobs_over_4_cells_all_end(svc: Service) -> None:
    with svc.client() as c:
        targets = {cell: push_spec(scene(c, cell)) for cell in (f"cell{i}" for i in range(CELLS))}
        ids: list[str] = []
        lock = threading.Lock()

        def post(n: int) -> None:
            cell = f"cell{n % CELLS}"
            with svc.client() as cl:
                j = submit(cl, cell, targets[cell])
            with lock:
                ids.append(j["id"])

        threads = [threading.Thread(target=post, args=(n,)) for n in range(JOBS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(set(ids)) == JOBS
        ends = {i: wait_state(c, i, TERMINAL, timeout_s=400) for i in ids}
        listed = {j["id"] for j in c.get("/jobs", params={"kind": "push", "limit": 1000}).json()}
        assert set(ids) <= listed
        for i, job in ends.items():
            ev = events(c, i)
            assert [e["seq"] for e in ev] == list(range(1, len(ev) + 1))
            assert ev[0]["state"] == "queued" and ev[-1]["state"] == job["state"]
            assert job["reason"]
        counts = {s: sum(1 for j in ends.values() if j["state"] == s) for s in TERMINAL}
        print(
            "push job ends:",
            counts,
            {i: ends[i]["reason"][:80] for i in ids if ends[i]["state"] != "succeeded"},
        )
        # Each cell runs its five jobs one after the other, all to the same target (planned from
        # the scene before any ran): the first moves the brick there and must succeed; the
        # later ones find the brick at (or within a few mm of) the target and end with the
        # planner's or the controller's reason.
        for n in range(CELLS):
            mine = sorted(
                (j for j in ends.values() if j["cell"] == f"cell{n}"), key=lambda j: j["started_at"]
            )
            assert len(mine) == JOBS // CELLS
            assert mine[0]["state"] == "succeeded", mine[0]
        assert counts["succeeded"] >= CELLS
        assert counts["succeeded"] + counts["failed"] == JOBS, counts
        metrics = c.get("/metrics").text
        assert 'pushpick_jobs{kind="push"' in metrics
        # the successful pushes executed and streamed MPC telemetry into the solve-time histogram
        assert "pushpick_mpc_solve_seconds_count" in metrics


def test_estop_latches_the_cell_and_ends_its_unfinished_job(svc: Service) -> None:
    # The job waits for an operator, so it is certainly unfinished when the e-stop comes (a
    # sim pick can end before an e-stop sent at "executing" arrives). An e-stop in the middle
    # of a push is tested against the fake world (test_api.py) and the real workers
    # (test_workers_push.py).
    with svc.client() as c:
        job = submit(c, "cell3", {"kind": "pick", "target": "auto"}, approval="operator")
        assert wait_state(c, job["id"], {"awaiting_approval"} | TERMINAL)["state"] == (
            "awaiting_approval"
        )
        r = c.post("/estop", json={"cell": "cell3", "source": "test_up"})
        assert r.status_code == 200 and r.json() == {
            "cells": {"cell3": True},
            "all_confirmed": True,
        }
        end = wait_state(c, job["id"], TERMINAL, timeout_s=30)
        assert end["state"] == "estopped" and end["reason"] == "estop: e-stop by test_up", end
        refused = c.post(
            "/jobs", json={"cell": "cell3", "approval": "auto", "spec": {"kind": "pick"}}
        )
        assert refused.status_code == 409
        rel = c.post("/estop/release", json={"cell": "cell3", "source": "test_up"})
        assert rel.status_code == 200 and rel.json()["all_confirmed"] is True
        assert c.get("/estop").json() == {"all": False, "cells": []}
        # the release names its authenticated bus subject (the cell logged it) in the job's events
        # (logged after the job's end: the stream stops at the terminal event, so read past it)
        ended_seq = events(c, job["id"])[-1]["seq"]
        late = events(c, job["id"], after=ended_seq)
        released = [e for e in late if e["data"].get("action") == "estop_release"]
        assert [(e["data"]["released_by"], e["data"]["operator"]) for e in released] == [
            ("orchestrator", "test_up")
        ]


def test_schemathesis_against_the_running_service(svc: Service) -> None:
    """The live app (real backend) answers every read and transition as documented. Job
    submission and the e-stop are fuzzed against the fake world (test_schemathesis.py): here
    they would start real pushes and latch every cell under the other tests."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    key = svc.ready["api_key"]
    schema = schemathesis.openapi.from_url(
        f"{svc.ready['api_url']}/openapi.json", headers={"X-API-Key": key}
    )
    failures = []
    for result in schema.get_all_operations():
        op = result.ok()
        if (op.method.upper(), op.path) in {
            ("POST", "/jobs"),
            ("POST", "/estop"),
            ("POST", "/estop/release"),
        }:
            continue

        @given(case=op.as_strategy())
        @settings(
            max_examples=6,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
            derandomize=True,
        )
        def check(case) -> None:
            case.call_and_validate(
                base_url=svc.ready["api_url"], headers={"X-API-Key": key}, timeout=60
            )

        try:
            check()
        except Exception as exc:  # noqa: BLE001
            failures.append(f"{op.label}: {exc}")
    assert not failures, "\n\n".join(failures)


def test_killing_and_restarting_the_orchestrator_loses_no_job_and_no_event(svc: Service) -> None:
    with svc.client() as c:
        waiting = submit(c, "cell2", {"kind": "pick", "target": "auto"}, approval="operator")
        wait_state(c, waiting["id"], {"awaiting_approval"})
        jobs_before = {j["id"]: j for j in c.get("/jobs", params={"limit": 1000}).json()}
        events_before = {i: events(c, i) for i in jobs_before}
    svc.wait_orchestrator_back(svc.kill_orchestrator())
    with svc.client() as c:
        jobs_after = {j["id"]: j for j in c.get("/jobs", params={"limit": 1000}).json()}
        assert set(jobs_before) <= set(jobs_after)
        for i, before in jobs_before.items():
            after = events(c, i)
            assert after[: len(events_before[i])] == events_before[i], i  # nothing lost or changed
            if before["state"] in TERMINAL:
                assert jobs_after[i]["state"] == before["state"] and after == events_before[i]
        w = jobs_after[waiting["id"]]
        assert w["state"] == "failed" and w["reason"] == "orchestrator restarted"
        assert events(c, waiting["id"])[-1]["message"] == "orchestrator restarted"
        # and it serves again
        job = submit(c, "cell3", {"kind": "pick", "target": "auto"})
        assert wait_state(c, job["id"], TERMINAL)["state"] == "succeeded"

"""The dashboard driven through viser's websocket protocol against a fake orchestrator.

A Python client (``ViserClient``) plays the browser: it clicks a fruit, submits the job, sees
the plan arrive, approves it, watches telemetry and checks what the dashboard shows against the
REST API. The fake serves the documented endpoints with schema-valid data (``test_web_fakes``).
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from test_web_fakes import API_KEY, FakeOrchestrator, ViserClient, wait_until

from web import scene as S
from web.dashboard import Dashboard, DashboardConfig


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeOrchestrator]:
    f = FakeOrchestrator(period_s=0.02, periods=60)
    yield f
    f.close()


@pytest.fixture(scope="module")
def dash(fake: FakeOrchestrator) -> Iterator[Dashboard]:
    d = Dashboard(
        DashboardConfig(
            orchestrator_url=fake.url,
            api_key=API_KEY,
            port=0,
            zenoh_connect=(fake.zenoh_endpoint,),
            poll_s=0.1,
        )
    ).start()
    yield d
    d.stop()


@pytest.fixture
def client(dash: Dashboard, fake: FakeOrchestrator) -> Iterator[ViserClient]:
    c = ViserClient(dash.port)
    wait_until(lambda: "/objects/apple_0" in c.scene)
    yield c
    c.close()
    # Leave no job waiting or running for the next test.
    for j in list(fake.jobs.values()):
        if j["state"] not in ("succeeded", "failed", "cancelled", "rejected", "estopped"):
            httpx.post(f"{fake.url}/jobs/{j['id']}/cancel", headers={"X-API-Key": API_KEY})


def rest(fake: FakeOrchestrator, path: str) -> object:
    r = httpx.get(fake.url + path, headers={"X-API-Key": API_KEY})
    r.raise_for_status()
    return r.json()


def submit_pick(c: ViserClient, fake: FakeOrchestrator) -> str:
    """Click "Submit pick job" and return the id of the job the orchestrator received."""
    before = set(fake.jobs)
    c.click("Submit pick job")
    return wait_until(lambda: next(iter(set(fake.jobs) - before), None))


def job_row(c: ViserClient, job_id: str) -> str | None:
    md = c.markdown_containing("| job |") or ""
    return next((line for line in md.splitlines() if f"`{job_id}`" in line), None)


def test_binds_loopback_on_a_runtime_port(dash: Dashboard) -> None:
    assert dash.cfg.host == "127.0.0.1" and dash.port > 0
    assert httpx.get(f"http://127.0.0.1:{dash.port}/").status_code == 200  # the pinned client build


def test_the_scene_draws_no_shadow_maps(client: ViserClient) -> None:
    """The default lights cast no shadows: a browser without a GPU draws every shadow map in
    software on the page's main thread, which then handles the E-STOP's click seconds late."""
    wait_until(lambda: client.lights, timeout=10)
    assert client.lights[-1]["enabled"] is True
    assert client.lights[-1]["cast_shadow"] is False


def test_scene_matches_the_rest_estimate(client: ViserClient, fake: FakeOrchestrator) -> None:
    est = rest(fake, "/scene?cell=cell0")  # the dashboard asked for the first estimate itself
    assert isinstance(est, dict) and "cell0" in fake.refreshed
    fruit = sorted(o["id"] for o in est["objects"] if o["kind"] == "apple")
    # The scene is drawn over several viser frames: wait for its last parts before reading it.
    wait_until(
        lambda: (
            "/camera" in client.scene
            and all(f"/objects/{o['id']}/label" in client.scene for o in est["objects"])
        )
    )
    wait_until(lambda: list(client.find("Target fruit")["props"]["options"]) == ["auto", *fruit])
    for o in est["objects"]:
        node = client.scene[f"/objects/{o['id']}"]
        assert node["type"] == ("IcosphereMessage" if o["kind"] == "apple" else "BoxMessage")
        label = client.scene[f"/objects/{o['id']}/label"]["props"]["text"]
        assert label.startswith(o["id"]) and f"{o['confidence']:.2f}" in label
    assert client.scene["/camera"]["type"] == "CameraFrustumMessage"
    assert "/table" in client.scene
    wait_until(lambda: "Workers (liveliness)" in (client.markdown_containing("Workers") or ""))


def test_click_submit_approve_succeeds(
    client: ViserClient, fake: FakeOrchestrator, dash: Dashboard
) -> None:
    client.click_node("/objects/apple_0")
    wait_until(lambda: client.find("Target fruit")["value"] == "apple_0")
    wait_until(
        lambda: tuple(client.scene["/objects/apple_0"]["props"]["color"]) == S.FRUIT_SELECTED
    )
    assert tuple(client.scene["/objects/apple_1"]["props"]["color"]) == S.FRUIT

    job_id = submit_pick(client, fake)
    assert fake.jobs[job_id]["request"]["spec"]["target"] == "apple_0"

    # The plan arrives: figures, geometry, and Approve enabled only now.
    md = wait_until(lambda: client.markdown_containing("waits for approval"))
    assert job_id in md and "passed its checks" in md and "92% of 12 runs" in md and "12.0 cm" in md
    for node in (
        "/plan/grasps",
        "/plan/obstacle",
        "/plan/pusher_path",
        "/plan/predicted",
        "/plan/band",
        "/plan/band_finals",
        "/plan/target",
    ):
        assert node in client.scene, node
    assert client.scene["/plan/target"]["props"]["opacity"] == pytest.approx(0.35)  # ghost box
    # Every Monte-Carlo run's final footprint (4 sides each), the spread named in the figures.
    assert (
        len(np.asarray(client.scene["/plan/band_finals"]["props"]["points"]).reshape(-1, 2, 3))
        == 4 * 12
    )
    assert "final poses vs target" in md
    wait_until(lambda: client.find("Approve")["props"]["disabled"] is False)

    client.click("Approve")
    wait_until(lambda: fake.jobs[job_id]["state"] in ("executing", "succeeded"))
    # Who approved is logged with the viser client id (orchestrator header and dashboard log).
    assert fake.audit[-1][:2] == ("approve", job_id) and fake.audit[-1][2].startswith(
        "dashboard-client-"
    )
    wait_until(lambda: any(f"approve job {job_id}" in a for a in dash.activity))

    wait_until(lambda: fake.jobs[job_id]["state"] == "succeeded", timeout=15)
    wait_until(lambda: f"Job {job_id} succeeded" in client.titles())
    # Live charts received every control period of the push (60 messages over Zenoh).
    wait_until(lambda: all(len(client.uplot(c)[0]) == 60 for c in ("x (m)", "y (m)")))
    t, x, x_ref = client.uplot("x (m)")
    assert np.all(np.diff(t) > 0) and np.max(np.abs(x - x_ref)) < 0.01
    t_m, m = client.uplot("mode (SR=-1, ST=0, SL=1)")
    assert set(np.unique(m)) == {-1.0, 0.0, 1.0}
    # The slider's estimate and reference in 3D sit where the last telemetry put them.
    est, ref = client.scene["/live/estimate"], client.scene["/live/reference"]
    assert est["position"][:2] == pytest.approx(
        tuple(x[-1:]) + (client.uplot("y (m)")[1][-1],), abs=1e-9
    )
    assert ref["position"][:2] == pytest.approx((x_ref[-1], client.uplot("y (m)")[2][-1]), abs=1e-9)
    # What the dashboard shows agrees with the REST API.
    state = rest(fake, f"/jobs/{job_id}")["state"]  # type: ignore[index]
    wait_until(lambda: (row := job_row(client, job_id)) and f"**{state}**" in row)
    wait_until(lambda: client.find("Approve")["props"]["disabled"] is True)


def test_flagged_plan_cannot_be_approved_and_can_be_rejected(
    client: ViserClient, fake: FakeOrchestrator
) -> None:
    client.set_value("Target fruit", "apple_2")
    wait_until(
        lambda: tuple(client.scene["/objects/apple_2"]["props"]["color"]) == S.FRUIT_SELECTED
    )
    job_id = submit_pick(client, fake)
    md = wait_until(lambda: client.markdown_containing(f"Job `{job_id}` (pick apple_2) waits"))
    assert "cannot be approved" in md and "below 80%" in md
    wait_until(lambda: client.find("Reject")["props"]["disabled"] is False)
    assert client.find("Approve")["props"]["disabled"] is True
    # A stale page can still send the click: the dashboard refuses it and says why.
    client.click("Approve")
    wait_until(lambda: any(t == f"Cannot approve job {job_id}" for t in client.titles()))
    assert fake.jobs[job_id]["state"] == "awaiting_approval" and ("approve", job_id) not in [
        a[:2] for a in fake.audit
    ]
    client.click("Reject")
    wait_until(lambda: fake.jobs[job_id]["state"] == "rejected")


def test_stale_approve_and_second_operator_get_a_notification(
    dash: Dashboard, fake: FakeOrchestrator
) -> None:
    a, b = ViserClient(dash.port), ViserClient(dash.port)
    try:
        wait_until(lambda: "/objects/apple_1" in b.scene)
        a.set_value("Target fruit", "apple_1")
        job_id = submit_pick(a, fake)
        # Both browsers see the same waiting job.
        for c in (a, b):
            wait_until(lambda c=c: c.markdown_containing(f"Job `{job_id}`"))
        wait_until(lambda: b.find("Approve")["props"]["disabled"] is False)
        # Two operators press Approve: the second is told the job is no longer waiting.
        uuid = b.find("Approve")["uuid"]
        a.click("Approve")
        wait_until(lambda: fake.jobs[job_id]["state"] != "awaiting_approval")
        b.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}})
        wait_until(lambda: any(t.startswith(f"Cannot approve job {job_id}") for t in b.titles()))
        assert not any(t.startswith("Cannot approve") for t in a.titles())
        wait_until(lambda: fake.jobs[job_id]["state"] == "succeeded", timeout=15)
    finally:
        a.close()
        b.close()


def test_estop_ends_the_running_push(client: ViserClient, fake: FakeOrchestrator) -> None:
    client.set_value("Target fruit", "apple_0")
    job_id = submit_pick(client, fake)
    wait_until(lambda: client.find("Approve")["props"]["disabled"] is False)
    fake.periods = 2000  # a 40 s push: the e-stop, however slow the machine, lands during it
    try:
        client.click("Approve")
        wait_until(lambda: fake.last_seq.get(job_id, -1) >= 5)
        client.click("E-STOP")
        wait_until(lambda: fake.jobs[job_id]["state"] == "estopped")
    finally:
        fake.periods = 60
    # The push ended between two control periods: none was published after the latch.
    assert fake.last_seq[job_id] == fake.estop_seq[job_id] < 1999
    wait_until(lambda: "E-STOP ACTIVE" in (client.markdown_containing("Orchestrator") or ""))
    wait_until(lambda: f"Job {job_id} estopped" in client.titles())
    client.click("Release E-STOP")
    wait_until(lambda: not fake.estop.is_set())
    wait_until(
        lambda: (
            "E-STOP ACTIVE" not in (client.markdown_containing("Orchestrator") or "x E-STOP ACTIVE")
        )
    )


def test_orchestrator_down_is_a_visible_notification(
    client: ViserClient, fake: FakeOrchestrator
) -> None:
    fake.http.stop()
    try:
        wait_until(lambda: "unreachable" in (client.markdown_containing("Orchestrator") or ""))
        client.click("Submit pick job")
        wait_until(lambda: "Submit failed" in client.titles())
        body = next(n["body"] for n in client.notifications if n["title"] == "Submit failed")
        assert "unreachable" in body
        # E-STOP still stops the cells: straight on the broadcast key every cell obeys.
        client.click("E-STOP")
        wait_until(lambda: fake.bus_estops)
        assert fake.bus_estops[-1].source.startswith("dashboard-client-")
        wait_until(lambda: "E-STOP sent on the bus" in client.titles())
    finally:
        fake.restart_http()
    wait_until(lambda: "**up**" in (client.markdown_containing("Orchestrator") or ""))
    client.click("Release E-STOP")
    wait_until(
        lambda: (
            "E-STOP ACTIVE" not in (client.markdown_containing("Orchestrator") or "E-STOP ACTIVE")
        )
    )


def test_depth_point_cloud_from_the_cells_frame(client: ViserClient) -> None:
    client.set_value("Depth point cloud", True)
    wait_until(lambda: "/depth" in client.scene)
    pts = client.scene["/depth"]["props"]["points"]
    p = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    assert len(p) > 100 and np.allclose(p[:, 2], 0.0, atol=2e-3)  # the table plane, in W
    client.set_value("Depth point cloud", False)
    wait_until(lambda: "/depth" not in client.scene)


def test_assembly_plan_is_played_back(client: ViserClient, fake: FakeOrchestrator) -> None:
    r = httpx.post(
        f"{fake.url}/jobs",
        headers={"X-API-Key": API_KEY},
        json={"cell": "cell0", "spec": {"kind": "assemble"}},
    )
    assert r.status_code == 201
    wait_until(lambda: "/meso/peg" in client.scene and client.scene["/meso/peg"].get("position"))
    assert client.scene["/meso/peg"]["position"][:2] == pytest.approx((2.06e-3 * 100, 92e-6 * 100))
    assert "/meso/slot" in client.scene and "/meso/goal" in client.scene
    client.set_value("Step", 2)
    # Each step redraws the peg: between its create and its position messages it has none.
    wait_until(
        lambda: (
            client.scene["/meso/peg"].get("position", (1.0, 1.0))[:2]
            == pytest.approx((0.0, 0.0), abs=1e-9)
        )
    )
    wait_until(lambda: "/meso/probes/stp" in client.scene)
    md = wait_until(lambda: client.markdown_containing("push 2: rotation (rotate)"))
    assert md.startswith("2 pushes, drawn ×100")
    httpx.post(f"{fake.url}/jobs/{r.json()['id']}/reject", headers={"X-API-Key": API_KEY})


def test_cell_chooser_follows_the_live_cells(client: ViserClient, fake: FakeOrchestrator) -> None:
    wait_until(
        lambda: list(client.find("Cell")["props"]["options"]) == ["cell0", "cell1"]
    )  # from GET /workers
    client.set_value("Cell", "cell1")
    wait_until(
        lambda: "cell1" in fake.refreshed
    )  # the first estimate of the other cell was asked for
    assert fake.jobs and all(j["cell"] == "cell0" for j in fake.jobs.values())
    wait_until(lambda: "No job is running." in client.markdown())  # cell0's jobs are not cell1's
    client.set_value("Cell", "cell0")
    wait_until(lambda: "No job is running." not in client.markdown())  # back to cell0's latest job


def test_without_the_bus_telemetry_comes_from_the_job_events(fake: FakeOrchestrator) -> None:
    d = Dashboard(
        DashboardConfig(orchestrator_url=fake.url, api_key=API_KEY, port=0, poll_s=0.1)
    ).start()
    c = ViserClient(d.port)
    try:
        assert not d.on_bus
        wait_until(lambda: "/objects/apple_1" in c.scene)
        c.set_value("Target fruit", "apple_1")
        job_id = submit_pick(c, fake)
        wait_until(lambda: c.find("Approve")["props"]["disabled"] is False)
        c.click("Approve")
        wait_until(lambda: fake.jobs[job_id]["state"] == "succeeded", timeout=15)
        t, x, _ = wait_until(lambda: d_ if len((d_ := c.uplot("x (m)"))[0]) == 60 else None)
        assert np.allclose(x, [m["x"][0] for m in fake.telemetry[job_id]])  # every period, over SSE
    finally:
        c.close()
        d.stop()


def test_download_recording_through_the_dashboard(
    client: ViserClient, fake: FakeOrchestrator
) -> None:
    done = next(j for j in fake.jobs.values() if j["state"] == "succeeded")
    wait_until(lambda: done["id"] in client.find("Job")["props"]["options"])
    client.set_value("Job", done["id"])
    wait_until(lambda: client.find("Job")["value"] == done["id"])
    client.click("Download recording")
    d = wait_until(
        lambda: next((m for m in client.downloads if m["filename"] == f"{done['id']}.mcap"), None)
    )
    want = httpx.get(
        f"{fake.url}/jobs/{done['id']}/recording", headers={"X-API-Key": API_KEY}
    ).content
    assert d["size_bytes"] == len(want)  # the browser needs no API key: the dashboard fetched it


def test_charts_and_overlays_show_only_the_selected_cells_job(
    client: ViserClient, fake: FakeOrchestrator
) -> None:
    """Every period of the push, another cell's job and a stale job of the same cell publish
    telemetry too (1 m away): the charts and the slider boxes show the shown job only."""
    client.set_value("Target fruit", "apple_0")
    job_id = submit_pick(client, fake)
    wait_until(lambda: client.find("Approve")["props"]["disabled"] is False)
    fake.crosstalk = True
    try:
        client.click("Approve")
        wait_until(lambda: fake.jobs[job_id]["state"] == "succeeded", timeout=15)
    finally:
        fake.crosstalk = False
    mine = fake.telemetry[job_id]
    want_x = np.array([m["x"][0] for m in mine])
    t, x, x_ref = wait_until(lambda: d if len((d := client.uplot("x (m)"))[0]) == 60 else None)
    assert np.allclose(x, want_x) and np.max(np.abs(x - x_ref)) < 0.01
    est = client.scene["/live/estimate"]
    assert est["position"][:2] == pytest.approx((mine[-1]["x"][0], mine[-1]["x"][1]), abs=1e-9)


def test_the_scene_is_refreshed_when_a_job_ends(
    client: ViserClient, fake: FakeOrchestrator
) -> None:
    """A picked fruit leaves the table: when the job ends the dashboard draws a new estimate."""
    wait_until(lambda: "/objects/apple_1" in client.scene)
    client.set_value("Target fruit", "apple_1")
    fake.remove_picked = True
    try:
        job_id = submit_pick(client, fake)
        wait_until(lambda: client.find("Approve")["props"]["disabled"] is False)
        client.click("Approve")
        wait_until(lambda: fake.jobs[job_id]["state"] == "succeeded", timeout=15)
        wait_until(lambda: "/objects/apple_1" not in client.scene)
        wait_until(lambda: "apple_1" not in client.find("Target fruit")["props"]["options"])
        assert "/objects/apple_0" in client.scene
    finally:
        fake.remove_picked = False
        fake.picked.clear()
        rest(fake, "/scene?cell=cell0&refresh=true")  # the fruit is back for the next test
    wait_until(lambda: "/objects/apple_1" in client.scene)

"""The dashboard against the real service: ``pushpick up --cells 1`` on free loopback ports.

A Python client speaking viser's websocket protocol plays the operator: it clicks a fruit,
submits the pick, approves each plan as it arrives, sees the job succeed and checks what the
dashboard shows against the REST API. A push approved in the dashboard is then e-stopped from
the dashboard, and the cell's own state shows motion latched off within one control period.
One service instance serves the module.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_web_browser import assert_page_drawn, assert_rendered, columns, frac, redish, shot_until
from test_web_fakes import ViserClient, wait_until

from server import protocol as P
from server.headless_browser import CHROMIUM, Chromium
from tests.up_service import UpService

REPO = Path(__file__).resolve().parents[1]
TERMINAL = {s.value for s in P.TERMINAL_STATES}
pytestmark = pytest.mark.timeout(600)


class Service(UpService):
    def __init__(self, tmp: Path) -> None:
        super().__init__(tmp, cells=1)
        self.wait_ready()  # one JSON object: the dashboard printed nothing there
        self.http = self.client()

    def job(self, job_id: str) -> dict[str, Any]:
        return self.http.get(f"/jobs/{job_id}").json()


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    s = Service(tmp_path_factory.mktemp("web-up"))
    try:
        yield s
    finally:
        s.http.close()
        s.stop()


@pytest.fixture(scope="module")
def browser(svc: Service) -> Iterator[Chromium | None]:
    """Headless Chromium on the real dashboard, when refreshing the README screenshot
    (``PUSHPICK_UPDATE_SCREENSHOT=1``); rendering itself is tested in ``test_web_browser``, which
    keeps this module within its time budget."""
    if not os.environ.get("PUSHPICK_UPDATE_SCREENSHOT") or not Path(CHROMIUM).exists():
        yield None
        return
    b = Chromium(svc.tmp / "profile", svc.tmp / "chromium.log")
    b.goto(f"http://127.0.0.1:{svc.dash}/")
    wait_until(lambda: "Submit pick job" in b.text(), timeout=60)
    yield b
    b.close()


@pytest.fixture
def ui(svc: Service) -> Iterator[ViserClient]:
    assert svc.ready.get("dashboard_url") == f"http://127.0.0.1:{svc.dash}"
    c = ViserClient(svc.dash)
    yield c
    c.close()


def drive_approvals(
    svc: Service, ui: ViserClient, job_id: str, timeout_s: float = 240.0, on_plan: Any = None
) -> dict[str, Any]:
    """Approve every plan of ``job_id`` in the dashboard as it arrives (``on_plan()`` first
    sees it on screen); the final job."""
    deadline = time.monotonic() + timeout_s
    approved = 0
    while True:
        j = svc.job(job_id)
        if j["state"] in TERMINAL:
            return j | {"approvals": approved}
        assert time.monotonic() < deadline, f"job stuck in {j['state']}"
        if j["state"] == "awaiting_approval":
            md = wait_until(
                lambda: (
                    ui.markdown_containing(f"Job `{job_id}`")
                    if "waits for approval" in (ui.markdown_containing(f"Job `{job_id}`") or "")
                    else None
                ),
                timeout=20,
            )
            assert "passed its checks" in md, (
                md
            )  # the sim's plans must pass; if not, the dashboard says why
            wait_until(lambda: ui.find("Approve")["props"]["disabled"] is False, timeout=10)
            if on_plan is not None:
                on_plan()
            ui.click("Approve")
            approved += 1
            wait_until(
                lambda prev=j["updated_at"]: (
                    (k := svc.job(job_id))["state"] != "awaiting_approval"
                    or k["updated_at"] != prev
                ),
                timeout=30,
            )
        time.sleep(0.1)


def test_operator_picks_a_fruit_in_the_dashboard(
    svc: Service, ui: ViserClient, browser: Chromium | None
) -> None:
    scene = wait_until(
        lambda: (
            (r := svc.http.get("/scene", params={"cell": "cell0"})).status_code == 200 and r.json()
        ),
        timeout=60,
    )  # the dashboard asks perception for the first estimate
    fruit = sorted(o["id"] for o in scene["objects"] if o["kind"] == "apple")
    assert fruit, scene
    wait_until(lambda: all(f"/objects/{o['id']}" in ui.scene for o in scene["objects"]), timeout=30)
    wait_until(
        lambda: list(ui.find("Target fruit")["props"]["options"]) == ["auto", *fruit], timeout=10
    )
    if browser is not None:  # the page renders the real scene and the controls
        assert_rendered(
            shot_until(
                browser, svc.tmp / "1-start.png", lambda i: redish(columns(i)[1]) > 0.002, 60
            )
        )

    target = fruit[0]
    ui.click_node(f"/objects/{target}")
    wait_until(lambda: ui.find("Target fruit")["value"] == target)
    before = {j["id"] for j in svc.http.get("/jobs").json()}
    ui.click("Submit pick job")
    job_id = wait_until(
        lambda: next(iter({j["id"] for j in svc.http.get("/jobs").json()} - before), None),
        timeout=20,
    )
    req = svc.job(job_id)
    assert req["state"] not in TERMINAL or req["state"] == "succeeded"

    shots: list[Path] = []

    def on_plan() -> None:
        if browser is None or shots:
            return
        wait_until(
            lambda: "waits for approval" in browser.text() and browser.button_enabled("Approve"),
            timeout=20,
        )
        browser.dismiss_notifications()
        shots.append(svc.tmp / "2-plan.png")
        assert_rendered(
            shot_until(
                browser, shots[0], lambda i: frac(columns(i)[2], (64, 192, 87), 45) > 0.002, 30
            )
        )
        if os.environ.get("PUSHPICK_UPDATE_SCREENSHOT"):
            shutil.copy(shots[0], REPO / "docs" / "dashboard.png")

    done = drive_approvals(svc, ui, job_id, on_plan=on_plan)
    assert done["state"] == "succeeded", done
    assert done["approvals"] >= 1
    wait_until(lambda: f"Job {job_id} succeeded" in ui.titles(), timeout=20)
    row = wait_until(
        lambda: next(
            (
                ln
                for ln in (ui.markdown_containing("| job |") or "").splitlines()
                if f"`{job_id}`" in ln and "**succeeded**" in ln
            ),
            None,
        ),
        timeout=10,
    )
    assert target in row
    activity = ui.markdown_containing("**Activity**") or ""
    assert f"approve job {job_id} (ok)" in activity and "client " in activity


def test_estop_in_the_dashboard_ends_a_running_push(
    svc: Service, ui: ViserClient, browser: Chromium | None
) -> None:
    scene = svc.http.get("/scene", params={"cell": "cell0", "refresh": "true"}).json()
    brick = next(o for o in scene["objects"] if o["kind"] in ("brick", "crate"))
    x, y = brick["X_WO"]["p"][:2]
    spec = {
        "kind": "push",
        "object_id": brick["id"],
        "target": {"x": x + 0.10, "y": y},
    }

    tel: list[tuple[float, P.TelemetryMsg]] = []
    states: list[tuple[float, P.CellState]] = []
    with svc.watch_bus() as z:
        z.declare_subscriber(
            P.key("cell0", "control", P.CONTROL_TELEMETRY),
            lambda s: tel.append(
                (time.monotonic(), P.decode(P.TelemetryMsg, s.payload.to_bytes()))
            ),
        )
        z.declare_subscriber(
            P.key("cell0", "cell", P.CELL_STATE),
            lambda s: states.append(
                (time.monotonic(), P.decode(P.CellState, s.payload.to_bytes()))
            ),
        )
        wait_until(lambda: len(states) >= 5, timeout=60)  # this session hears the cell
        r = svc.http.post("/jobs", json={"cell": "cell0", "approval": "operator", "spec": spec})
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
        wait_until(lambda: svc.job(job_id)["state"] == "awaiting_approval", timeout=120)
        md = wait_until(  # the job on screen is this one, waiting: Approve approves it
            lambda: (
                "waits for approval" in (m := ui.markdown_containing(f"Job `{job_id}`") or "") and m
            ),
            timeout=20,
        )
        wait_until(lambda: ui.find("Approve")["props"]["disabled"] is False, timeout=20)
        ui.click("Approve")
        wait_until(lambda: svc.job(job_id)["state"] != "awaiting_approval", timeout=60)
        svc.wait_streaming(
            svc.http, job_id, lambda: sum(1 for _, m in list(tel) if m.job_id == job_id), 5
        )
        assert svc.job(job_id)["state"] == "executing", md
        assert svc.job(job_id)["state"] == "executing"
        t_click = time.monotonic()
        ui.click("E-STOP")
        end = wait_until(lambda: (j := svc.job(job_id))["state"] in TERMINAL and j, timeout=20)
        t_latch, latched = wait_until(
            lambda: next(((t, st) for t, st in states if st.estopped), None), timeout=10
        )
        time.sleep(0.5)
        after = [st for t, st in states if t > t_latch]
    # Motion latched off within one control period: at most the one period already in flight
    # was computed from a cell state at or after the latch (the cell's clock, not the arrival
    # order over two links through the router), and the pusher stays still.
    mine = [m for _, m in tel if m.job_id == job_id]
    late = [m for m in mine if m.t_s >= latched.t_s]
    period = (mine[-1].t_s - mine[0].t_s) / max(1, len(mine) - 1)
    print(
        "\ne-stop from the dashboard: click -> cell latched"
        f" {1e3 * (t_latch - t_click):.0f} ms wall; "
        f"{len(mine)} periods of {1e3 * period:.1f} ms,"
        f" {len(late)} computed at or after the latch; job {end['state']}"
    )
    assert len(late) <= 1, [m.seq for m in late]
    assert latched.v_WP == [0.0, 0.0] and all(st.estopped and st.v_WP == [0.0, 0.0] for st in after)
    if browser is not None:
        # The lockstep push is faster than a screenshot: the page after it, charts drawn. The
        # first test picked the scene's fruit, and the scene refreshes when a job ends.
        assert_page_drawn(
            shot_until(
                browser,
                svc.tmp / "3-pushed.png",
                lambda i: frac(columns(i)[0], (31, 119, 180), 40) > 0.001,
                30,
            )
        )
    wait_until(
        lambda: "E-STOP ACTIVE" in (ui.markdown_containing("**Orchestrator**") or ""), timeout=10
    )
    ui.click("Release E-STOP")
    wait_until(
        lambda: (
            "E-STOP ACTIVE" not in (ui.markdown_containing("**Orchestrator**") or "E-STOP ACTIVE")
        ),
        timeout=20,
    )
    assert end["state"] == "estopped", end

"""The dashboard in a real browser: Debian's headless Chromium, driven by Playwright
(``server/headless_browser.py``).

The page must render the scene and the controls (not a blank or an error page) at the start,
while a plan waits, and during a push; the E-STOP button pressed in the page ends the push as
``estopped``. Then, under two CPU burners, the E-STOP is clicked a few times while a real cell
process (``pushpick cell``) listens: every click must latch the cell (the times are printed,
never asserted; the many-sample median / p95 is ``pushpick bench estop-browser``).
Screenshots of the run are kept under the test's temporary folder. (The README's
``docs/dashboard.png`` comes from the real service: ``PUSHPICK_UPDATE_SCREENSHOT=1`` on
``test_web_up.py``.)
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_web_fakes import API_KEY, FakeOrchestrator, ViserClient, wait_until

from server import protocol as P
from server.bus import Bus, BusConfig
from server.headless_browser import CHROMIUM, SIZE, Chromium, burners
from web.dashboard import Dashboard, DashboardConfig

REPO = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.skipif(
        not Path(CHROMIUM).exists(),
        reason="chromium-headless-shell is not installed (scripts/install-system-deps.sh)",
    ),
    pytest.mark.timeout(900),
]


# -- what "renders" means, in pixels ---------------------------------------------------------------


def frac(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> float:
    """Fraction of pixels within ``tol`` (per channel) of colour ``rgb``."""
    d = np.abs(img.astype(int) - np.array(rgb)).max(axis=2)
    return float((d <= tol).mean())


def redish(img: np.ndarray) -> float:
    """Fraction of saturated red pixels (the shaded fruit meshes, the E-STOP button)."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return float(((r > 150) & (g < 100) & (b < 100)).mean())


def columns(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left chart panel, 3D canvas, right control panel (the layout the dashboard docks)."""
    w = img.shape[1]
    return img[:, : int(0.28 * w)], img[:, int(0.32 * w) : int(0.68 * w)], img[:, int(0.72 * w) :]


def assert_page_drawn(img: np.ndarray) -> None:
    """The page drew: not blank, the E-STOP button, a shaded 3D view."""
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    assert img.std() > 20, "blank page"
    _, scene, controls = columns(img)
    assert redish(controls) > 0.003, "no E-STOP button"
    assert len(np.unique(scene.reshape(-1, 3)[::7], axis=0)) > 200, (
        "3D view is flat (WebGL did not render)"
    )


def assert_rendered(img: np.ndarray) -> None:
    """The page drew, with fruit on the table in the 3D view."""
    assert_page_drawn(img)
    assert redish(columns(img)[1]) > 0.002, "no fruit drawn in the 3D view"


def shot_until(browser: Chromium, path: Path, cond: Any, timeout: float = 60.0) -> np.ndarray:
    """Screenshots until ``cond(img)`` holds (WebGL in software needs a moment to draw)."""
    box: list[np.ndarray] = []

    def ok() -> bool:
        box[:] = [browser.screenshot(path)]
        return bool(cond(box[0]))

    wait_until(ok, timeout=timeout, every=0.5)
    return box[0]


# -- a real cell and CPU burners -------------------------------------------------------------------


class CellProcess:
    """``pushpick cell`` (the simulator, realtime clock) on the fake's bus, and a watcher of its
    ``cell/state`` that stamps every latch change on arrival."""

    def __init__(self, endpoint: str, out: Path, cell: str = "cell0") -> None:
        self._err = (out / "cell.log").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "cell", "sim", "--cell", cell]
            + ["--clock", "realtime", "--connect", endpoint],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self._err,
        )
        self.bus = Bus.open(BusConfig(connect=(endpoint,)))
        self.latched: list[tuple[float, bool]] = []  # (monotonic arrival, estopped) on change
        self._lock = threading.Lock()

        def on_state(sample: Any) -> None:
            st = P.decode(P.CellState, sample.payload.to_bytes())
            now = time.monotonic()
            with self._lock:
                if not self.latched or self.latched[-1][1] != st.estopped:
                    self.latched.append((now, st.estopped))

        self.bus.session.declare_subscriber(P.key(cell, "cell", P.CELL_STATE), on_state)
        wait_until(lambda: self.latched, timeout=120)  # the cell is up and publishing

    def latch_after(self, t0: float, estopped: bool = True) -> float | None:
        with self._lock:
            return next((t for t, e in self.latched if t >= t0 and e == estopped), None)

    def state(self) -> bool | None:
        with self._lock:
            return self.latched[-1][1] if self.latched else None

    def close(self) -> None:
        self.bus.close()
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self._err.close()


# -- the tests -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stack(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[FakeOrchestrator, Dashboard, Chromium, Path]]:
    out = tmp_path_factory.mktemp("web-browser")
    fake = FakeOrchestrator(period_s=0.03, periods=3000)  # a long push so the page can watch it
    dash = Dashboard(
        DashboardConfig(
            orchestrator_url=fake.url,
            api_key=API_KEY,
            port=0,
            zenoh_connect=(fake.zenoh_endpoint,),
            poll_s=0.15,
        )
    ).start()
    browser = Chromium(out / "profile", out / "chromium.log")
    try:
        yield fake, dash, browser, out
    finally:
        browser.close()
        dash.stop()
        fake.close()


def test_page_renders_start_plan_and_push_and_estop_works(
    stack: tuple[FakeOrchestrator, Dashboard, Chromium, Path],
) -> None:
    fake, dash, browser, out = stack
    browser.goto(f"http://127.0.0.1:{dash.port}/")
    wait_until(
        lambda: "Submit pick job" in browser.text() and "E-STOP" in browser.text(), timeout=90
    )
    assert dash.server is not None
    wait_until(
        lambda: any(c.camera is not None for c in dash.server.get_clients().values()),  # type: ignore[union-attr]
        timeout=30,
    )

    # 1. At the start: scene (fruit, bricks, table) and controls.
    img = shot_until(browser, out / "1-start.png", lambda i: redish(columns(i)[1]) > 0.002, 90)
    assert_rendered(img)
    text = browser.text()
    assert "Version mismatch" not in text and "Workers (liveliness)" in text
    if "Software WebGL" in text:
        browser.dismiss_notifications()
        wait_until(lambda: "Software WebGL" not in browser.text(), timeout=20)

    # 2. A plan waits: pick apple_0 (selected over the websocket protocol), submit in the page.
    py = ViserClient(dash.port)
    try:
        py.click_node("/objects/apple_0")
        wait_until(lambda: py.find("Target fruit")["value"] == "apple_0", timeout=20)
    finally:
        py.close()
    before = set(fake.jobs)
    assert browser.click_button("Submit pick job")
    job_id = wait_until(lambda: next(iter(set(fake.jobs) - before), None), timeout=20)
    wait_until(
        lambda: "waits for approval" in browser.text() and browser.button_enabled("Approve"),
        timeout=40,
    )
    img = shot_until(
        browser, out / "2-plan.png", lambda i: frac(columns(i)[2], (64, 192, 87), 45) > 0.002, 60
    )
    assert_rendered(img)
    assert "92% of 12 runs" in browser.text() and "final poses vs target" in browser.text()

    # 3. During the push: live charts in the left panel fill with the telemetry.
    assert browser.click_button("Approve")
    wait_until(lambda: fake.last_seq.get(job_id, -1) >= 30, timeout=40)
    wait_until(lambda: "executing" in browser.text(), timeout=20)
    img = shot_until(
        browser, out / "3-push.png", lambda i: frac(columns(i)[0], (31, 119, 180), 40) > 0.001
    )
    assert_rendered(img)
    assert "mode" in browser.text() and "solve" in browser.text()

    # 4. E-STOP pressed in the page ends the running push as estopped.
    assert fake.jobs[job_id]["state"] == "executing"
    assert browser.click_button("E-STOP")
    wait_until(lambda: fake.jobs[job_id]["state"] == "estopped", timeout=20)
    assert fake.last_seq[job_id] == fake.estop_seq[job_id] < fake.periods - 1
    assert fake.bus_estops and fake.bus_estops[-1].source.startswith("dashboard-client-")
    wait_until(lambda: "E-STOP ACTIVE" in browser.text(), timeout=20)
    browser.screenshot(out / "4-estopped.png")
    assert browser.click_button("Release E-STOP")
    wait_until(lambda: not fake.estop.is_set(), timeout=20)
    for name in ("1-start.png", "2-plan.png", "3-push.png", "4-estopped.png"):
        assert (out / name).stat().st_size > 10_000


CLICKS = 3  # enough to show every click latches; the latency figure is the bench's


def test_estop_click_latches_the_cell_under_two_cpu_burners(
    stack: tuple[FakeOrchestrator, Dashboard, Chromium, Path],
) -> None:
    """Each click of E-STOP in the page latches a real cell process, with two busy loops
    competing for the two cores; the click-to-latch times are printed, not asserted
    (``pushpick bench estop-browser --json`` measures their median / p95 on many clicks)."""
    fake, dash, browser, out = stack
    cell = CellProcess(fake.zenoh_endpoint, out)
    burn = burners(2, seconds=300.0)
    latencies: list[float] = []
    splits: list[tuple[float, float, float]] = []  # click -> viser callback -> bus put -> latch
    try:
        url = f"http://127.0.0.1:{dash.port}/"
        if browser.page.url != url:  # run alone; otherwise the page the first test loaded
            browser.goto(url)
        wait_until(lambda: browser.button_enabled("E-STOP"), timeout=120)
        wait_until(lambda: "E-STOP ACTIVE" not in browser.text(), timeout=60)
        browser.dismiss_notifications()
        x, y = browser.button_center("E-STOP")
        n_bus = len(fake.bus_estops)
        n_rec = sum(1 for a in fake.audit if a[0] == "estop")
        for k in range(CLICKS):
            wait_until(lambda: cell.state() is False, timeout=60)
            time.sleep(0.3)  # let the page settle between presses, like an operator would
            n = len(dash.estop.presses)
            t0 = time.monotonic()
            browser.page.mouse.click(x, y)
            t_latch = wait_until(lambda t0=t0: cell.latch_after(t0), timeout=60)
            latencies.append(t_latch - t0)
            wait_until(lambda n=n: len(dash.estop.presses) > n)
            clicked, published = dash.estop.presses[n]
            splits.append((clicked - t0, published - clicked, t_latch - published))
            assert browser.click_button("Release E-STOP"), f"click {k}: no Release button"
            wait_until(lambda t=t_latch: cell.latch_after(t, estopped=False), timeout=60)
    finally:
        for b in burn:
            b.kill()
            b.wait(10)
        cell.close()
    ms = 1e3 * np.asarray(latencies)
    figures = {
        "clicks": len(ms),
        "burners": 2,
        "click_to_latch_median_ms": round(float(np.median(ms)), 1),
        "click_to_latch_p95_ms": round(float(np.percentile(ms, 95)), 1),
        "click_to_latch_max_ms": round(float(ms.max()), 1),
    }
    # Where the time goes (medians): the browser and viser until the dashboard's callback, the
    # dashboard until the broadcast is out, the bus and the cell until its state shows the latch.
    parts = np.median(1e3 * np.asarray(splits), axis=0)
    names = ("click_to_callback", "callback_to_publish", "publish_to_latch")
    for name, v in zip(names, parts, strict=True):
        figures[f"{name}_median_ms"] = round(float(v), 1)
    print(f"\ne-stop click -> cell latch (two CPU burners): {json.dumps(figures)}")
    (out / "estop_latency.json").write_text(json.dumps(figures | {"ms": ms.tolist()}))
    assert len(latencies) == CLICKS  # every click latched the cell
    got = fake.bus_estops[n_bus:]
    assert len(got) == CLICKS and all(e.source.startswith("dashboard-client-") for e in got)
    records = [a for a in fake.audit if a[0] == "estop"][n_rec:]
    assert len(records) == CLICKS  # and each press was recorded over REST

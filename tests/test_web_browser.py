"""The dashboard in a real browser: Debian's headless Chromium, driven over the DevTools protocol.

The page must render the scene and the controls (not a blank or an error page) at the start,
while a plan waits, and during a push; the E-STOP button pressed in the page ends the push as
``estopped``. Screenshots of the run are kept under the test's temporary folder. (The README's
``docs/dashboard.png`` comes from the real service: ``PUSHPICK_UPDATE_SCREENSHOT=1`` on
``test_web_up.py``.)
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
import websockets.sync.client
from test_web_fakes import API_KEY, FakeOrchestrator, ViserClient, wait_until

from web.dashboard import Dashboard, DashboardConfig

CHROMIUM = shutil.which("chromium-headless-shell") or "/usr/bin/chromium-headless-shell"
SIZE = (1280, 800)

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(),
    reason="chromium-headless-shell is not installed (scripts/install-system-deps.sh installs it)",
)


class Chromium:
    """One headless Chromium with an empty profile, no network beyond loopback, one page."""

    def __init__(self, profile: Path, log: Path) -> None:
        profile.mkdir(parents=True, exist_ok=True)
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={profile}",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                f"--window-size={SIZE[0]},{SIZE[1]}",
                "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            # Debian's chromium-headless-shell is a shell wrapper around the real binary: give the
            # browser its own process group so close() stops all of it, not just the wrapper.
            stdout=self._log,
            stderr=self._log,
            start_new_session=True,
        )
        self.ws: Any = None
        self._ids = itertools.count(1)
        try:
            port_file = profile / "DevToolsActivePort"
            port = int(
                wait_until(
                    lambda: port_file.exists() and port_file.read_text().split("\n")[0], timeout=60
                )
            )
            pages = wait_until(
                lambda: [
                    t
                    for t in httpx.get(f"http://127.0.0.1:{port}/json/list").json()
                    if t["type"] == "page"
                ],
                timeout=20,
            )
            self.ws = websockets.sync.client.connect(
                pages[0]["webSocketDebuggerUrl"], max_size=None
            )
        except BaseException:
            self.close()  # never leave a browser behind
            raise

    def close(self) -> None:
        try:
            if self.ws is not None:
                self.ws.close()
        finally:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(self.proc.pid, sig)  # the group's id is the wrapper's pid
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(10)
                    time.sleep(0.5)  # let the group's other members exit too
                except subprocess.TimeoutExpired:
                    continue
            self._log.close()

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        i = next(self._ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            m = json.loads(self.ws.recv(timeout=120))  # software WebGL on a loaded machine is slow
            if m.get("id") == i:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})

    def goto(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def js(self, expr: str) -> Any:
        return self.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"].get(
            "value"
        )

    def text(self) -> str:
        return str(self.js("document.body ? document.body.innerText : ''") or "")

    def click_button(self, label: str) -> bool:
        """Click the enabled page button whose text is ``label`` (False if none)."""
        return bool(
            self.js(
                f"(() => {{ const b = [...document.querySelectorAll('button')].find("
                f"x => x.innerText.trim() === {json.dumps(label)} && !x.disabled);"
                " if (b) b.click(); return !!b; })()"
            )
        )

    def button_enabled(self, label: str) -> bool:
        return bool(
            self.js(
                f"[...document.querySelectorAll('button')].some("
                f"x => x.innerText.trim() === {json.dumps(label)} && !x.disabled)"
            )
        )

    def dismiss_notifications(self) -> int:
        """Close every notification (the software-WebGL toast would hide part of the scene)."""
        return int(
            self.js(
                "(() => { const b = [...document.querySelectorAll('[role=alert] button')];"
                " b.forEach(x => x.click()); return b.length; })()"
            )
            or 0
        )

    def screenshot(self, path: Path) -> np.ndarray:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        path.write_bytes(png)
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        return img[:, :, ::-1]  # RGB


# -- what "renders" means, in pixels -------------------------------------------------------------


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


def assert_rendered(img: np.ndarray) -> None:
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    assert img.std() > 20, "blank page"
    _, scene, controls = columns(img)
    assert redish(scene) > 0.002, "no fruit drawn in the 3D view"
    assert redish(controls) > 0.003, "no E-STOP button"
    assert len(np.unique(scene.reshape(-1, 3)[::7], axis=0)) > 200, (
        "3D view is flat (WebGL did not render)"
    )


def shot_until(browser: Chromium, path: Path, cond: Any, timeout: float = 30.0) -> np.ndarray:
    """Screenshots until ``cond(img)`` holds (WebGL in software needs a moment to draw)."""
    box: list[np.ndarray] = []

    def ok() -> bool:
        box[:] = [browser.screenshot(path)]
        return bool(cond(box[0]))

    wait_until(ok, timeout=timeout, every=0.5)
    return box[0]


# -- the test --------------------------------------------------------------------------------------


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
        lambda: "Submit pick job" in browser.text() and "E-STOP" in browser.text(), timeout=40
    )
    wait_until(
        lambda: any(c.camera is not None for c in dash.server.get_clients().values()), timeout=20
    )  # type: ignore[union-attr]

    # 1. At the start: scene (fruit, bricks, table) and controls.
    img = shot_until(
        browser, out / "1-start.png", lambda i: redish(columns(i)[1]) > 0.002, timeout=40
    )
    assert_rendered(img)
    text = browser.text()
    assert "Version mismatch" not in text and "Workers (liveliness)" in text
    if "Software WebGL" in text:
        browser.dismiss_notifications()
        wait_until(lambda: "Software WebGL" not in browser.text(), timeout=10)

    # 2. A plan waits: pick apple_0 (selected over the websocket protocol), submit in the page.
    py = ViserClient(dash.port)
    try:
        py.click_node("/objects/apple_0")
        wait_until(lambda: py.find("Target fruit")["value"] == "apple_0")
    finally:
        py.close()
    before = set(fake.jobs)
    assert browser.click_button("Submit pick job")
    job_id = wait_until(lambda: next(iter(set(fake.jobs) - before), None))
    wait_until(
        lambda: "waits for approval" in browser.text() and browser.button_enabled("Approve"),
        timeout=20,
    )
    img = browser.screenshot(out / "2-plan.png")
    assert_rendered(img)
    _, scene, controls = columns(img)
    assert frac(controls, (64, 192, 87), 45) > 0.002, "no green Approve button"
    assert "92% of 12 runs" in browser.text()

    # 3. During the push: live charts in the left panel fill with the telemetry.
    assert browser.click_button("Approve")
    wait_until(lambda: fake.last_seq.get(job_id, -1) >= 30, timeout=20)
    wait_until(lambda: "executing" in browser.text(), timeout=10)
    img = shot_until(
        browser, out / "3-push.png", lambda i: frac(columns(i)[0], (31, 119, 180), 40) > 0.001
    )
    assert_rendered(img)
    assert "mode" in browser.text() and "solve" in browser.text()

    # 4. E-STOP pressed in the page ends the running push as estopped.
    assert fake.jobs[job_id]["state"] == "executing"
    assert browser.click_button("E-STOP")
    wait_until(lambda: fake.jobs[job_id]["state"] == "estopped", timeout=10)
    assert fake.last_seq[job_id] == fake.estop_seq[job_id] < fake.periods - 1
    wait_until(lambda: "E-STOP ACTIVE" in browser.text(), timeout=10)
    browser.screenshot(out / "4-estopped.png")
    assert browser.click_button("Release E-STOP")
    wait_until(lambda: not fake.estop.is_set())
    for name in ("1-start.png", "2-plan.png", "3-push.png", "4-estopped.png"):
        assert (out / name).stat().st_size > 10_000

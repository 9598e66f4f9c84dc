"""``pushpick bench estop-browser``: the dashboard's E-STOP from click to cell latch, in a browser.

A real ``pushpick up --cells 1`` (authenticated bus, sim cell, workers, orchestrator, dashboard)
on free loopback ports; its dashboard open in headless Chromium (``server/headless_browser.py``,
WebGL in software); ``--burners`` busy loops competing for the cores. Each round waits until the
cell is unlatched, clicks E-STOP with the mouse (Playwright's input events, as a user's), and
stamps the arrival of the first ``cell/state`` of cell0 that reads ``estopped`` (watched as the
dashboard role); then releases the latch over REST. Also split: click to the page's own ``click``
event (the browser: input handling and whatever the page's main thread was doing, e.g. drawing
the 3D scene), and that event to the latch (viser's websocket, the dashboard's callback, the
bus, the cell's next state).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from server.headless_browser import Chromium, burners
from server.service_bench import poll, running_up, watch_bus

# Wall-clock time of the page's click events (the browser's and this process's clocks are the
# same machine's: the split is good to a millisecond).
_LISTEN = (
    "window.__clicks = []; document.addEventListener('click', "
    "() => window.__clicks.push(performance.timeOrigin + performance.now()), true);"
)


def _wait(pred: Any, what: str, timeout_s: float) -> Any:
    return poll(pred, f"bench estop-browser: {what}", timeout_s, every_s=0.005)


def _held(api: Any) -> bool:
    """The orchestrator holds an e-stop latch (``GET /estop``: every cell, or some)."""
    r = api.get("/estop")
    return r.status_code == 200 and (bool(r.json().get("all")) or bool(r.json().get("cells")))


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "median": round(float(np.median(a)), 1),
        "p95": round(float(np.percentile(a, 95)), 1),
        "max": round(float(a.max()), 1),
    }


def run(
    clicks: int = 20,
    n_burners: int = 2,
    shadows: bool = False,
    fixed_dpr: float | None = None,
    timeout_s: float = 600.0,
) -> dict[str, Any]:
    """Click the dashboard's E-STOP ``clicks`` times under ``n_burners`` busy loops; the
    click-to-latch times (ms) as median / p95 / max, with their split and every sample.

    ``shadows`` turns the scene's shadow maps on (the dashboard's default is off);
    ``fixed_dpr`` opens the page with viser's ``?fixedDpr=`` (a lower canvas resolution)."""
    import httpx

    from server import protocol as P
    from server.headless_browser import CHROMIUM

    env = {"PUSHPICK_DASHBOARD_SHADOWS": "1"} if shadows else {}
    with running_up(1, timeout_s, dashboard=True, env=env) as (ready, router, tmp):
        lock = threading.Lock()
        latched: list[tuple[float, bool]] = []  # (monotonic arrival, estopped) on change

        def on_state(smp: Any) -> None:
            st = P.decode(P.CellState, smp.payload.to_bytes())
            now = time.monotonic()
            with lock:
                if not latched or latched[-1][1] != st.estopped:
                    latched.append((now, st.estopped))

        def latch_after(t0: float, estopped: bool = True) -> float | None:
            with lock:
                return next((t for t, e in latched if t >= t0 and e == estopped), None)

        def state() -> bool | None:
            with lock:
                return latched[-1][1] if latched else None

        api = httpx.Client(
            base_url=ready["api_url"], headers={"X-API-Key": ready["api_key"]}, timeout=60.0
        )
        with watch_bus(tmp / "data", router) as z:
            z.declare_subscriber(P.key("cell0", "cell", P.CELL_STATE), on_state)
            _wait(lambda: state() is not None, "no state from cell0", timeout_s)
            browser = Chromium(tmp / "chromium-profile", tmp / "chromium.log")
            burn: list[Any] = []
            total: list[float] = []
            to_page: list[float] = []
            try:
                q = f"?fixedDpr={fixed_dpr}" if fixed_dpr is not None else ""
                browser.goto(f"{ready['dashboard_url']}/{q}")
                _wait(lambda: browser.button_enabled("E-STOP"), "no E-STOP button", timeout_s)
                _wait(lambda: "Workers (liveliness)" in browser.text(), "no panels", timeout_s)
                time.sleep(3.0)  # the first scene drawn
                browser.dismiss_notifications()
                browser.page.evaluate(_LISTEN)
                x, y = browser.button_center("E-STOP")
                burn = burners(n_burners, seconds=timeout_s + 60.0 * clicks)
                time.sleep(1.0)
                for _ in range(clicks):
                    _wait(lambda: state() is False, "cell0 did not release", 60.0)
                    time.sleep(0.5)  # like an operator: not a double click
                    browser.page.evaluate("window.__clicks.length = 0")
                    t0, w0 = time.monotonic(), time.time()
                    browser.page.mouse.click(x, y)
                    t_latch = _wait(lambda t0=t0: latch_after(t0), "no latch", 60.0)
                    total.append(1e3 * (t_latch - t0))
                    page = browser.page.evaluate("window.__clicks.slice(0, 1)")
                    if page:
                        to_page.append(float(page[0]) - 1e3 * w0)
                    # The dashboard's POST /estop (the record) follows its broadcast: a
                    # release before it arrives would be latched again by it.
                    _wait(lambda: _held(api), "the orchestrator never recorded the e-stop", 60.0)
                    r = api.post("/estop/release", json={"cell": "cell0", "source": "bench"})
                    if r.status_code != 200:
                        raise RuntimeError(f"bench estop-browser: release failed: {r.text}")
            finally:
                for b in burn:
                    b.kill()
                    b.wait(10)
                browser.close()
                api.close()
    out: dict[str, Any] = {
        "clicks": len(total),
        "burners": n_burners,
        "shadows": shadows,
        "fixed_dpr": fixed_dpr,
        "browser": CHROMIUM,
        "click_to_latch_ms": _stats(total),
        "click_to_page_event_ms": _stats(to_page) if to_page else None,
        "samples_ms": [round(v, 1) for v in total],
        "ready_s": ready["ready_s"],
    }
    out["click_to_latch_median_ms"] = out["click_to_latch_ms"]["median"]
    out["click_to_latch_p95_ms"] = out["click_to_latch_ms"]["p95"]
    return out

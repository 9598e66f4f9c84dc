"""The E-STOP panel: the red button, its release, and the orchestrator / latch status banner.

The button has its own thread, so a slow poll never delays it. A press publishes an
``EstopRequest`` on the broadcast key every cell obeys (``pushpick/all/estop``, a never-drop
publisher declared at start) *first*, then calls ``POST /estop`` for the record (the
orchestrator logs who pressed it and ends the running jobs as ``estopped``). Release goes
through the REST API only: it is an explicit, logged request the orchestrator forwards.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from typing import Any

import viser

from server import protocol as P
from web.state import Shared, operator, set_text

log = logging.getLogger("pushpick.web")


class EstopPanel:
    """E-STOP, Release E-STOP and the status line (orchestrator up, latch active)."""

    def __init__(self, sh: Shared) -> None:
        self.sh = sh
        gui = sh.server.gui
        self._requests: queue.Queue[tuple[str, int | None, float]] = queue.Queue()
        self._pub: Any = None
        # (clicked, published) monotonic times of the last presses: when viser delivered the
        # click and when the broadcast went out (what a latency measurement splits on).
        self.presses: deque[tuple[float, float]] = deque(maxlen=100)
        self.button = gui.add_button(
            "E-STOP",
            color="red",
            icon=viser.Icon.HAND_STOP,
            hint="Stop all motion now (every cell)",
        )
        # Not through the shared action queue: a click must never wait behind a poll.
        self.button.on_click(
            lambda ev: self._requests.put(("estop", ev.client_id, time.monotonic()))
        )
        self.release_btn = gui.add_button(
            "Release E-STOP", color="gray", hint="Release the e-stop latch (logged)"
        )
        self.release_btn.on_click(
            lambda ev: self._requests.put(("release", ev.client_id, time.monotonic()))
        )
        self.status_md = gui.add_markdown("**Orchestrator:** connecting…")
        self._thread: threading.Thread | None = None

    def attach_bus(self, bus: Any) -> None:
        """Declare the broadcast publisher now, so a press pays no declaration."""
        self._pub = bus.publisher(P.ESTOP_ALL, never_drop=True)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="dashboard-estop", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._requests.put(("quit", None, 0.0))
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def render_status(self, error: str = "") -> None:
        """The banner every browser shares: orchestrator reachability and the latch."""
        up = self.sh.orchestrator_up
        s = "**up**" if up else f"**UNREACHABLE** — {error}" if up is False else "connecting…"
        estop = "\n\n**E-STOP ACTIVE** — release it to run jobs." if self.sh.estopped else ""
        set_text(self.status_md, f"**Orchestrator** `{self.sh.cfg.orchestrator_url}`: {s}{estop}")

    # -- the button's thread ----------------------------------------------------------------------
    def _loop(self) -> None:
        while True:
            kind, client_id, clicked = self._requests.get()
            if kind == "quit":
                return
            try:
                if kind == "estop":
                    self._estop(client_id, clicked)
                else:
                    self._release(client_id)
            except Exception:  # the button must keep working after any failure
                log.exception("e-stop panel")

    def _estop(self, client_id: int | None, clicked: float) -> None:
        who = operator(client_id)
        on_bus = self._broadcast(who)  # first: the cells latch on it without the orchestrator
        self.presses.append((clicked, time.monotonic()))
        res = self.sh.api.estop(who)  # then the record, and cells the bus may not reach
        self.sh.audit("E-STOP", client_id, "(bus broadcast and REST)" if on_bus else "(REST)", res)
        if res.ok or on_bus:
            self.sh.estopped = True
            self.sh.next_slow = 0.0  # re-read the latch from the orchestrator soon
        if res.ok:
            self.sh.notify("E-STOP", "motion stopped; running jobs end as estopped", None)
        elif on_bus:
            self.sh.notify(
                "E-STOP sent on the bus",
                f"the orchestrator did not confirm ({res.error}); "
                "every cell latches on the broadcast",
                None,
            )
        else:
            self.sh.notify("E-STOP failed", res.error, client_id)
        self.render_status()

    def _release(self, client_id: int | None) -> None:
        res = self.sh.api.estop_release(operator(client_id))
        self.sh.audit("release E-STOP", client_id, "", res)
        if res.ok:
            self.sh.estopped = False
            self.sh.next_slow = 0.0
            self.sh.notify("E-STOP released", "the latch is released", None, color="green")
            self.render_status()
        else:
            self.sh.notify("Release failed", res.error, client_id)

    def _broadcast(self, who: str) -> bool:
        if self._pub is None:
            return False
        try:
            self._pub.put(P.EstopRequest(source=who, reason=f"e-stop by {who} (dashboard)"))
        except Exception as exc:  # the bus is gone: the REST call still goes out
            log.error("broadcast e-stop failed: %s", exc)
            return False
        return True

"""The state every panel of the dashboard shares, in one place, and the small GUI helpers.

One ``Shared`` per dashboard. Panels read and write it only on the consumer thread (viser and
Zenoh callbacks only enqueue: ``Shared.enqueue``); the E-STOP thread writes only ``estopped``
and ``next_slow``, single assignments that need no lock.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import viser

from web.client import ApiClient, ApiResult, JobView
from web.config import DashboardConfig

log = logging.getLogger("pushpick.web")

Handler = Callable[[Any, "int | None"], None]


@dataclass
class Shared:
    """What the panels share: configuration, the REST client, the viser server, the jobs."""

    cfg: DashboardConfig
    api: ApiClient
    server: viser.ViserServer
    actions: queue.Queue[tuple[str, Any, int | None]] = field(default_factory=queue.Queue)
    handlers: dict[str, Handler] = field(default_factory=dict)
    bus: Any = None  # server.bus.Bus when the dashboard is on the bus
    jobs: list[JobView] = field(default_factory=list)  # newest first
    focus: JobView | None = None  # the job the panels show: the selected cell's running or latest
    shown_job: str | None = None  # the focus as last drawn (what a click acts on)
    cell: str = ""  # the selected cell
    estopped: bool = False  # the latch as the orchestrator reports it (shared by every browser)
    orchestrator_up: bool | None = None
    next_poll: float = 0.0  # monotonic time of the next REST poll (0: now)
    next_slow: float = 0.0  # … of the next slow poll (workers, the latch)
    activity: list[str] = field(default_factory=list)  # who did what, newest first
    on_activity: Callable[[list[str]], None] | None = None  # the panel that shows it

    def enqueue(self, kind: str, arg: Any = None, client_id: int | None = None) -> None:
        """Queue an action for the consumer thread (what every GUI callback does)."""
        self.actions.put((kind, arg, client_id))

    def on(self, kind: str, handler: Handler) -> None:
        """Register the consumer-thread handler of action ``kind`` (one per kind)."""
        assert kind not in self.handlers, f"action {kind!r} handled twice"
        self.handlers[kind] = handler

    def notify(
        self,
        title: str,
        body: str,
        client_id: int | None = None,
        color: str = "red",
        seconds: float = 6.0,
    ) -> None:
        """Show a notification to one browser (the one that acted) or to all (None)."""
        clients = self.server.get_clients()
        targets = (
            [clients[client_id]]
            if client_id in clients
            else ([] if client_id is not None else list(clients.values()))
        )
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=seconds, color=color)  # type: ignore[call-overload]

    def audit(
        self,
        action: str,
        client_id: int | None,
        detail: str,
        res: ApiResult | None = None,
        job_id: str | None = None,
    ) -> None:
        """Who did what: one structured log line (fields via ``extra``; the service's JSON log
        formatter writes them out) and an entry of the activity list every browser sees."""
        log.info(
            "operator %s %s by client %s",
            action,
            detail,
            client_id,
            extra={
                "event": "operator_action",
                "action": action,
                "client_id": client_id,
                "detail": detail,
                "ok": None if res is None else res.ok,
                "status": None if res is None else res.status,
                "error": "" if res is None else res.error,
                "job_id": job_id,
            },
        )
        mark = "" if res is None else (" (ok)" if res.ok else f" (failed: {res.error})")
        self.activity.insert(
            0, f"{time.strftime('%H:%M:%S')} client {client_id}: {action} {detail}{mark}"
        )
        del self.activity[8:]
        if self.on_activity is not None:
            self.on_activity(self.activity)


def set_text(handle: Any, content: str) -> None:
    """Set a markdown's content; unchanged content is not re-sent (websocket noise)."""
    if handle.content != content:
        handle.content = content


def set_value(handle: Any, value: Any) -> None:
    """Set a GUI value (viser's setter is not in its stubs); an unchanged value is not sent."""
    if handle.value != value:
        handle.value = value


def client_of(ev: Any) -> int | None:
    """The client id of a GUI event; None for a value the server set (no client)."""
    return ev.client_id if ev.client is not None else None


def operator(client_id: int | None) -> str:
    """The ``X-Operator`` / e-stop ``source`` name of a browser."""
    return f"dashboard-client-{client_id}" if client_id is not None else "dashboard"


def short(s: str, n: int = 60) -> str:
    """One table cell: no pipes or newlines, at most ``n`` characters."""
    s = s.replace("|", "/").replace("\n", " ")
    return s if len(s) <= n else s[: n - 1] + "…"

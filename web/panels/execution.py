"""The execution panel: *Execution* (state, progress, Cancel) and the *Live MPC* charts.

Telemetry comes from every cell's control worker (``pushpick/*/control/telemetry``) or, without
the bus, from the shown job's server-sent events. It is filed per (cell, job)
(``web.charts.TelemetryStore``); the charts and the slider overlays in 3D show only the
selected cell's shown job, so a push in another cell never mixes into them.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import viser

from server import protocol as P
from server.bus import Inbox, Item
from web.charts import CHARTS, TelemetryBuffer, TelemetryStore
from web.client import JobView, parse_plan
from web.panels.plan import push_of
from web.scene import SceneView
from web.state import Shared, set_text, set_value

log = logging.getLogger("pushpick.web")

_COLORS = ("#1f77b4", "#2ca02c", "#d62728")


def telemetry_cell(keyexpr: str) -> str:
    """The cell of a ``pushpick/<cell>/control/telemetry`` key."""
    parts = keyexpr.split("/")
    return parts[1] if len(parts) > 1 else ""


class ExecutionPanel:
    """State, progress and Cancel of the shown job; its live MPC charts and 3D overlays."""

    def __init__(self, sh: Shared, view: SceneView) -> None:
        self.sh = sh
        self.view = view
        self.inbox = Inbox(maxsize=10000)  # raw telemetry; the consumer thread decodes it
        self.store = TelemetryStore()
        self._drawn: tuple[str, str | None, int] | None = None  # (cell, job, last seq) charted
        gui = sh.server.gui
        self.folder = gui.add_folder("Execution")
        with self.folder:
            self.md = gui.add_markdown("No job is running.")
            self.progress = gui.add_progress_bar(0.0, animated=False, color="blue")
            self.cancel_btn = gui.add_button("Cancel job", color="gray", disabled=True)
            self.cancel_btn.on_click(lambda ev: sh.enqueue("cancel", sh.shown_job, ev.client_id))
        # The live MPC charts get their own panel on the left so they stay in view during a push.
        self.chart_panel = gui.add_panel()
        self.chart_panel.dock_left()
        self.chart_panel.set_width(380)
        self.charts: dict[str, Any] = {}
        empty = TelemetryBuffer()
        with self.chart_panel.add_tab("Live MPC", icon=viser.Icon.CHART_LINE):
            for name, spec in CHARTS.items():
                series = [viser.uplot.Series(label="t (s)")]
                for i, lab in enumerate(spec.labels):
                    s = viser.uplot.Series(label=lab, stroke=_COLORS[i % 3], width=1.5)
                    if lab.endswith("ref"):
                        s["dash"] = (6.0, 4.0)
                    series.append(s)
                self.charts[name] = gui.add_uplot(
                    data=empty.chart(name),
                    series=tuple(series),
                    title=spec.title,
                    aspect=2.6,
                    scales={
                        "x": viser.uplot.Scale(time=False, auto=True),
                        "y": viser.uplot.Scale(auto=True),
                    },
                )

    # -- telemetry in ------------------------------------------------------------------------------
    def subscribe(self, bus: Any) -> None:
        """Every cell's telemetry into the inbox (the callback only enqueues)."""
        bus.subscribe(P.key("*", "control", P.CONTROL_TELEMETRY), self.inbox, "telemetry")

    def shown(self) -> TelemetryBuffer | None:
        """The telemetry of the shown job in the selected cell."""
        job = self.sh.focus
        return self.store.get(self.sh.cell, job.id if job is not None else None)

    def drain(self) -> None:
        """File the queued telemetry; redraw charts and overlays if the shown job's changed."""
        for item in self.inbox.drain():
            try:
                msg = P.decode(P.TelemetryMsg, item.payload)
            except (ValueError, P.SchemaMismatch):
                continue
            self.store.add(telemetry_cell(item.key), msg)
        buf = self.shown()
        job = self.sh.focus
        last = buf.last if buf is not None else None
        drawn = (self.sh.cell, job.id if job else None, last.seq if last is not None else -1)
        if drawn == self._drawn:
            return
        self._drawn = drawn
        data = buf if buf is not None else TelemetryBuffer()
        with self.sh.server.atomic():
            for name, chart in self.charts.items():
                chart.data = data.chart(name)
            if last is not None:
                push = push_of(parse_plan(job.plan)) if job is not None else None
                obj = self.view.object(push.object_id) if push is not None else None
                self.view.show_live(last, obj.size_m if obj else None)
                set_value(self.progress, 100.0 * last.progress)

    # -- rendering ---------------------------------------------------------------------------------
    def render(self, job: JobView | None) -> None:
        if job is None:
            set_text(self.md, "No job is running.")
            self.enable_cancel(False)
            return
        self.enable_cancel(not job.terminal)
        buf = self.shown()
        tel = buf.last if buf is not None else None
        prog = tel.progress if tel is not None and job.state == "executing" else job.progress
        if job.state == "succeeded":
            prog = 1.0
        set_value(self.progress, float(100.0 * (prog or 0.0)))
        live = (
            f"\n\nmode **{tel.mode}**, solve {tel.solve_ms:.1f} ms, t = {tel.t_s:.2f} s"
            if tel is not None
            else ""
        )
        reason = f" — {job.reason}" if job.reason else ""
        set_text(self.md, f"Job `{job.id}` **{job.state}**{reason}{live}")

    def enable_cancel(self, on: bool) -> None:
        if self.cancel_btn.disabled == on:
            self.cancel_btn.disabled = not on

    # -- telemetry over REST when the dashboard is not on the bus ----------------------------------
    def sse_loop(self, stop: threading.Event) -> None:
        """Feed the inbox from the shown job's event stream while it executes."""
        done: set[str] = set()
        while not stop.is_set():
            job = self.sh.focus
            if (
                job is None
                or job.id != self.sh.shown_job
                or job.state != "executing"
                or job.id in done
            ):
                stop.wait(0.1)
                continue
            key = P.key(job.cell or self.sh.cell, "control", P.CONTROL_TELEMETRY)
            try:
                for event, data in self.sh.api.stream_events(job.id):
                    if stop.is_set() or self.sh.shown_job != job.id:
                        break
                    if event == "telemetry":
                        self.inbox.put(Item("telemetry", key, data.encode(), None))
                else:
                    done.add(job.id)  # the server ended the stream: the job ended
            except Exception as exc:  # the orchestrator went away: try again shortly
                log.debug("event stream of %s broke: %s", job.id, exc)
                stop.wait(0.5)

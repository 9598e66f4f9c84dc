"""The operator console: a viser dashboard over the orchestrator's REST API and the Zenoh bus.

MoveIt's Plan → inspect → Execute/Stop flow is the model: nothing moves until a valid plan is
on screen and an operator approved it. The dashboard is a client like any script: actions go
through the public REST API (``web.client``), live telemetry comes from the bus (or, without
one, from the running job's server-sent events).

Threading (viser's callbacks run on a 32-thread pool): callbacks only *enqueue*. One consumer
thread (``_loop``) performs the actions, polls the REST API and redraws; the E-STOP has its own
thread so a slow poll can never delay it. Zenoh callbacks only enqueue raw payloads.
Every call of the REST API returns a result instead of raising, so a failed action becomes a
notification to the operator who acted.

Entry points: ``run_dashboard(cfg)`` (blocks; what ``pushpick up`` spawns) and
``Dashboard(cfg).start()`` (returns at once; tests read ``.port``).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import queue
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import viser

from server import protocol as P
from web.charts import CHARTS, TelemetryBuffer
from web.client import ApiClient, ApiResult, JobView, parse_plan
from web.scene import SceneStyle, SceneView, camera_for, depth_to_points, fov_from_K, table_extent

log = logging.getLogger("pushpick.web")


@dataclass(frozen=True)
class DashboardConfig:
    """Where the dashboard listens and what it talks to (defaults: the embedded single machine)."""

    orchestrator_url: str = "http://127.0.0.1:8000"
    api_key: str = ""
    host: str = "127.0.0.1"  # viser would bind 0.0.0.0 by default: never on an operator box
    port: int = 8080  # 0 picks a free port (tests); read the bound one from Dashboard.port
    zenoh_connect: tuple[str, ...] = ()  # bus endpoints to join, e.g. ("tcp/127.0.0.1:7447",)
    cells: tuple[str, ...] = ("cell0",)
    poll_s: float = 0.4  # REST poll period (jobs, scene)
    slow_poll_s: float = 2.0  # worker presence and the e-stop latch change rarely
    chart_hz: float = 10.0  # live chart refresh rate
    http_timeout_s: float = 3.0
    max_jobs_listed: int = 12
    title: str = "pushpick operator console"
    style: SceneStyle = field(default_factory=SceneStyle)

    @classmethod
    def from_any(cls, cfg: Any) -> DashboardConfig:
        """Accept a DashboardConfig, a mapping or any object with (some of) these attributes,
        so the launcher can pass its own config object (aliases for the usual names)."""
        if isinstance(cfg, cls):
            return cfg
        if cfg is None:
            return cls()
        if hasattr(cfg, "dashboard") and hasattr(cfg, "orchestrator"):
            return cls._from_service_config(cfg)
        aliases = {
            "orchestrator_url": ("orchestrator_url", "api_url", "url", "base_url"),
            "api_key": ("api_key", "key"),
            "host": ("host", "dashboard_host", "bind"),
            "port": ("port", "dashboard_port"),
            "zenoh_connect": ("zenoh_connect", "zenoh_endpoints", "connect", "endpoints"),
            "cells": ("cells",),
        }
        get = (
            (lambda k: cfg.get(k))
            if isinstance(cfg, Mapping)
            else (lambda k: getattr(cfg, k, None))
        )
        values: dict[str, Any] = {}
        for f in fields(cls):
            for name in aliases.get(f.name, (f.name,)):
                v = get(name)
                if v is not None:
                    values[f.name] = v
                    break
        if isinstance(values.get("cells"), int):  # a cell count: the launcher's cell0, cell1, …
            values["cells"] = tuple(f"cell{i}" for i in range(values["cells"]))
        for k in ("zenoh_connect", "cells"):
            if isinstance(values.get(k), str):
                values[k] = (values[k],)
            elif k in values:
                values[k] = tuple(values[k])
        return replace(cls(), **values)

    @classmethod
    def _from_service_config(cls, cfg: Any) -> DashboardConfig:
        """From the service's ``server.config.Config`` (read by duck typing: web/ imports
        only the protocol). An empty API key means the orchestrator generated one and stored
        it in its data folder."""
        key = str(getattr(cfg.orchestrator, "api_key", "") or "")
        data_path = getattr(cfg, "data_path", None)
        if not key and data_path is not None:
            try:
                key = (Path(data_path) / "api_key").read_text().strip()
            except OSError:
                key = ""
        eps = cfg.bus_endpoints() if callable(getattr(cfg, "bus_endpoints", None)) else ()
        cells = tuple(getattr(cfg, "cell_names", ()) or ("cell0",))
        url = str(getattr(cfg, "api_url", "") or cls.orchestrator_url)
        return cls(
            orchestrator_url=url,
            api_key=key,
            host=str(cfg.dashboard.host),
            port=int(cfg.dashboard.port),
            zenoh_connect=tuple(eps),
            cells=cells,
        )


@dataclass(frozen=True)
class PlanCheck:
    """Whether a waiting plan may be approved, the reason if not, and the figures to show."""

    ok: bool
    reason: str
    figures: tuple[tuple[str, str], ...]


def check_plan(plan: Any) -> PlanCheck:
    """Checks a plan must pass before Approve is enabled (a flagged plan says why)."""
    figs: list[tuple[str, str]] = []
    if plan is None:
        return PlanCheck(False, "no plan attached to the job", ())
    if isinstance(plan, P.PickPlanMsg):
        g = plan.grasp
        figs.append(("target", plan.target_id))
        figs.append(
            (
                "grasp candidates feasible",
                f"{sum(c.feasible for c in g.candidates)} / {len(g.candidates)}",
            )
        )
        if g.chosen is not None and 0 <= g.chosen < len(g.candidates):
            c = g.candidates[g.chosen]
            figs.append(
                (
                    "chosen grasp",
                    f"az {math.degrees(c.azimuth_rad):.0f}°, clearance {c.clearance_m * 1e3:.1f} mm",
                )
            )
        if plan.push is not None:
            sub = check_plan(plan.push)
            return PlanCheck(
                sub.ok and plan.success,
                sub.reason if not sub.ok else plan.reason,
                tuple(figs) + sub.figures,
            )
        if not plan.success:
            return PlanCheck(False, plan.reason or "planner reported failure", tuple(figs))
        if g.chosen is None:
            return PlanCheck(False, g.reason or "no feasible grasp and no push", tuple(figs))
        return PlanCheck(True, "", tuple(figs))
    if isinstance(plan, P.PushPlanMsg):
        figs.append(("push", f"{plan.object_id}"))
        if plan.band is not None:
            figs.append(
                ("predicted success", f"{plan.band.success_fraction:.0%} of {plan.band.runs} runs")
            )
            if plan.band.collides_with:
                figs.append(("may collide with", ", ".join(plan.band.collides_with)))
        figs.append(("push length", f"{plan.push_length_m * 100:.1f} cm"))
        figs.append(("expected duration", f"{plan.expected_duration_s:.1f} s"))
        if plan.flagged:
            return PlanCheck(
                False, f"flagged: {plan.flag_reason or 'no reason given'}", tuple(figs)
            )
        if not plan.success:
            return PlanCheck(False, plan.reason or "planner reported failure", tuple(figs))
        return PlanCheck(True, "", tuple(figs))
    if isinstance(plan, P.GraspPlanMsg):
        figs.append(
            (
                "grasp candidates feasible",
                f"{sum(c.feasible for c in plan.candidates)} / {len(plan.candidates)}",
            )
        )
        if not plan.success or plan.chosen is None:
            return PlanCheck(False, plan.reason or "no feasible grasp", tuple(figs))
        if plan.width_m is not None:
            figs.append(("grasp width", f"{plan.width_m * 100:.1f} cm"))
        return PlanCheck(True, "", tuple(figs))
    success = bool(getattr(plan, "success", False))
    inner = getattr(plan, "plan", None)
    if isinstance(inner, dict):
        figs.append(("steps", str(len(inner.get("steps", [])))))
    return PlanCheck(
        success,
        "" if success else str(getattr(plan, "reason", "planner reported failure")),
        tuple(figs),
    )


def workers_from(body: Any) -> list[tuple[str, str, str]]:
    """(cell, role, id) of every live worker in a ``GET /workers`` body (list, map or keys)."""
    out: list[tuple[str, str, str]] = []

    def walk(v: Any) -> None:
        if isinstance(v, str):
            t = P.parse_alive_key(v)
            if t:
                out.append(t)
        elif isinstance(v, dict):
            if "cell" in v and "role" in v:
                alive = v.get("alive", True)
                if alive:
                    out.append(
                        (str(v["cell"]), str(v["role"]), str(v.get("id", v.get("ident", ""))))
                    )
            else:
                for x in v.values():
                    walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(body)
    return sorted(set(out))


class Dashboard:
    """One viser server with the console's GUI, shared by every connected browser."""

    def __init__(self, cfg: DashboardConfig | None = None, api: ApiClient | None = None) -> None:
        self.cfg = cfg or DashboardConfig()
        self.api = api or ApiClient(
            self.cfg.orchestrator_url, self.cfg.api_key, self.cfg.http_timeout_s
        )
        self._actions: queue.Queue[tuple[str, Any, int | None]] = queue.Queue()
        self._estops: queue.Queue[tuple[str, int | None]] = queue.Queue()
        self._telemetry: queue.Queue[bytes] = queue.Queue(maxsize=10000)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._zenoh: Any = None
        self.server: viser.ViserServer | None = None
        self.buffer = TelemetryBuffer()
        self.jobs: list[JobView] = []
        self.focus: JobView | None = None
        self.activity: list[str] = []  # who did what, newest first (shown to every operator)
        self._states: dict[str, str] = {}
        self._plan_key: Any = None
        self._orchestrator_up: bool | None = None
        self._asked_refresh: set[str] = set()
        self._framed = False
        self._next_slow = 0.0
        self._shown_job: str | None = None  # the job whose plan / execution the panels show
        self._estopped = False
        self._meso_step = 0
        self._meso_playing = False
        self._meso_plan: dict[str, Any] | None = None

    # -- lifecycle ---------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        assert self.server is not None, "start() first"
        return self.server.get_port()

    def start(self) -> Dashboard:
        with contextlib.redirect_stdout(io.StringIO()):
            # viser 1.1.1 prints a banner to stdout even with verbose=False; stdout belongs to
            # `pushpick up --json` (one JSON object) and logs are JSON lines, so swallow it.
            self.server = viser.ViserServer(
                host=self.cfg.host, port=self.cfg.port, label=self.cfg.title, verbose=False
            )
        if self.cfg.port and self.server.get_port() != self.cfg.port:
            # viser silently moves to the next free port; an operator URL must not change.
            got = self.server.get_port()
            self.server.stop()
            raise RuntimeError(
                f"dashboard port {self.cfg.port} is busy (viser would have used {got})"
            )
        self._build_gui(self.server)
        self._open_bus()
        loops = [(self._loop, "dashboard-loop"), (self._estop_loop, "dashboard-estop")]
        if self._zenoh is None:  # no bus: the job's server-sent events carry the telemetry
            loops.append((self._sse_loop, "dashboard-sse"))
        for target, name in loops:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info(
            "dashboard on http://%s:%d (orchestrator %s)",
            self.cfg.host,
            self.port,
            self.cfg.orchestrator_url,
            extra={"event": "dashboard_started", "url": f"http://{self.cfg.host}:{self.port}"},
        )
        return self

    def stop(self) -> None:
        self._stop.set()
        self._estops.put(("quit", None))
        for t in self._threads:
            t.join(timeout=5.0)
        if self._zenoh is not None:
            try:
                self._zenoh.close()
            except Exception:  # closing a session that lost its peers must not block shutdown
                log.exception("zenoh close")
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
        self.api.close()

    def _open_bus(self) -> None:
        if not self.cfg.zenoh_connect:
            return
        import zenoh  # imported here: no session, no runtime at import time

        c = zenoh.Config()
        c.insert_json5("mode", json.dumps("peer"))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([]))
        c.insert_json5("connect/endpoints", json.dumps(list(self.cfg.zenoh_connect)))
        try:
            self._zenoh = zenoh.open(c)
        except Exception as exc:  # the console still works over REST without the bus
            log.warning(
                "bus unavailable, live charts off: %s", exc, extra={"event": "bus_unavailable"}
            )
            return
        self._zenoh.declare_subscriber(
            P.key("*", "control", "telemetry"), self._on_telemetry_sample
        )
        self._token = self._zenoh.liveliness().declare_token(
            P.alive_key("all", "dashboard", f"dashboard-{os.getpid()}")
        )  # serves every cell, like the orchestrator

    def _on_telemetry_sample(self, sample: Any) -> None:
        try:
            self._telemetry.put_nowait(sample.payload.to_bytes())  # enqueue only (Zenoh thread)
        except queue.Full:
            pass  # the consumer is behind; charts show the latest anyway

    # -- GUI -------------------------------------------------------------------------------------------
    def _build_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        gui.configure_theme(
            control_width="large", show_share_button=False, dark_mode=False, show_logo=False
        )
        gui.main_panel.dock_right()
        server.initial_camera.position = (0.55, -0.85, 0.75)
        server.initial_camera.look_at = (0.3, 0.0, 0.0)
        self.view = SceneView(server.scene, self.cfg.style, on_object_click=self._enqueue_select)

        self.estop_btn = gui.add_button(
            "E-STOP",
            color="red",
            icon=viser.Icon.HAND_STOP,
            hint="Stop all motion now (every cell)",
        )
        self.estop_btn.on_click(lambda ev: self._estops.put(("estop", ev.client_id)))
        self.release_btn = gui.add_button(
            "Release E-STOP", color="gray", hint="Release the e-stop latch (logged)"
        )
        self.release_btn.on_click(lambda ev: self._estops.put(("release", ev.client_id)))
        self.status_md = gui.add_markdown("**Orchestrator:** connecting…")

        with gui.add_folder("Pick a target"):
            self.cell_dd = gui.add_dropdown("Cell", options=tuple(self.cfg.cells) or ("cell0",))
            self.cell_dd.on_update(
                lambda ev: self._actions.put(("cell", ev.target.value, _cid(ev)))
            )
            self.target_dd = gui.add_dropdown(
                "Target fruit",
                options=("auto",),
                initial_value="auto",
                hint="or click a fruit in the 3D view",
            )
            self.target_dd.on_update(
                lambda ev: self._actions.put(("select", ev.target.value, _cid(ev)))
            )
            self.approval_dd = gui.add_dropdown(
                "Approval", options=("operator", "auto"), initial_value="operator"
            )
            self.submit_btn = gui.add_button("Submit pick job", color="blue", icon=viser.Icon.SEND)
            self.submit_btn.on_click(lambda ev: self._actions.put(("submit", None, ev.client_id)))
            self.refresh_btn = gui.add_button(
                "Refresh scene",
                icon=viser.Icon.REFRESH,
                hint="ask perception for a new estimate (idle cell only)",
            )
            self.refresh_btn.on_click(lambda ev: self._actions.put(("refresh", None, ev.client_id)))
            self.depth_cb = gui.add_checkbox(
                "Depth point cloud",
                initial_value=False,
                hint="one RGB-D frame from the cell over the bus, back-projected",
            )
            self.depth_cb.on_update(
                lambda ev: self._actions.put(("depth", ev.target.value, _cid(ev)))
            )

        self.plan_folder = gui.add_folder("Plan awaiting approval")
        with self.plan_folder:
            self.plan_md = gui.add_markdown("No plan is waiting.")
            self.approve_btn = gui.add_button(
                "Approve", color="green", icon=viser.Icon.CHECK, disabled=True
            )
            # The job id on screen when the button was pressed travels with the click, so a job
            # that became the focus in between is never approved by mistake.
            self.approve_btn.on_click(
                lambda ev: self._actions.put(("approve", self._shown_job, ev.client_id))
            )
            self.reject_btn = gui.add_button(
                "Reject", color="orange", icon=viser.Icon.X, disabled=True
            )
            self.reject_btn.on_click(
                lambda ev: self._actions.put(("reject", self._shown_job, ev.client_id))
            )

        self.live_folder = gui.add_folder("Execution")
        with self.live_folder:
            self.live_md = gui.add_markdown("No job is running.")
            self.progress = gui.add_progress_bar(0.0, animated=False, color="blue")
            self.cancel_btn = gui.add_button("Cancel job", color="gray", disabled=True)
            self.cancel_btn.on_click(
                lambda ev: self._actions.put(("cancel", self._shown_job, ev.client_id))
            )

        # The live MPC charts get their own panel on the left so they stay in view during a push.
        self.chart_panel = gui.add_panel()
        self.chart_panel.dock_left()
        self.chart_panel.set_width(380)
        self.charts: dict[str, Any] = {}
        colors = ("#1f77b4", "#2ca02c", "#d62728")
        with self.chart_panel.add_tab("Live MPC", icon=viser.Icon.CHART_LINE):
            for name, spec in CHARTS.items():
                series = [viser.uplot.Series(label="t (s)")]
                for i, lab in enumerate(spec.labels):
                    s = viser.uplot.Series(label=lab, stroke=colors[i % 3], width=1.5)
                    if lab.endswith("ref"):
                        s["dash"] = (6.0, 4.0)
                    series.append(s)
                self.charts[name] = gui.add_uplot(
                    data=self.buffer.chart(name),
                    series=tuple(series),
                    title=spec.title,
                    aspect=2.6,
                    scales={
                        "x": viser.uplot.Scale(time=False, auto=True),
                        "y": viser.uplot.Scale(auto=True),
                    },
                )

        with gui.add_folder("Jobs and workers"):
            self.workers_md = gui.add_markdown("Workers: unknown")
            self.jobs_md = gui.add_markdown("No jobs yet.")
            self.job_dd = gui.add_dropdown("Job", options=("-",))
            self.download_btn = gui.add_button("Download recording", icon=viser.Icon.DOWNLOAD)
            self.download_btn.on_click(
                lambda ev: self._actions.put(("download", self.job_dd.value, ev.client_id))
            )
            self.activity_md = gui.add_markdown("")

        self.meso_folder = gui.add_folder("Meso-scale assembly", visible=False)
        with self.meso_folder:
            self.meso_md = gui.add_markdown("")
            self.meso_slider = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0)
            self.meso_slider.on_update(
                lambda ev: self._actions.put(("meso_step", ev.target.value, _cid(ev)))
            )
            self.meso_play = gui.add_button("Play steps", icon=viser.Icon.PLAYER_PLAY)
            self.meso_play.on_click(lambda ev: self._actions.put(("meso_play", None, ev.client_id)))

    def _enqueue_select(self, ident: str, client_id: int) -> None:
        self._actions.put(("select", ident, client_id))

    # -- notifications and the audit trail -------------------------------------------------------------
    def notify(
        self,
        title: str,
        body: str,
        client_id: int | None = None,
        color: str = "red",
        seconds: float = 6.0,
    ) -> None:
        """Show a notification to one browser (the one that acted) or to all."""
        assert self.server is not None
        clients = self.server.get_clients()
        targets = (
            [clients[client_id]]
            if client_id in clients
            else ([] if client_id is not None else list(clients.values()))
        )
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=seconds, color=color)  # type: ignore[call-overload]

    def _audit(
        self,
        action: str,
        client_id: int | None,
        detail: str,
        res: ApiResult | None = None,
        job_id: str | None = None,
    ) -> None:
        """Who did what: one structured log line (fields via ``extra``; the service's JSON log
        formatter writes them out) and the activity list every browser sees."""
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
        _text(self.activity_md, "**Activity**\n\n" + "\n\n".join(f"- {a}" for a in self.activity))

    # -- the E-STOP path (own thread) ---------------------------------------------------------------------
    def _estop_loop(self) -> None:
        while True:
            kind, client_id = self._estops.get()
            if kind == "quit":
                return
            res = (
                self.api.estop(_who(client_id))
                if kind == "estop"
                else self.api.estop_release(_who(client_id))
            )
            self._audit("E-STOP" if kind == "estop" else "release E-STOP", client_id, "", res)
            if res.ok:
                self._estopped = kind == "estop"
                self._next_slow = 0.0
                self.notify(
                    "E-STOP" if kind == "estop" else "E-STOP released",
                    "motion stopped; running jobs end as estopped"
                    if kind == "estop"
                    else "the latch is released",
                    None,
                    color="red" if kind == "estop" else "green",
                )
                self._render_status()
            elif kind == "estop" and self._broadcast_estop(client_id, res.error):
                # The orchestrator did not confirm (down, or a cell did not answer): every cell
                # also obeys the broadcast e-stop key, so stop the motion over the bus directly.
                self._estopped = True
                self.notify(
                    "E-STOP sent on the bus",
                    f"the orchestrator did not confirm ({res.error}); "
                    "every cell latches on the broadcast",
                    None,
                )
                self._render_status()
            else:
                self.notify(
                    "E-STOP failed" if kind == "estop" else "Release failed", res.error, client_id
                )

    def _broadcast_estop(self, client_id: int | None, why: str) -> bool:
        if self._zenoh is None:
            return False
        who = _who(client_id)
        try:
            self._zenoh.put(
                P.ESTOP_ALL, P.encode(P.EstopRequest(source=who, reason=f"e-stop by {who} (bus)"))
            )
        except Exception as exc:  # the bus is gone too: the operator must be told
            log.error("broadcast e-stop failed: %s", exc)
            return False
        self._audit("E-STOP (bus broadcast)", client_id, f"orchestrator: {why}", None)
        return True

    # -- telemetry over REST when the dashboard is not on the bus -----------------------------------------
    def _sse_loop(self) -> None:
        done: set[str] = set()
        while not self._stop.is_set():
            job = self.focus
            if (
                job is None
                or job.id != self._shown_job
                or job.state != "executing"
                or job.id in done
            ):
                self._stop.wait(0.1)
                continue
            try:
                for event, data in self.api.stream_events(job.id):
                    if self._stop.is_set() or self._shown_job != job.id:
                        break
                    if event == "telemetry":
                        try:
                            self._telemetry.put_nowait(data.encode())  # decoded by the consumer
                        except queue.Full:
                            pass
                else:
                    done.add(job.id)  # the server ended the stream: the job ended
            except Exception as exc:  # the orchestrator went away: try again shortly
                log.debug("event stream of %s broke: %s", job.id, exc)
                self._stop.wait(0.5)

    # -- the consumer loop -------------------------------------------------------------------------------
    def _loop(self) -> None:
        next_poll = 0.0
        next_chart = 0.0
        next_meso = 0.0
        while not self._stop.is_set():
            try:
                kind, arg, client_id = self._actions.get(timeout=0.05)
                self._act(kind, arg, client_id)
            except queue.Empty:
                pass
            except Exception as exc:  # an action must never kill the console
                log.exception("action failed")
                self.notify("Dashboard error", f"{type(exc).__name__}: {exc}")
            now = time.monotonic()
            try:
                if now >= next_poll:
                    next_poll = now + self.cfg.poll_s
                    self._poll()
                if now >= next_chart:
                    next_chart = now + 1.0 / self.cfg.chart_hz
                    self._drain_telemetry()
                if self._meso_playing and now >= next_meso:
                    next_meso = now + 0.6
                    self._advance_meso()
            except Exception:
                log.exception("refresh failed")

    def _act(self, kind: str, arg: Any, client_id: int | None) -> None:
        if kind == "select":
            self._select(arg)
        elif kind == "cell":
            self.view.select(None)
            self._plan_key = None
            self._poll()
        elif kind == "submit":
            target = self.target_dd.value
            res = self.api.submit_pick(
                self.cell_dd.value, target, self.approval_dd.value, _who(client_id)
            )
            self._audit("submit pick", client_id, f"target {target} in {self.cell_dd.value}", res)
            if res.ok:
                self.notify(
                    "Job submitted",
                    f"pick {target}: job {res.data.id}",
                    client_id,
                    color="blue",
                    seconds=4,
                )
                self._poll()
            else:
                self.notify("Submit failed", res.error, client_id)
        elif kind in ("approve", "reject", "cancel"):
            job = self.focus if self.focus is not None and self.focus.id == arg else None
            if job is None:
                self.notify(
                    f"Cannot {kind}",
                    "the job on screen changed; look again" if arg else "no job selected",
                    client_id,
                )
                return
            if (
                kind == "approve"
                and job.waiting
                and not (chk := check_plan(parse_plan(job.plan))).ok
            ):
                # The button is disabled for such a plan, but a stale page can still send the click.
                self.notify(f"Cannot approve job {job.id}", chk.reason, client_id)
                self._audit(
                    "approve refused", client_id, f"job {job.id}: {chk.reason}", None, job_id=job.id
                )
                return
            res = self.api.transition(job.id, kind, _who(client_id))
            self._audit(kind, client_id, f"job {job.id}", res, job_id=job.id)
            if res.ok:
                self.notify(
                    f"{kind.capitalize()}d" if kind != "cancel" else "Cancelled",
                    f"job {job.id}",
                    client_id,
                    color="green" if kind == "approve" else "yellow",
                    seconds=4,
                )
            elif res.status == 409:
                self.notify(
                    f"Cannot {kind} job {job.id}",
                    f"it is no longer waiting ({res.error})",
                    client_id,
                )
            else:
                self.notify(f"{kind.capitalize()} failed", res.error, client_id)
            self._poll()
        elif kind == "refresh":
            res = self.api.scene(self.cell_dd.value, refresh=True)
            if not res.ok:
                self.notify("Scene not refreshed", res.error, client_id)
            elif res.data is not None:
                self._apply_scene(res.data)
        elif kind == "depth":
            self._depth(bool(arg), client_id)
        elif kind == "download":
            self._download(arg, client_id)
        elif kind == "meso_step":
            self._meso_step = int(arg)
            self._render_meso()
        elif kind == "meso_play":
            self._meso_playing = not self._meso_playing
            if self._meso_playing and self._meso_step >= self.meso_slider.max:
                self._meso_step = 0

    def _select(self, ident: str) -> None:
        if ident != "auto" and ident not in self.view.fruit_ids():
            self.notify("Not a fruit", f"{ident} cannot be picked", None)
            return
        self.view.select(None if ident == "auto" else ident)
        if self.target_dd.value != ident:
            _set(self.target_dd, ident)  # fires on_update again (client None): a no-op select

    def _depth(self, on: bool, client_id: int | None) -> None:
        """Show (or hide) the depth point cloud of one frame of the chosen cell."""
        if not on:
            self.view.show_points(None)
            return
        if self._zenoh is None:
            self.notify("No depth frame", "the dashboard is not on the bus", client_id)
            return
        cell = self.cell_dd.value
        try:
            replies = list(self._zenoh.get(P.key(cell, "cell", P.CELL_FRAME), timeout=5.0))
            ok = next((r.ok for r in replies if r.ok is not None), None)
            if ok is None or ok.attachment is None:
                raise ValueError("no frame reply from the cell")
            header = P.decode(P.FrameHeader, ok.attachment.to_bytes())
            payload = ok.payload.to_bytes()
            arrays = {a.encoding: a for a in header.arrays}
            if "depth_m_f32" not in arrays:
                raise ValueError(f"the frame has no depth (encodings {sorted(arrays)})")
            depth = _array(payload, arrays["depth_m_f32"])
            rgb = _array(payload, arrays["rgb8"]) if "rgb8" in arrays else None
            K = np.asarray(header.K, float)
            pts, cols = depth_to_points(depth, K, header.X_WC, stride=4, rgb=rgb)
        except Exception as exc:  # a malformed or missing frame is shown, never raised
            self.notify("No depth frame", f"{type(exc).__name__}: {exc}", client_id)
            _set(self.depth_cb, False)
            return
        self.view.set_intrinsics(*fov_from_K(K, depth.shape[1], depth.shape[0]))
        self.view.show_points(pts, cols)

    def _download(self, job_id: str, client_id: int | None) -> None:
        if not job_id or job_id == "-":
            self.notify("No recording", "choose a job first", client_id)
            return
        res = self.api.recording(job_id)
        if not res.ok or not res.data:
            self.notify("Recording not available", res.error or "empty file", client_id)
            return
        raw = res.data
        assert self.server is not None
        c = self.server.get_clients().get(client_id) if client_id is not None else None
        if c is not None:
            c.send_file_download(f"{job_id}.mcap", raw)

    # -- polling and rendering -------------------------------------------------------------------------------
    def _poll(self) -> None:
        health = self.api.healthz()
        up = health.ok
        if up != self._orchestrator_up:
            if up is False and self._orchestrator_up is not None:
                self.notify("Orchestrator unreachable", health.error)
            self._orchestrator_up = up
        if not up:
            self._render_status(health.error)
            self._set_enabled(approve=False, reject=False, cancel=False)
            return
        if time.monotonic() >= self._next_slow:
            self._next_slow = time.monotonic() + self.cfg.slow_poll_s
            es = self.api.estop_status()
            if es.ok and es.data is not None:
                self._estopped = bool(es.data)  # shared: every operator sees another's e-stop
            w = self.api.workers()
            workers = workers_from(w.data) if w.ok else []
            cells = sorted(
                set(self.cfg.cells) | {c for c, _, _ in workers if c not in ("all", "*")}
            )
            if tuple(cells) != tuple(self.cell_dd.options):
                self.cell_dd.options = tuple(cells)
            _text(self.workers_md, _workers_md(workers, w.error if not w.ok else ""))
        cell = self.cell_dd.value
        sc = self.api.scene(cell)
        if sc.ok and sc.data is None and cell not in self._asked_refresh:
            # No estimate yet (404): ask perception once per cell instead of waiting for a job.
            self._asked_refresh.add(cell)
            sc = self.api.scene(cell, refresh=True)
        if sc.ok and sc.data is not None:
            self._apply_scene(sc.data)
        jr = self.api.jobs()
        if jr.ok:
            self.jobs = sorted(jr.data, key=lambda j: (_stamp(j.created), j.id), reverse=True)
        self.focus = self._focus_job(cell)
        if self.focus is not None and not self.focus.terminal and self.focus.plan is None:
            one = self.api.job(self.focus.id)  # the list may carry summaries only
            if one.ok:
                self.focus = one.data
        self._render_status()
        self._render_jobs()
        self._render_focus()
        if jr.ok:
            self._job_ends()  # after the table: a "Job … succeeded" notification never shows a stale row

    def _apply_scene(self, est: P.SceneEstimateMsg) -> None:
        if not self.view.show_scene(est):
            return
        if not self._framed and est.objects:
            # Frame the first table we see, for browsers already open and for new ones.
            self._framed = True
            pos, look = camera_for(
                *table_extent(est.objects, 0.08, 0.3)
            )  # the objects, not the whole table
            assert self.server is not None
            self.server.initial_camera.position = pos
            self.server.initial_camera.look_at = look
            for c in self.server.get_clients().values():
                c.camera.position = pos
                c.camera.look_at = look
        opts = ("auto", *self.view.fruit_ids())
        if tuple(self.target_dd.options) != opts:
            keep = self.target_dd.value
            self.target_dd.options = opts
            if keep in opts:
                _set(self.target_dd, keep)
        if self.view.selected and self.view.selected not in opts:
            self.view.select(None)

    def _focus_job(self, cell: str) -> JobView | None:
        mine = [j for j in self.jobs if not j.cell or j.cell == cell]
        running = [j for j in mine if not j.terminal]
        if running:
            return running[0]
        return mine[0] if mine else None

    def _job_ends(self) -> None:
        for j in self.jobs:
            before = self._states.get(j.id)
            if before is not None and before != j.state and j.terminal:
                color = (
                    "green"
                    if j.state == "succeeded"
                    else ("yellow" if j.state in ("cancelled", "rejected") else "red")
                )
                self.notify(
                    f"Job {j.id} {j.state}", j.reason or j.state, None, color=color, seconds=10
                )
            self._states[j.id] = j.state

    def _set_enabled(self, *, approve: bool, reject: bool, cancel: bool) -> None:
        for btn, on in (
            (self.approve_btn, approve),
            (self.reject_btn, reject),
            (self.cancel_btn, cancel),
        ):
            if btn.disabled == on:
                btn.disabled = not on

    def _render_status(self, error: str = "") -> None:
        up = self._orchestrator_up
        s = "**up**" if up else f"**UNREACHABLE** — {error}" if up is False else "connecting…"
        estop = "\n\n**E-STOP ACTIVE** — release it to run jobs." if self._estopped else ""
        _text(self.status_md, f"**Orchestrator** `{self.cfg.orchestrator_url}`: {s}{estop}")

    def _render_jobs(self) -> None:
        if not self.jobs:
            _text(self.jobs_md, "No jobs yet.")
        else:
            rows = [
                "| job | kind | target | state | reason | recording |",
                "|---|---|---|---|---|---|",
            ]
            for j in self.jobs[: self.cfg.max_jobs_listed]:
                # The REST link needs the X-API-Key header (scripts, curl); browsers use the
                # Download recording button, which fetches it through the dashboard.
                rec = f"[mcap]({self.api.recording_url(j.id)})" if j.terminal else ""
                rows.append(
                    f"| `{j.id}` | {j.kind} | {j.target} | **{j.state}** | {_short(j.reason)} | {rec} |"
                )
            _text(self.jobs_md, "\n".join(rows))
        opts = tuple(j.id for j in self.jobs[: self.cfg.max_jobs_listed]) or ("-",)
        if tuple(self.job_dd.options) != opts:
            keep = self.job_dd.value
            self.job_dd.options = opts
            if keep in opts:
                _set(self.job_dd, keep)

    def _render_focus(self) -> None:
        job = self.focus
        self._shown_job = job.id if job is not None else None
        if job is None:
            _text(self.plan_md, "No plan is waiting.")
            _text(self.live_md, "No job is running.")
            self._set_enabled(approve=False, reject=False, cancel=False)
            return
        plan = parse_plan(job.plan)
        key = (job.id, job.state, json.dumps(job.plan, sort_keys=True) if job.plan else None)
        if key != self._plan_key:
            if self._plan_key is None or self._plan_key[0] != job.id:
                self.view.clear_live()  # a new job: the last one's slider boxes go
            self._plan_key = key
            if job.waiting or job.state == "executing":
                self.view.show_plan(plan)
            elif job.terminal:
                self.view.clear_plan()
            self._meso(job, plan)
        if job.waiting:
            chk = check_plan(plan)
            figs = "\n".join(f"- **{k}**: {v}" for k, v in chk.figures)
            verdict = "passed its checks" if chk.ok else f"**cannot be approved**: {chk.reason}"
            _text(
                self.plan_md,
                f"Job `{job.id}` ({job.kind} {job.target}) waits for approval — {verdict}\n\n{figs}",
            )
            self._set_enabled(approve=chk.ok, reject=True, cancel=True)
        else:
            _text(
                self.plan_md,
                "No plan is waiting." if job.terminal else f"Job `{job.id}`: {job.state}",
            )
            self._set_enabled(approve=False, reject=False, cancel=not job.terminal)
        tel = self.buffer.last if self.buffer.job_id == job.id else None
        prog = tel.progress if tel is not None and job.state == "executing" else job.progress
        if job.state == "succeeded":
            prog = 1.0
        _set(self.progress, float(100.0 * (prog or 0.0)))
        _text(
            self.live_md,
            (
                f"Job `{job.id}` **{job.state}**"
                + (f" — {job.reason}" if job.reason else "")
                + (
                    f"\n\nmode **{tel.mode}**, solve {tel.solve_ms:.1f} ms, t = {tel.t_s:.2f} s"
                    if tel
                    else ""
                )
            ),
        )

    def _drain_telemetry(self) -> None:
        changed = False
        while True:
            try:
                raw = self._telemetry.get_nowait()
            except queue.Empty:
                break
            try:
                msg = P.decode(P.TelemetryMsg, raw)
            except (ValueError, P.SchemaMismatch):
                continue
            changed |= self.buffer.append(msg)
        if not changed:
            return
        assert self.server is not None
        with self.server.atomic():
            for name, chart in self.charts.items():
                chart.data = self.buffer.chart(name)
            last = self.buffer.last
            if last is not None:
                obj = None
                plan = parse_plan(self.focus.plan) if self.focus else None
                push = (
                    plan.push
                    if isinstance(plan, P.PickPlanMsg)
                    else plan
                    if isinstance(plan, P.PushPlanMsg)
                    else None
                )
                if push is not None:
                    obj = self.view.object(push.object_id)
                self.view.show_live(last, obj.size_m if obj else None)
                _set(self.progress, 100.0 * last.progress)

    # -- meso-scale playback ---------------------------------------------------------------------------------
    def _meso(self, job: JobView, plan: Any) -> None:
        d = None
        if job.kind == "assemble":
            inner = getattr(plan, "plan", None)
            d = inner if isinstance(inner, dict) else job.plan
        if d is None:
            self.meso_folder.visible = False
            return
        self._meso_plan = d
        self.meso_folder.visible = True
        self._meso_step = 0
        self._render_meso()

    def _render_meso(self) -> None:
        if self._meso_plan is None:
            return
        n = self.view.show_meso(self._meso_plan, self._meso_step)
        if self.meso_slider.max != max(n, 1):
            self.meso_slider.max = max(n, 1)
        steps = self._meso_plan.get("steps") or []
        k = self._meso_step
        what = (
            "start"
            if k == 0 or k > len(steps)
            else f"push {k}: {steps[k - 1].get('primitive', '')} ({steps[k - 1].get('phase', '')})"
        )
        _text(
            self.meso_md,
            f"{n} pushes, drawn ×{self.view.style.meso_scale:g} beside the table; showing {what}",
        )

    def _advance_meso(self) -> None:
        if self._meso_step >= self.meso_slider.max:
            self._meso_playing = False
            return
        self._meso_step += 1
        _set(self.meso_slider, self._meso_step)  # fires meso_step -> render


_DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float32": np.float32, "float64": np.float64}


def _array(payload: bytes, a: P.ArrayHeader) -> np.ndarray:
    n = int(np.prod(a.shape)) * np.dtype(_DTYPES[a.dtype]).itemsize
    return np.frombuffer(
        payload[a.offset : a.offset + n], dtype=np.dtype(_DTYPES[a.dtype]).newbyteorder("<")
    ).reshape(a.shape)


def _stamp(s: str) -> float:
    # Creation times are Unix seconds (as text in JobView); newest first needs numbers.
    try:
        return float(s)
    except ValueError:
        return 0.0


def _text(handle: Any, content: str) -> None:
    # Only send a change: unchanged markdown re-sent every poll would be websocket noise.
    if handle.content != content:
        handle.content = content


def _set(handle: Any, value: Any) -> None:
    # viser's handles have a ``value`` setter its type stubs do not show; unchanged values
    # are not re-sent.
    if handle.value != value:
        handle.value = value


def _cid(ev: Any) -> int | None:
    # A GUI value set by the server fires on_update with no client.
    return ev.client_id if ev.client is not None else None


def _who(client_id: int | None) -> str:
    return f"dashboard-client-{client_id}" if client_id is not None else "dashboard"


def _short(s: str, n: int = 60) -> str:
    s = s.replace("|", "/").replace("\n", " ")
    return s if len(s) <= n else s[: n - 1] + "…"


def _workers_md(workers: list[tuple[str, str, str]], error: str) -> str:
    if error:
        return f"Workers: unknown ({error})"
    if not workers:
        return "Workers: **none alive**"
    by_cell: dict[str, list[str]] = {}
    for c, r, i in workers:
        by_cell.setdefault(c, []).append(f"{r}" + (f" `{i}`" if i else ""))
    return "**Workers (liveliness)**\n\n" + "\n\n".join(
        f"- {c}: {', '.join(v)}" for c, v in sorted(by_cell.items())
    )


def run_dashboard(cfg: Any = None) -> None:
    """Serve the dashboard until SIGINT/SIGTERM (the entry ``pushpick up`` spawns)."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        dash = Dashboard(DashboardConfig.from_any(cfg)).start()
    except (RuntimeError, OSError) as exc:  # a busy port: one line, not a traceback
        log.error("dashboard not started: %s", exc)
        raise SystemExit(2) from None
    done = threading.Event()

    def _quit(signum: int, frame: Any) -> None:
        done.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _quit)
        signal.signal(signal.SIGINT, _quit)
    try:
        while not done.wait(0.5):
            pass
    finally:
        dash.stop()

"""The operator console: a viser dashboard over the orchestrator's REST API and the Zenoh bus.

MoveIt's Plan → inspect → Execute/Stop flow is the model: nothing moves until a valid plan is
on screen and an operator approved it. The dashboard is a client like any script: actions go
through the public REST API (``web.client``), live telemetry comes from the bus (or, without
one, from the running job's server-sent events), and the E-STOP goes straight onto the bus's
broadcast e-stop key as well as to the API.

This module only composes: the panels live in ``web.panels`` (one concern each), the state
they share in ``web.state``. Threading (viser's callbacks run on a 32-thread pool): callbacks
only *enqueue*. One consumer thread (``_loop``) performs the actions, polls the REST API and
redraws; the E-STOP has its own thread so a slow poll can never delay it; Zenoh callbacks only
enqueue raw payloads. Every call of the REST API returns a result instead of raising, so a
failed action becomes a notification to the operator who acted.

Entry points: ``run_dashboard(cfg)`` (blocks; what ``pushpick up`` spawns) and
``Dashboard(cfg).start()`` (returns at once; tests read ``.port``).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import queue
import signal
import threading
import time
from typing import Any

import viser

from server import protocol as P
from server.bus import Bus
from web.client import ApiClient, parse_plan
from web.config import DashboardConfig
from web.panels.estop import EstopPanel
from web.panels.execution import ExecutionPanel
from web.panels.jobs import JobsPanel, workers_from
from web.panels.meso import PLAY_PERIOD_S, MesoPanel
from web.panels.plan import PlanPanel, check_plan
from web.panels.scene import ScenePanel
from web.state import Shared

__all__ = ["Dashboard", "DashboardConfig", "check_plan", "run_dashboard", "workers_from"]

log = logging.getLogger("pushpick.web")


def _stamp(s: str) -> float:
    # Creation times are Unix seconds (as text in JobView); newest first needs numbers.
    try:
        return float(s)
    except ValueError:
        return 0.0


class Dashboard:
    """One viser server with the console's panels, shared by every connected browser."""

    def __init__(self, cfg: DashboardConfig | None = None, api: ApiClient | None = None) -> None:
        self.cfg = cfg or DashboardConfig()
        self.api = api or ApiClient(
            self.cfg.orchestrator_url, self.cfg.api_key, self.cfg.http_timeout_s
        )
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.server: viser.ViserServer | None = None
        self.sh: Shared | None = None

    # -- lifecycle ---------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        assert self.server is not None, "start() first"
        return self.server.get_port()

    @property
    def activity(self) -> list[str]:
        """Who did what, newest first (the *Activity* list every browser sees)."""
        return self.sh.activity if self.sh is not None else []

    @property
    def on_bus(self) -> bool:
        return self.sh is not None and self.sh.bus is not None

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
        self.sh = Shared(self.cfg, self.api, self.server)
        self._build(self.server, self.sh)
        self._open_bus(self.sh)
        self.estop.start()
        loops = [self._loop]
        if self.sh.bus is None:  # no bus: the job's server-sent events carry the telemetry
            loops.append(lambda: self.execution.sse_loop(self._stop))
        for k, target in enumerate(loops):
            t = threading.Thread(target=target, name=f"dashboard-{k}", daemon=True)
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
        if self.sh is not None:
            self.estop.stop()
        for t in self._threads:
            t.join(timeout=5.0)
        if self.sh is not None and self.sh.bus is not None:
            self.sh.bus.close()
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
        self.api.close()

    def _build(self, server: viser.ViserServer, sh: Shared) -> None:
        """The panels, in the order an operator reads them (right panel top to bottom)."""
        gui = server.gui
        gui.configure_theme(
            control_width="large", show_share_button=False, dark_mode=False, show_logo=False
        )
        gui.main_panel.dock_right()
        server.initial_camera.position = (0.55, -0.85, 0.75)
        server.initial_camera.look_at = (0.3, 0.0, 0.0)
        self.estop = EstopPanel(sh)
        self.scene = ScenePanel(sh)
        self.plan = PlanPanel(sh, self.scene.view)
        self.execution = ExecutionPanel(sh, self.scene.view)
        self.jobs = JobsPanel(sh)
        self.meso = MesoPanel(sh, self.scene.view)
        sh.on("cell", self._on_cell)

    def _open_bus(self, sh: Shared) -> None:
        bus_cfg = self.cfg.bus_config()
        if bus_cfg is None:
            return
        try:
            sh.bus = Bus.open(bus_cfg)
        except Exception as exc:  # the console still works over REST without the bus
            log.warning(
                "bus unavailable, live charts off: %s", exc, extra={"event": "bus_unavailable"}
            )
            return
        self.estop.attach_bus(sh.bus)
        self.execution.subscribe(sh.bus)
        self.scene.subscribe_truth(sh.bus)
        # Serves every cell, like the orchestrator.
        sh.bus.declare_alive(P.alive_key("all", "dashboard", f"dashboard-{os.getpid()}"))

    # -- the consumer loop -------------------------------------------------------------------------
    def _loop(self) -> None:
        sh = self.sh
        assert sh is not None
        next_chart = 0.0
        next_meso = 0.0
        while not self._stop.is_set():
            try:
                kind, arg, client_id = sh.actions.get(timeout=0.05)
                sh.handlers[kind](arg, client_id)
            except queue.Empty:
                pass
            except Exception as exc:  # an action must never kill the console
                log.exception("action failed")
                sh.notify("Dashboard error", f"{type(exc).__name__}: {exc}")
            now = time.monotonic()
            try:
                if now >= sh.next_poll:
                    sh.next_poll = now + self.cfg.poll_s
                    self._poll()
                if now >= next_chart:
                    next_chart = now + 1.0 / self.cfg.chart_hz
                    self.execution.drain()
                    self.scene.drain_truth()
                if self.meso.playing and now >= next_meso:
                    next_meso = now + PLAY_PERIOD_S
                    self.meso.tick()
            except Exception:
                log.exception("refresh failed")

    def _on_cell(self, cell: Any, _client: int | None) -> None:
        assert self.sh is not None
        self.sh.cell = str(cell)
        self.scene.view.select(None)
        self.plan.reset()
        self.sh.next_poll = 0.0

    def _poll(self) -> None:
        sh = self.sh
        assert sh is not None
        health = self.api.healthz()
        up = health.ok
        if up != sh.orchestrator_up:
            if up is False and sh.orchestrator_up is not None:
                sh.notify("Orchestrator unreachable", health.error)
            sh.orchestrator_up = up
        if not up:
            self.estop.render_status(health.error)
            self.plan.set_enabled(False, False)
            self.execution.enable_cancel(False)
            return
        if time.monotonic() >= sh.next_slow:
            sh.next_slow = time.monotonic() + self.cfg.slow_poll_s
            es = self.api.estop_status()
            if es.ok and es.data is not None:
                sh.estopped = bool(es.data)  # shared: every operator sees another's e-stop
            w = self.api.workers()
            workers = workers_from(w.data) if w.ok else []
            live = {c for c, _, _ in workers if c not in ("all", "*")}
            self.scene.set_cells(sorted(set(self.cfg.cells) | live))
            self.jobs.render_workers(workers, w.error if not w.ok else "")
        self.scene.poll()
        jr = self.api.jobs()
        if jr.ok:
            sh.jobs = sorted(jr.data, key=lambda j: (_stamp(j.created), j.id), reverse=True)
        mine = [j for j in sh.jobs if not j.cell or j.cell == sh.cell]
        focus = next((j for j in mine if not j.terminal), mine[0] if mine else None)
        if focus is not None and not focus.terminal and focus.plan is None:
            one = self.api.job(focus.id)  # the list may carry summaries only
            if one.ok:
                focus = one.data
        sh.focus = focus
        sh.shown_job = focus.id if focus is not None else None
        self.estop.render_status()
        self.jobs.render()
        if self.plan.render(focus):
            self.scene.view.clear_live()  # a new job: the last one's slider boxes go
        self.execution.render(focus)
        self.meso.render(focus, parse_plan(focus.plan) if focus is not None else None)
        if jr.ok:
            # After the table, so a "Job … succeeded" notification never shows a stale row.
            for job in self.jobs.ended():
                self.scene.job_ended(job)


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

"""``pushpick up``: the embedded single-machine service, every part a spawned process.

Starts, in this order, a Zenoh router (a Python session in router mode; every process connects to
it, so any one of them can die and come back without the others losing their links), one sim cell
per configured cell, a control and a perception worker per cell, the orchestrator (uvicorn serving
``server.app``) and the dashboard (unless ``[dashboard] enabled = false``). Children are started
with the ``spawn`` method (a forked child of a process holding a Zenoh session hangs or drops
everything) and each sets up logging (``[logging] format``) with its role and cell.

A child that dies is started again after a short back-off (a SIGKILLed orchestrator comes back
and recovers its store; a killed worker comes back and serves the next job). SIGINT/SIGTERM stop
everything: the orchestrator first (its running jobs stop their motion), then the dashboard, the
workers, the cells and the router; whatever has not exited after a grace period is killed.

The launcher writes ``<data_dir>/up.json`` (URLs, API key file, the pid of every child, updated
on restarts) so scripts and tests can find the processes.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing.process import BaseProcess
from typing import Any

from server.config import Config

log = logging.getLogger("pushpick.launcher")

_RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 5.0)
_STOP_GRACE_S = 8.0
# Stop order: lower first. The orchestrator goes first so that its jobs stop their motion
# while the workers and cells are still there to obey.
_STOP_RANK = {
    "orchestrator": 0,
    "dashboard": 1,
    "control": 2,
    "perception": 2,
    "cell": 3,
    "router": 4,
}


# -- child entry points (top-level functions: spawn pickles them by name) ----------------------


def _child(
    role: str,
    cell: str | None,
    level: str,
    fmt: str,
    target: Callable[[Any], None],
    arg: Any,
) -> None:
    from server.logs import setup_logging

    # Own process group: a Ctrl-C in the terminal reaches the launcher only, which then stops
    # the children in order. If the launcher itself dies (SIGKILL), stop with it.
    os.setpgrp()
    parent = os.getppid()

    def orphan_watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os.kill(os.getpid(), signal.SIGTERM)
                return

    threading.Thread(target=orphan_watch, name="orphan-watch", daemon=True).start()
    setup_logging(role, cell=cell, level=level, fmt=fmt)
    target(arg)


def run_orchestrator(cfg: Config) -> None:
    """Serve the REST API (uvicorn) until SIGINT/SIGTERM; the process of role ``orchestrator``."""
    import uvicorn

    from server.app import create_app

    app = create_app(cfg)
    # log_config=None: uvicorn's records go through our JSON handler instead of its own.
    uvicorn.run(
        app,
        host=cfg.orchestrator.host,
        port=cfg.orchestrator.port,
        log_config=None,
        access_log=False,
    )


# -- the supervisor ------------------------------------------------------------------------------


@dataclass
class Child:
    name: str  # unique, e.g. "control@cell0"
    role: str
    cell: str | None
    target: Callable[[Any], None]
    arg: Any
    proc: BaseProcess | None = None
    restarts: int = 0
    next_start: float = 0.0
    started_at: float = 0.0
    history: list[int] = field(default_factory=list)  # pids, oldest first


class Launcher:
    def __init__(self, cfg: Config, api_key: str, restart: bool = True) -> None:
        self.cfg = cfg
        self.api_key = api_key
        self.restart = restart
        self.ctx = mp.get_context("spawn")
        self.children: list[Child] = []
        self._stopping = threading.Event()
        self.state_file = cfg.data_path / "up.json"
        self._creds: dict[str, Any] | None = None

    # -- plan ------------------------------------------------------------------------------

    def plan(self) -> list[Child]:
        from server.bus_backend import bus_config
        from server.cli.processes import (
            CellProcessConfig,
            ControlWorkerConfig,
            PerceptionWorkerConfig,
            RouterConfig,
            run_cell,
            run_control_worker,
            run_perception_worker,
            run_router,
        )

        cfg = self.cfg
        base = bus_config(cfg)
        creds = self.bus_credentials()
        router_file = None
        if creds:
            from server.bus_security import write_router_config

            router_file = str(write_router_config(cfg.data_path, creds))
        link = creds.get("router")

        def bus_for(role: str) -> Any:
            """The role's own credentials (the router's access control is per role)."""
            c = creds.get(role)
            return base if c is None else replace(base, user=c.user, password=c.password)

        out: list[Child] = []
        if cfg.bus.router:
            out.append(
                Child(
                    "router",
                    "router",
                    None,
                    run_router,
                    RouterConfig(
                        listen=(cfg.bus.router,),
                        connect=tuple(cfg.bus.connect),
                        config_file=router_file or cfg.bus.config_file or None,
                        user=link.user if link else "",
                        password=link.password if link else "",
                        tls_root_ca=cfg.bus.tls_root_ca,
                        tls_cert=cfg.bus.tls_cert,
                        tls_key=cfg.bus.tls_key,
                    ),
                )
            )
        for i, cell in enumerate(cfg.cell_names):
            out.append(
                Child(
                    f"cell@{cell}",
                    "cell",
                    cell,
                    run_cell,
                    CellProcessConfig(
                        cell=cell,
                        bus=bus_for("cell"),
                        driver=cfg.cells.driver,
                        clock=cfg.cells.clock,  # type: ignore[arg-type]
                        seed=cfg.cells.seed + i,
                        # the push plant is the simulator's; another driver has its own physics
                        options=(("physics", cfg.cells.physics),)
                        if cfg.cells.driver == "sim"
                        else (),
                    ),
                )  # type: ignore[arg-type]
            )
            out.append(
                Child(
                    f"control@{cell}",
                    "control",
                    cell,
                    run_control_worker,
                    ControlWorkerConfig(
                        cell=cell,
                        bus=bus_for("control"),
                        mc_runs=None if cfg.control.mc_runs < 0 else cfg.control.mc_runs,
                    ),
                )
            )
            out.append(
                Child(
                    f"perception@{cell}",
                    "perception",
                    cell,
                    run_perception_worker,
                    PerceptionWorkerConfig(cell=cell, bus=bus_for("perception")),
                )
            )
        orch = creds.get("orchestrator")
        orch_cfg = (
            cfg
            if orch is None
            else replace(cfg, bus=replace(cfg.bus, user=orch.user, password=orch.password))
        )
        out.append(Child("orchestrator", "orchestrator", None, run_orchestrator, orch_cfg))
        if cfg.dashboard.enabled:
            from web.dashboard import run_dashboard

            out.append(
                Child("dashboard", "dashboard", None, run_dashboard, self.dashboard_config())
            )
        return out

    def dashboard_config(self) -> dict[str, Any]:
        """What ``web.dashboard.run_dashboard`` needs, as a plain mapping (its ``from_any``)."""
        from server.bus_backend import bus_config

        dash = self.bus_credentials().get("dashboard")
        out: dict[str, Any] = {
            "orchestrator_url": self.cfg.api_url,
            "api_key": self.api_key,
            "host": self.cfg.dashboard.host,
            "port": self.cfg.dashboard.port,
            "zenoh_connect": list(self.cfg.bus_endpoints()),
            "cells": self.cfg.cell_names,
            "shadows": self.cfg.dashboard.shadows,
        }
        if dash is not None:  # the dashboard role's credentials (its own access rules)
            out["bus"] = replace(bus_config(self.cfg), user=dash.user, password=dash.password)
        return out

    def bus_credentials(self) -> dict[str, Any]:
        """``{role: Credentials}`` when the bus is authenticated (``bus.auth`` and a router of
        our own to enforce it), generated on first start; else empty (an open bus)."""
        if not (self.cfg.bus.auth and self.cfg.bus.router):
            return {}
        if self._creds is None:
            from server.bus_security import ensure_credentials

            self._creds = ensure_credentials(self.cfg.data_path)
        return self._creds

    # -- run -------------------------------------------------------------------------------

    def start(self) -> None:
        self.children = self.plan()
        for ch in self.children:
            self._spawn(ch)
            if ch.role == "router":
                # Everyone connects to the router: wait until it listens, or they start with
                # retries and the first query of the orchestrator may time out.
                _wait_tcp(self.cfg.bus.router, timeout_s=20.0)
        self._write_state()

    def wait_ready(self, timeout_s: float = 600.0) -> bool:
        """Until /healthz answers and every cell's cell, control and perception are alive.

        Generous: a sim cell builds its scene and its renderer before it serves, which takes
        minutes on a loaded 2-core machine; the URLs are printed only once everything is up."""
        import httpx

        deadline = time.monotonic() + timeout_s
        want = {(c, r) for c in self.cfg.cell_names for r in ("cell", "control", "perception")}
        while time.monotonic() < deadline and not self._stopping.is_set():
            self.supervise_once()
            try:
                h = httpx.get(f"{self.cfg.api_url}/healthz", timeout=2.0)
                if h.status_code == 200:
                    ws = httpx.get(
                        f"{self.cfg.api_url}/workers",
                        headers={"X-API-Key": self.api_key},
                        timeout=5.0,
                    )
                    have = (
                        {(w["cell"], w["role"]) for w in ws.json()}
                        if ws.status_code == 200
                        else set()
                    )
                    if want <= have:
                        return True
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        return False

    def supervise_once(self) -> None:
        """Restart children that died (when allowed)."""
        now = time.monotonic()
        changed = False
        for ch in self.children:
            if ch.proc is None or ch.proc.is_alive() or self._stopping.is_set():
                continue
            code = ch.proc.exitcode
            if not self.restart:
                continue
            if ch.next_start == 0.0:
                delay = _RESTART_BACKOFF_S[min(ch.restarts, len(_RESTART_BACKOFF_S) - 1)]
                if now - ch.started_at > 30.0:
                    ch.restarts = 0  # it ran fine for a while: start the back-off over
                    delay = _RESTART_BACKOFF_S[0]
                ch.next_start = now + delay
                log.warning(
                    "%s (pid %s) exited with %s; restarting in %.1f s",
                    ch.name,
                    ch.proc.pid,
                    code,
                    delay,
                )
            elif now >= ch.next_start:
                ch.restarts += 1
                ch.next_start = 0.0
                self._spawn(ch)
                changed = True
        if changed:
            self._write_state()

    def run_forever(self) -> None:
        while not self._stopping.wait(0.2):
            self.supervise_once()

    def request_stop(self, *_: Any) -> None:
        self._stopping.set()

    def stop(self) -> None:
        """Stop every child, in rank order; SIGTERM, then SIGKILL after a grace period."""
        self._stopping.set()
        for rank in sorted(set(_STOP_RANK.values())):
            group = [
                c for c in self.children if _STOP_RANK.get(c.role, 9) == rank and c.proc is not None
            ]
            for c in group:
                if c.proc is not None and c.proc.is_alive() and c.proc.pid is not None:
                    try:
                        os.kill(c.proc.pid, signal.SIGTERM)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + _STOP_GRACE_S
            for c in group:
                assert c.proc is not None
                c.proc.join(max(0.0, deadline - time.monotonic()))
                if c.proc.is_alive():
                    log.warning("%s did not stop within %.0f s; killing it", c.name, _STOP_GRACE_S)
                    c.proc.kill()
                    c.proc.join(2.0)
        self._write_state(stopped=True)

    # -- internals ---------------------------------------------------------------------------

    def _spawn(self, ch: Child) -> None:
        p = self.ctx.Process(
            target=_child,
            args=(
                ch.role,
                ch.cell,
                self.cfg.logging.level,
                self.cfg.logging.format,
                ch.target,
                ch.arg,
            ),
            name=f"pushpick-{ch.name}",
            daemon=False,
        )
        p.start()
        ch.proc = p
        ch.started_at = time.monotonic()
        if p.pid is not None:
            ch.history.append(p.pid)

    def _write_state(self, stopped: bool = False) -> None:
        state = {
            "api_url": self.cfg.api_url,
            "dashboard_url": f"http://{self.cfg.dashboard.host}:{self.cfg.dashboard.port}"
            if any(c.role == "dashboard" for c in self.children)
            else None,
            "bus": list(self.cfg.bus_endpoints()),
            "api_key_file": str(self.cfg.data_path / "api_key"),
            "bus_credentials_file": str(self.cfg.data_path / "bus_credentials.json")
            if self._creds
            else None,
            "cells": self.cfg.cell_names,
            "launcher_pid": os.getpid(),
            "stopped": stopped,
            "children": {
                c.name: {
                    "role": c.role,
                    "cell": c.cell,
                    "pid": c.proc.pid if c.proc else None,
                    "restarts": c.restarts,
                    "pids": c.history,
                }
                for c in self.children
            },
        }
        self.state_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(state, indent=2) + "\n")
        tmp.replace(self.state_file)


def _wait_tcp(endpoint: str, timeout_s: float) -> None:
    """Wait until ``tcp/HOST:PORT`` accepts connections."""
    proto, _, hostport = endpoint.partition("/")
    host, _, port = hostport.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return
    host = host.strip("[]") or "127.0.0.1"
    if host in ("0.0.0.0", "::"):
        host = "127.0.0.1"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)


def up(
    cfg: Config,
    api_key: str,
    restart: bool = True,
    on_ready: Callable[[Launcher], None] | None = None,
) -> int:
    """Run the service until SIGINT/SIGTERM; returns the exit code."""
    launcher = Launcher(cfg, api_key, restart=restart)
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    try:
        launcher.start()
        if launcher.wait_ready() and on_ready is not None:
            on_ready(launcher)
        elif not launcher._stopping.is_set():
            log.error("the service did not become ready; see the children's logs above")
        launcher.run_forever()
    finally:
        launcher.stop()
    return 0

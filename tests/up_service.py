"""A real ``pushpick up`` in a subprocess on free loopback ports, for end-to-end tests."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from server.protocol import TERMINAL_STATES


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class UpService:
    """``pushpick up --cells N --json`` with its own data folder; ``ready`` is its JSON line."""

    def __init__(self, tmp: Path, cells: int, env: dict[str, str] | None = None) -> None:
        self.tmp = tmp
        self.port, self.router, self.dash = free_port(), free_port(), free_port()
        self.log = open(tmp / "up.log", "wb")  # noqa: SIM115 - closed in stop()
        clean = {k: v for k, v in os.environ.items() if not k.startswith("PUSHPICK_")}
        self.proc = subprocess.Popen(
            [
                str(Path(sys.executable).parent / "pushpick"),
                "up",
                "--cells",
                str(cells),
                "--json",
                "--port",
                str(self.port),
                "--router",
                f"tcp/127.0.0.1:{self.router}",
                "--dashboard-port",
                str(self.dash),
                "--data-dir",
                str(tmp / "data"),
            ],
            cwd=tmp,
            stdout=subprocess.PIPE,
            stderr=self.log,
            env={**clean, **(env or {})},
        )
        self.ready: dict[str, Any] = {}

    def wait_ready(self, timeout_s: float = 240.0) -> None:
        """Block until the launcher prints its one JSON object (nothing else goes to stdout)."""
        box: list[bytes] = []
        t = threading.Thread(target=lambda: box.append(self.proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
        t.start()
        t.join(timeout_s)
        if not box or not box[0].strip():
            self.stop()
            raise AssertionError(
                "pushpick up did not become ready:\n" + (self.tmp / "up.log").read_text()[-5000:]
            )
        self.ready = json.loads(box[0])

    @property
    def state(self) -> dict:
        return json.loads((self.tmp / "data" / "up.json").read_text())

    def client(self, key: str | None = None) -> httpx.Client:
        k = self.ready["api_key"] if key is None else key
        return httpx.Client(
            base_url=self.ready["api_url"], headers={"X-API-Key": k} if k else {}, timeout=30.0
        )

    def watch_bus(self) -> Any:
        """A Zenoh session on this service's authenticated bus, as the dashboard role."""
        from server.service_bench import watch_bus

        return watch_bus(self.tmp / "data", f"tcp/127.0.0.1:{self.router}")

    def wait_streaming(
        self,
        http: httpx.Client,
        job_id: str,
        count: Any,
        n: int,
        timeout_s: float = 180.0,
    ) -> None:
        """Block until ``count()`` (the job's telemetry messages seen) reaches ``n``; fail at once
        when the job ends first, and on timeout with the job and the service log's tail."""
        deadline = time.monotonic() + timeout_s
        while count() < n:
            job = http.get(f"/jobs/{job_id}").json()
            tail = (self.tmp / "up.log").read_text(errors="replace")[-4000:]
            assert job["state"] not in TERMINAL_STATES, (
                f"the push ended before {n} telemetry messages ({count()} seen): {job}\n{tail}"
            )
            assert time.monotonic() < deadline, (
                f"{count()} telemetry messages of the push within {timeout_s} s: {job}\n{tail}"
            )
            time.sleep(0.05)

    def kill_orchestrator(self) -> int:
        """SIGKILL the orchestrator child; returns its pid (the launcher restarts it)."""
        pid = int(self.state["children"]["orchestrator"]["pid"])
        os.kill(pid, signal.SIGKILL)
        return pid

    def wait_orchestrator_back(self, killed_pid: int, timeout_s: float = 120.0) -> None:
        """Block until a new orchestrator (not ``killed_pid``) answers ``/healthz``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.state["children"]["orchestrator"]["pid"] != killed_pid:
                try:
                    r = httpx.get(f"{self.ready['api_url']}/healthz", timeout=2)
                    if r.status_code == 200:
                        return
                except httpx.HTTPError:
                    pass  # not listening yet
            assert time.monotonic() < deadline, "the orchestrator did not come back"
            time.sleep(0.2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()

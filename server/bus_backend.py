"""The orchestrator's ``Backend`` over Zenoh: the bus engineer's ``ZenohPipelineIO`` per cell,
the e-stop, presence from liveliness, health polling (which also measures bus latency).

Opened in the orchestrator process (the app's lifespan), never at import time.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from server.bus import Bus, BusConfig, Inbox
from server.bus_io import ZenohPipelineIO, estop, release_estop
from server.config import Config
from server.protocol import (
    ALIVE_ALL,
    CELL_CMD,
    CELL_FRAME,
    HEALTH,
    PERCEPTION_ESTIMATE,
    EstimateRequest,
    FrameHeader,
    HealthMsg,
    SceneEstimateMsg,
    alive_key,
    decode,
    key,
    process_ident,
)

log = logging.getLogger("pushpick.bus_backend")

LatencySink = Callable[[str, str, str, float], None]  # cell, role, op, seconds
_HEALTH_EVERY_S = 2.0


def bus_config(cfg: Config) -> BusConfig:
    """How every process of the service joins the bus, from ``pushpick.toml``: endpoints and,
    for headless processes, the credentials and TLS files of ``[bus]``."""
    return BusConfig(
        mode=cfg.bus.mode,  # type: ignore[arg-type]
        listen=tuple(cfg.bus.listen),
        connect=cfg.bus_endpoints(),
        config_file=cfg.bus.config_file or None,
        user=cfg.bus.user,
        password=bus_password(cfg),
        tls_root_ca=cfg.bus.tls_root_ca,
        tls_cert=cfg.bus.tls_cert,
        tls_key=cfg.bus.tls_key,
    )


def bus_password(cfg: Config) -> str:
    """``bus.password``, else the first line of ``bus.password_file`` (else "")."""
    if cfg.bus.password or not cfg.bus.password_file:
        return cfg.bus.password
    from pathlib import Path

    return Path(cfg.bus.password_file).expanduser().read_text().strip()


class ZenohBackend:
    def __init__(self, bus: Bus, query_timeout_s: float = 10.0) -> None:
        self.bus = bus
        self.query_timeout_s = query_timeout_s
        self.latency_sink: LatencySink | None = None
        self._token = bus.declare_alive(
            alive_key("all", "orchestrator", process_ident("orchestrator"))
        )
        self.presence = bus.presence(ALIVE_ALL)
        self._ios: dict[str, ZenohPipelineIO] = {}
        # The subject each cell logged for the last release (the orchestrator's job events).
        self.released_by: dict[str, str] = {}
        self._lock = threading.Lock()
        self._health: dict[tuple[str, str, str], dict[str, Any]] = {}
        self._closing = threading.Event()
        self._poller = threading.Thread(target=self._poll_health, name="health-poll", daemon=True)
        self._poller.start()

    @classmethod
    def from_config(cls, cfg: Config) -> ZenohBackend:
        return cls(Bus.open(bus_config(cfg)), cfg.orchestrator.query_timeout_s)

    # -- Backend -----------------------------------------------------------------------------

    def io(self, cell: str) -> ZenohPipelineIO:
        with self._lock:
            io = self._ios.get(cell)
            if io is not None:
                return io
            io = ZenohPipelineIO(self.bus, cell)
            # Its liveliness subscriber starts empty and replays the live tokens asynchronously:
            # wait until it knows what ours knows, or its first step would see no workers.
            for _, role, _ in self.presence.alive(cell=cell):
                io.presence.wait_for(cell, role, present=True, timeout_s=2.0)
            self._ios[cell] = io
            return io

    def estop(self, cell: str | None, reason: str) -> dict[str, bool]:
        t0 = time.monotonic()
        replies = estop(self.bus, cell, reason, source="orchestrator", timeout_s=2.0)
        self._observe(cell or "all", "cell", "estop", time.monotonic() - t0)
        return self._confirmations(cell, {r.cell: r.latched for r in replies})

    def release(self, cell: str | None, source: str) -> dict[str, bool]:
        replies = release_estop(self.bus, cell, source=source, timeout_s=2.0)
        with self._lock:
            self.released_by = {r.cell: r.released_by for r in replies if not r.latched}
        return self._confirmations(cell, {r.cell: not r.latched for r in replies})

    def latches(self, cells: list[str] | None) -> dict[str, bool]:
        """Each cell's latch as the cell itself reports it (its health status ``estopped``)."""
        out: dict[str, bool] = {}
        for c in cells or ["*"]:
            for h in self._health_replies(key(c, "cell", HEALTH)):
                out[h.cell] = h.status == "estopped"
        return out

    def _health_replies(self, selector: str) -> Iterator[HealthMsg]:
        """The health replies to one query as they arrive (an error reply, or one that does not
        decode, is skipped)."""
        for r in self.bus.session.get(selector, timeout=1.0):
            if r.ok is None:
                continue
            try:
                h = decode(HealthMsg, r.ok.payload.to_bytes())
            except ValueError:
                continue
            yield h

    def workers(self) -> list[dict[str, Any]]:
        with self._lock:
            health = dict(self._health)
        return [
            {"cell": c, "role": r, "id": i, "health": health.get((c, r, i))}
            for c, r, i in self.presence.alive()
        ]

    def lost(self) -> list[tuple[str, str, str]]:
        return self.presence.lost()

    def estimate(self, cell: str) -> SceneEstimateMsg:
        t0 = time.monotonic()
        scene = self.bus.request(
            key(cell, "perception", PERCEPTION_ESTIMATE),
            EstimateRequest(),
            SceneEstimateMsg,
            timeout_s=self.query_timeout_s,
        )
        self._observe(cell, "perception", "estimate", time.monotonic() - t0)
        return scene

    def camera_rgb(self, cell: str) -> Any | None:
        import numpy as np

        t0 = time.monotonic()
        payload, att = self.bus.request_raw(key(cell, "cell", CELL_FRAME), None, timeout_s=5.0)
        self._observe(cell, "cell", "frame", time.monotonic() - t0)
        if att is None:
            return None
        header = decode(FrameHeader, att)
        for a in header.arrays:
            if a.encoding == "rgb8" and a.dtype == "uint8":
                n = int(np.prod(a.shape))
                return np.frombuffer(payload, dtype=np.uint8, count=n, offset=a.offset).reshape(
                    a.shape
                )
        return None

    def watch_commands(
        self, cell: str, sink: Callable[[dict[str, Any]], None]
    ) -> Callable[[], None]:
        inbox = Inbox()
        sub = self.bus.subscribe(key(cell, "cell", CELL_CMD), inbox, "cmd")
        done = threading.Event()

        def pump() -> None:
            while not done.is_set():
                item = inbox.get(timeout=0.1)
                if item is None:
                    continue
                try:
                    sink(json.loads(item.payload))
                except Exception:  # noqa: BLE001 - a bad command payload is the cell's business
                    continue

        t = threading.Thread(target=pump, name=f"cmd-record-{cell}", daemon=True)
        t.start()

        def stop() -> None:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001
                pass
            done.set()
            t.join(1.0)
            for item in inbox.drain():  # what arrived before the undeclare
                try:
                    sink(json.loads(item.payload))
                except Exception:  # noqa: BLE001
                    continue

        return stop

    def close(self) -> None:
        self._closing.set()
        self._poller.join(3.0)
        with self._lock:
            ios = list(self._ios.values())
        for io in ios:
            io.close()
        self.bus.close()

    # -- internals ---------------------------------------------------------------------------

    def stop_reason(self, cell: str, job_id: str) -> str | None:
        """A worker loss ``ZenohPipelineIO`` noticed during the job.

        It is chained into the job's stop.
        """
        with self._lock:
            io = self._ios.get(cell)
        return None if io is None else io.stop_reason(job_id)

    def _confirmations(self, cell: str | None, got: dict[str, bool]) -> dict[str, bool]:
        """Every cell asked: True when it confirmed, False when it stayed silent."""
        expected = (
            {cell} if cell is not None else {c for c, r, _ in self.presence.alive() if r == "cell"}
        )
        return {c: got.get(c, False) for c in sorted(expected | set(got))}

    def _observe(self, cell: str, role: str, op: str, seconds: float) -> None:
        if self.latency_sink is not None:
            self.latency_sink(cell, role, op, seconds)

    def _poll_health(self) -> None:
        """Ask every process for its health every few seconds; the reply time is a bus latency."""
        while not self._closing.wait(_HEALTH_EVERY_S):
            t0 = time.monotonic()
            seen: dict[tuple[str, str, str], dict[str, Any]] = {}
            try:
                for h in self._health_replies(key("*", "*", HEALTH)):
                    self._observe(h.cell, h.role, "health", time.monotonic() - t0)
                    seen[(h.cell, h.role, h.ident)] = h.model_dump(mode="json", by_alias=True)
            except Exception as exc:  # noqa: BLE001 - the session is closing, or a transient error
                log.debug("health poll failed: %s", exc)
                continue
            with self._lock:
                self._health = seen

"""The dashboard's configuration: where it listens and what it talks to."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from server.bus import BusConfig
from web.scene import SceneStyle


@dataclass(frozen=True)
class DashboardConfig:
    """Where the dashboard listens and what it talks to (defaults: the embedded single machine)."""

    orchestrator_url: str = "http://127.0.0.1:8000"
    api_key: str = ""
    host: str = "127.0.0.1"  # viser would bind 0.0.0.0 by default: never on an operator box
    port: int = 8080  # 0 picks a free port (tests); read the bound one from Dashboard.port
    zenoh_connect: tuple[str, ...] = ()  # bus endpoints to join, e.g. ("tcp/127.0.0.1:7447",)
    # A complete bus configuration (the launcher's, with the dashboard role's credentials);
    # None: a loopback peer that connects to ``zenoh_connect``.
    bus: BusConfig | None = None
    cells: tuple[str, ...] = ("cell0",)
    poll_s: float = 0.4  # REST poll period (jobs, scene)
    slow_poll_s: float = 2.0  # worker presence and the e-stop latch change rarely
    chart_hz: float = 10.0  # live chart refresh rate
    http_timeout_s: float = 3.0
    max_jobs_listed: int = 12
    title: str = "pushpick operator console"
    style: SceneStyle = field(default_factory=SceneStyle)

    def bus_config(self) -> BusConfig | None:
        """How to join the bus; None when the dashboard runs without one (REST and SSE only)."""
        if self.bus is not None:
            return self.bus
        if not self.zenoh_connect:
            return None
        return BusConfig(mode="peer", connect=tuple(self.zenoh_connect))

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
            "bus": ("bus", "bus_config"),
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
        if "bus" in values and not isinstance(values["bus"], BusConfig):
            values.pop("bus")  # only a real BusConfig carries credentials; endpoints suffice
        if (shadows := get("shadows")) is not None:  # the service's [dashboard] shadows
            values["style"] = replace(values.get("style", SceneStyle()), shadows=bool(shadows))
        return replace(cls(), **values)

    @classmethod
    def _from_service_config(cls, cfg: Any) -> DashboardConfig:
        """From the service's ``server.config.Config`` (read by duck typing). An empty API key
        means the orchestrator generated one and stored it in its data folder."""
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
            style=SceneStyle(shadows=bool(getattr(cfg.dashboard, "shadows", False))),
        )

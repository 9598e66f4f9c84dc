"""Process entry functions: a sim/driver cell, the control and perception workers, a router.

These are what ``pushpick up`` (the launcher) starts with the ``spawn`` method and what
``pushpick cell|worker|router`` run in the foreground. Each takes one frozen, picklable config
dataclass (built from ``pushpick.toml`` / CLI flags), opens its own Zenoh session in the child
(never inherited: a forked session is dead), hands a ``server.bus.Bus`` to the worker or cell
code, and runs until SIGINT/SIGTERM or ``stop`` is set. They live in the CLI package because they
are the composition root: the only place allowed to import ``sim`` and ``server.bus`` together
with the workers.
"""

from __future__ import annotations

import logging
import signal
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

from server.bus import BusConfig, close_session
from sim.cell import CellRuntimeConfig

log = logging.getLogger("pushpick.processes")


@dataclass(frozen=True)
class CellProcessConfig:
    """One cell process: a driver behind the cell keys."""

    cell: str = "cell0"
    bus: BusConfig = field(default_factory=BusConfig)
    driver: str = "sim"  # a name in sim.cell.DRIVERS or "package.module:Class"
    clock: Literal["lockstep", "realtime"] = "lockstep"
    period_s: float | None = None  # None: the driver's own period (the sim world's)
    # the runtime's watchdog: realtime periods, lockstep wall time without a valid command
    watchdog_periods: int = CellRuntimeConfig.watchdog_periods
    lockstep_watchdog_s: float = CellRuntimeConfig.lockstep_watchdog_s
    seed: int = 0  # sim driver: scene and noise seed
    options: tuple[tuple[str, Any], ...] = ()  # driver-specific settings (name, value)


@dataclass(frozen=True)
class ControlWorkerConfig:
    cell: str = "cell0"
    bus: BusConfig = field(default_factory=BusConfig)
    state_timeout_periods: int = 10  # cell state older than this is a fault ("cell lost")
    cell_wait_s: float = 10.0  # how long to wait for the cell's info at start
    mc_runs: int | None = None  # outcome-band Monte-Carlo runs (None: the planner's default)
    lockstep_track_wait_s: float = 5.0  # lockstep: wall time to wait for the tick's track


@dataclass(frozen=True)
class PerceptionWorkerConfig:
    cell: str = "cell0"
    bus: BusConfig = field(default_factory=BusConfig)
    detector: str = "auto"  # which weight-free detector perception_worker.scene_estimate uses
    cell_wait_s: float = 10.0


@dataclass(frozen=True)
class RouterConfig:
    """A Zenoh router as a Python session in router mode (no PyPI package ships zenohd)."""

    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    # A JSON5 Zenoh config: `pushpick up` writes one with the usrpwd dictionary file and the
    # access control (server/bus_security.py); docker/zenoh/ ships the multi-host ones.
    config_file: str | None = None
    user: str = ""  # what this router presents to the routers it connects to
    password: str = field(default="", repr=False)
    tls_root_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""


def _stop_on_signals(stop: threading.Event) -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def run_cell(cfg: CellProcessConfig, stop: threading.Event | None = None) -> None:
    """Serve one cell until stopped."""
    from server.bus import Bus
    from sim.cell import CellRuntime, CellRuntimeConfig, make_driver

    stop = stop or threading.Event()
    _stop_on_signals(stop)
    driver = make_driver(
        cfg.driver, cell=cfg.cell, seed=cfg.seed, period_s=cfg.period_s, options=dict(cfg.options)
    )
    rt_cfg = CellRuntimeConfig(
        cell=cfg.cell,
        clock=cfg.clock,
        watchdog_periods=cfg.watchdog_periods,
        lockstep_watchdog_s=cfg.lockstep_watchdog_s,
    )
    bus = Bus.open(cfg.bus)
    try:
        CellRuntime(driver, rt_cfg, bus).run(stop)
    finally:
        bus.close()


def run_control_worker(cfg: ControlWorkerConfig, stop: threading.Event | None = None) -> None:
    """Serve plans and executions for one cell until stopped."""
    from control_worker.worker import ControlWorker, ControlWorkerSettings
    from server.bus import Bus

    stop = stop or threading.Event()
    _stop_on_signals(stop)
    bus = Bus.open(cfg.bus)
    try:
        settings = ControlWorkerSettings(
            cell=cfg.cell,
            state_timeout_periods=cfg.state_timeout_periods,
            cell_wait_s=cfg.cell_wait_s,
            mc_runs=cfg.mc_runs,
            lockstep_track_wait_s=cfg.lockstep_track_wait_s,
        )
        ControlWorker(bus, settings).run(stop)
    finally:
        bus.close()


def run_perception_worker(cfg: PerceptionWorkerConfig, stop: threading.Event | None = None) -> None:
    """Serve scene estimates and slider tracking for one cell until stopped."""
    from perception_worker.worker import PerceptionWorker, PerceptionWorkerSettings
    from server.bus import Bus

    stop = stop or threading.Event()
    _stop_on_signals(stop)
    bus = Bus.open(cfg.bus)
    try:
        settings = PerceptionWorkerSettings(
            cell=cfg.cell, detector=cfg.detector, cell_wait_s=cfg.cell_wait_s
        )
        PerceptionWorker(bus, settings).run(stop)
    finally:
        bus.close()


def run_router(cfg: RouterConfig, stop: threading.Event | None = None) -> None:
    """Run a Zenoh router (peers and other routers connect to its ``listen`` endpoints)."""
    from server.bus import open_session

    stop = stop or threading.Event()
    _stop_on_signals(stop)
    session = open_session(
        BusConfig(
            mode="router",
            listen=cfg.listen,
            connect=cfg.connect,
            config_file=cfg.config_file,
            user=cfg.user,
            password=cfg.password,
            tls_root_ca=cfg.tls_root_ca,
            tls_cert=cfg.tls_cert,
            tls_key=cfg.tls_key,
        )
    )
    log.info("router listening on %s", ", ".join(cfg.listen))
    try:
        while not stop.wait(0.5):
            pass
    finally:
        if not close_session(session):
            log.warning("the Zenoh session did not close within 5 s; exiting without it")

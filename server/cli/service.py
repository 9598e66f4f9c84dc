"""The service commands: ``pushpick up`` (everything on one machine), ``pushpick serve`` (the
orchestrator alone, joining an existing bus) and ``pushpick config`` (the effective settings)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from server.cli._common import CliError, Groups, add_log_format, emit_json, info

_COMMON_HELP = (
    "Settings come from pushpick.toml (or --config / $PUSHPICK_CONFIG), PUSHPICK_<SECTION>_<KEY> "
    "environment variables and these flags, in rising order."
)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="PATH",
        help="pushpick.toml to read (default ./pushpick.toml when present)",
    )
    p.add_argument("--host", help="REST API bind address (orchestrator.host)")
    p.add_argument("--port", type=int, help="REST API port (orchestrator.port)")
    p.add_argument(
        "--data-dir", help="job store, API key and recordings folder (orchestrator.data_dir)"
    )
    p.add_argument("--api-key", help="use this API key instead of the stored/generated one")
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="extra Zenoh endpoint to join (repeatable)",
    )
    p.add_argument(
        "--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="logging.level"
    )
    add_log_format(p)


def _load(args: argparse.Namespace, extra: dict[str, Any] | None = None) -> Any:
    from server.config import ConfigError, load_config

    overrides = {
        "orchestrator.host": args.host,
        "orchestrator.port": args.port,
        "orchestrator.data_dir": args.data_dir,
        "orchestrator.api_key": args.api_key,
        "bus.connect": args.connect,
        "logging.level": args.log_level,
        "logging.format": getattr(args, "log_format", None),
        **(extra or {}),
    }
    try:
        return load_config(args.config, overrides=overrides)
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def _api_key(cfg: Any) -> str:
    from server.app import api_key_for

    try:
        return api_key_for(cfg)
    except OSError as exc:
        raise CliError(
            f"cannot read or create the API key in {cfg.data_path}: {exc.strerror}"
        ) from None


def _require_free(host: str, port: int, what: str) -> None:
    import socket

    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        # SO_REUSEADDR as the servers set it: a port in TIME_WAIT is free, one with a listener
        # is not.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise CliError(f"{host}:{port} for {what} is not available: {exc.strerror}") from None


def _up(args: argparse.Namespace) -> int:
    from server.cli.launcher import Launcher, up
    from server.logs import setup_logging

    cfg = _load(
        args,
        {
            "cells.count": args.cells,
            "cells.clock": args.clock,
            "cells.driver": args.driver,
            "cells.physics": args.physics,
            "bus.router": args.router,
            "dashboard.enabled": False if args.no_dashboard else None,
            "dashboard.port": args.dashboard_port,
        },
    )
    if cfg.cells.count < 1:
        raise CliError("--cells must be at least 1")
    _require_free(cfg.orchestrator.host, cfg.orchestrator.port, "the REST API (--port)")
    if cfg.bus.router.startswith("tcp/"):
        host, _, port = cfg.bus.router[4:].rpartition(":")
        if port.isdigit():
            _require_free(host.strip("[]"), int(port), "the Zenoh router (--router)")
    if cfg.dashboard.enabled and cfg.dashboard.port:
        # viser would silently move to the next free port; the printed URL would be wrong.
        _require_free(cfg.dashboard.host, cfg.dashboard.port, "the dashboard (--dashboard-port)")
    key = _api_key(cfg)
    setup_logging("launcher", level=cfg.logging.level, fmt=cfg.logging.format)

    def ready(launcher: Launcher) -> None:
        dash = next((c for c in launcher.children if c.role == "dashboard"), None)
        urls = {
            "api_url": cfg.api_url,
            "api_key": key,
            "dashboard_url": f"http://{cfg.dashboard.host}:{cfg.dashboard.port}" if dash else None,
            "bus": list(cfg.bus_endpoints()),
            "cells": cfg.cell_names,
            "data_dir": str(cfg.data_path),
            "state_file": str(launcher.state_file),
        }
        if args.json:
            emit_json(urls)
            return
        lines = [
            "pushpick is up",
            f"  REST API   {cfg.api_url}   (header X-API-Key: {key})",
            f"  dashboard  {urls['dashboard_url'] or 'not started'}",
            f"  zenoh      {', '.join(urls['bus']) or 'peer-to-peer'}",
            f"  cells      {', '.join(cfg.cell_names)} ({cfg.cells.clock} clock)",
            f"  data       {cfg.data_path} (jobs.sqlite3, recordings/, up.json)",
            "Ctrl-C stops everything.",
        ]
        print("\n".join(lines), flush=True)

    info(f"pushpick: starting {cfg.cells.count} cell(s) on loopback ...")
    return up(cfg, key, restart=not args.no_restart, on_ready=ready)


def _serve(args: argparse.Namespace) -> int:
    from server.cli.launcher import run_orchestrator
    from server.logs import setup_logging

    cfg = _load(args)
    key = _api_key(cfg)
    setup_logging("orchestrator", level=cfg.logging.level, fmt=cfg.logging.format)
    info(
        f"pushpick: orchestrator on {cfg.api_url} (X-API-Key in {cfg.data_path / 'api_key'});"
        f" bus {list(cfg.bus_endpoints())}"
    )
    del key
    run_orchestrator(cfg)
    return 0


def _config(args: argparse.Namespace) -> int:
    from server.config import as_dict, example_toml

    if args.example:
        print(example_toml(), end="")
        return 0
    emit_json(as_dict(_load(args)))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from server.service_bench import run

    if not 1 <= args.cells <= 8:
        raise CliError("--cells must be 1..8")
    if not 0.0 < args.push_length <= 0.2:
        raise CliError("--push-length must be in (0, 0.2] m")
    try:
        emit_json(run(cells=args.cells, push_length_m=args.push_length, stops=args.stops))
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    return 0


def _bench_estop_browser(args: argparse.Namespace) -> int:
    from server.headless_browser import CHROMIUM

    if not 1 <= args.clicks <= 1000:
        raise CliError("--clicks must be in [1, 1000]")
    if not 0 <= args.burners <= 16:
        raise CliError("--burners must be in [0, 16]")
    if args.fixed_dpr is not None and not 0.1 <= args.fixed_dpr <= 4.0:
        raise CliError("--fixed-dpr must be in [0.1, 4]")
    if not Path(CHROMIUM).exists():
        raise CliError("chromium-headless-shell is not installed (scripts/install-system-deps.sh)")
    try:
        import playwright  # noqa: F401
    except ImportError:
        raise CliError("playwright is not installed (pip install -e '.[dev]')") from None
    from server.estop_bench import run

    try:
        emit_json(run(args.clicks, args.burners, args.shadows, args.fixed_dpr))
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    return 0


def register(groups: Groups) -> None:
    """Add ``up``, ``serve``, ``config`` and ``bench service`` to the parser."""
    p = groups.command(
        "bench",
        "service",
        "start `pushpick up` on free loopback ports (temporary data dir), run a pick and a push "
        "with auto approval through the REST API, stop it; prints one JSON object: time to ready, "
        "each job's state, reason, wall time and event times, its recording's size and messages, "
        "the MPC solve times of its telemetry, the push's execution speed (simulated s of its "
        "telemetry per wall s of its executing state, and per CPU s of the whole service: the "
        "real-time factor of a lockstep push job), the shutdown time. Writes only the "
        "temporary dir.",
        _bench,
    )
    p.add_argument(
        "--cells", type=int, default=1, help="sim cells to start (default 1; the jobs run on cell0)"
    )
    p.add_argument(
        "--push-length", type=float, default=0.03, help="push distance, m (default 0.03)"
    )
    p.add_argument(
        "--stops",
        action="store_true",
        help="also stop three pushes (e-stop, control worker SIGKILL, orchestrator SIGKILL) and "
        "report each stop as the pusher's travel (m) and moving periods on the cell's truth",
    )
    p.add_argument("--json", action="store_true", help="(the output is always one JSON object)")

    p = groups.command(
        "bench",
        "estop-browser",
        "start `pushpick up --cells 1` with its dashboard on free loopback ports, open the "
        "dashboard in headless Chromium (WebGL in software), start CPU burners and click E-STOP "
        "again and again: click to cell latch (the cell's state, read on the bus) as median / p95 "
        "/ max ms, and click to the page's own click event; releases each latch over REST. "
        "Needs playwright and chromium-headless-shell (scripts/install-system-deps.sh); "
        "writes only a temporary dir",
        _bench_estop_browser,
    )
    p.add_argument("--clicks", type=int, default=20, help="E-STOP presses (default 20)")
    p.add_argument("--burners", type=int, default=2, help="busy-loop processes (default 2)")
    p.add_argument(
        "--shadows",
        action="store_true",
        help="with the scene's shadow maps (dashboard.shadows; the default is off)",
    )
    p.add_argument(
        "--fixed-dpr",
        type=float,
        default=None,
        metavar="R",
        help="open the page with viser's ?fixedDpr=R (a lower canvas resolution, e.g. 0.5)",
    )
    p.add_argument("--json", action="store_true", help="(the output is always one JSON object)")

    p = groups.command(
        None,
        "up",
        "start the whole service on this machine: a Zenoh router, N sim cells, a control and a "
        "perception worker per cell, the orchestrator (REST API) and the dashboard, all on "
        "loopback; "
        "prints the URLs and the API key; Ctrl-C stops everything. Writes <data_dir>/jobs.sqlite3, "
        "<data_dir>/api_key, <data_dir>/recordings/<job>.mcap and <data_dir>/up.json (pids). "
        + _COMMON_HELP,
        _up,
    )
    _add_common(p)
    p.add_argument("--cells", type=int, help="number of independent sim cells (cells.count)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), help="sim clock mode (cells.clock)")
    p.add_argument("--driver", help="cell driver: sim or package.module:Class (cells.driver)")
    p.add_argument(
        "--physics",
        choices=("model", "mujoco"),
        help="the sim cells' push plant (cells.physics)",
    )
    p.add_argument(
        "--router", metavar="ENDPOINT", help="endpoint of the embedded Zenoh router (bus.router)"
    )
    p.add_argument("--no-dashboard", action="store_true", help="do not start the dashboard")
    p.add_argument("--dashboard-port", type=int, help="dashboard port (dashboard.port)")
    p.add_argument("--no-restart", action="store_true", help="do not restart children that die")
    p.add_argument(
        "--json", action="store_true", help="print one JSON object (URLs, API key) once ready"
    )

    p = groups.command(
        None,
        "serve",
        "run the orchestrator (REST API, job store, recorder) alone, joining an existing Zenoh "
        "network (--connect tcp/HOST:PORT); for headless, multi-host deployments. Writes the job "
        "store, the API key and the recordings under <data_dir>. " + _COMMON_HELP,
        _serve,
    )
    _add_common(p)

    p = groups.command(
        None,
        "config",
        "print the effective configuration as JSON (API key masked), or with --example the "
        "documented pushpick.example.toml; writes nothing. " + _COMMON_HELP,
        _config,
    )
    _add_common(p)
    p.add_argument(
        "--example", action="store_true", help="print the documented example pushpick.toml"
    )

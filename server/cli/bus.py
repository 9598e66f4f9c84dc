"""CLI of the bus area: one cell, one worker or one router joining a Zenoh network, and the
bus benchmark.

    pushpick cell sim --cell cell0 --connect tcp/10.0.0.5:7447
    pushpick worker control --cell cell0 --connect tcp/10.0.0.5:7447
    pushpick router --listen tcp/0.0.0.0:7447
    pushpick bench bus --json
"""

from __future__ import annotations

import argparse
import re

from server.cli._common import CliError, Groups, add_log_format

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
_CELL = re.compile(r"^[A-Za-z0-9_\-]{1,32}$")


def _endpoints(values: list[str] | None, what: str) -> tuple[str, ...]:
    out = []
    for v in values or []:
        for e in v.split(","):
            e = e.strip()
            if not e:
                continue
            if not _ENDPOINT.match(e) or (
                e.startswith(("tcp/", "udp/", "tls/", "quic/")) and ":" not in e
            ):
                raise CliError(f"bad {what} endpoint {e!r}: expected e.g. tcp/127.0.0.1:7447")
            out.append(e)
    return tuple(out)


def _cell(name: str) -> str:
    if not _CELL.match(name):
        raise CliError(f"bad cell name {name!r}: 1-32 letters, digits, '_' or '-'")
    return name


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="router or peer to join, e.g. tcp/127.0.0.1:7447 (repeatable; comma-separated ok)",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="where this process listens (default: loopback, ephemeral port)",
    )
    p.add_argument(
        "--mode",
        choices=("peer", "client"),
        default="peer",
        help="Zenoh session mode (default: peer)",
    )
    p.add_argument(
        "--zenoh-config", metavar="FILE", help="a JSON5 Zenoh config; the flags above override it"
    )
    add_log_format(p)


def _bus_config(args: argparse.Namespace):  # -> BusConfig (import kept out of --help)
    from server.bus import BusConfig

    if args.zenoh_config:
        from pathlib import Path

        if not Path(args.zenoh_config).is_file():
            raise CliError(f"Zenoh config {args.zenoh_config} does not exist")
    return BusConfig(
        mode=args.mode,
        listen=_endpoints(args.listen, "listen"),
        connect=_endpoints(args.connect, "connect"),
        config_file=args.zenoh_config,
    )


def _run(fn, cfg, role: str, cell: str | None, args: argparse.Namespace) -> int:  # noqa: ANN001
    from server.logs import setup_logging

    # like `pushpick up`'s children: text on a terminal, JSON lines otherwise or when asked
    setup_logging(role, cell=cell, fmt=getattr(args, "log_format", None))
    try:
        fn(cfg)
    except Exception as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if type(exc).__name__ in ("ZError", "DriverError") or isinstance(exc, OSError):
            raise CliError(msg) from exc
        raise
    return 0


def _cmd_cell(args: argparse.Namespace) -> int:
    from server.cli.processes import CellProcessConfig, run_cell

    if args.period is not None and not args.period > 0:
        raise CliError("--period must be > 0")
    if args.watchdog_periods < 1:
        raise CliError("--watchdog-periods must be >= 1")
    from sim.cell import DriverError, make_driver

    try:  # fail on an unknown driver before opening any session
        make_driver(args.driver, cell=args.cell, seed=args.seed, period_s=args.period)
    except DriverError as exc:
        raise CliError(str(exc)) from exc
    cfg = CellProcessConfig(
        cell=_cell(args.cell),
        bus=_bus_config(args),
        driver=args.driver,
        clock=args.clock,
        period_s=args.period,
        watchdog_periods=args.watchdog_periods,
        seed=args.seed,
    )
    return _run(run_cell, cfg, "cell", cfg.cell, args)


def _cmd_worker(args: argparse.Namespace) -> int:
    from server.cli import processes as pr

    if args.role == "control":
        cfg = pr.ControlWorkerConfig(cell=_cell(args.cell), bus=_bus_config(args))
        return _run(pr.run_control_worker, cfg, "control", cfg.cell, args)
    pcfg = pr.PerceptionWorkerConfig(cell=_cell(args.cell), bus=_bus_config(args))
    return _run(pr.run_perception_worker, pcfg, "perception", pcfg.cell, args)


def _cmd_router(args: argparse.Namespace) -> int:
    from server.cli.processes import RouterConfig, run_router

    listen = _endpoints(args.listen, "listen") or ("tcp/127.0.0.1:7447",)
    cfg = RouterConfig(
        listen=listen, connect=_endpoints(args.connect, "connect"), config_file=args.zenoh_config
    )
    return _run(run_router, cfg, "router", None, args)


def _cmd_bench(args: argparse.Namespace) -> int:
    from server.cli.bus_bench import run_bench

    return run_bench(args)


def register(groups: Groups) -> None:
    """Add ``cell``, ``worker``, ``router`` and ``bench bus`` to the parser."""
    p = groups.command(
        None,
        "cell",
        "run one cell process: a driver (the simulator by default) serving the cell keys "
        "(info, state, cmd, frame, estop) on the bus until Ctrl-C; writes nothing",
        _cmd_cell,
    )
    p.add_argument(
        "driver", nargs="?", default="sim", help="driver name ('sim') or package.module:Class"
    )
    p.add_argument("--cell", default="cell0", help="cell name (default cell0)")
    p.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="realtime",
        help="cell clock (default realtime)",
    )
    p.add_argument(
        "--period", type=float, default=None, help="control period, s (default: the driver's)"
    )
    p.add_argument(
        "--watchdog-periods",
        type=int,
        default=5,
        help="stop motion after N periods without a command",
    )
    p.add_argument("--seed", type=int, default=0, help="scene and noise seed of the sim driver")
    _bus_args(p)

    p = groups.command(
        None,
        "worker",
        "run one worker process (control: plans, MPC pushes, grasps; perception: estimates, "
        "tracking) for one cell, joining an existing bus, until Ctrl-C; writes nothing",
        _cmd_worker,
    )
    p.add_argument("role", choices=("control", "perception"))
    p.add_argument("--cell", default="cell0", help="cell name (default cell0)")
    _bus_args(p)

    p = groups.command(
        None,
        "router",
        "run a Zenoh router (a Python session in router mode) that peers and other routers "
        "connect to, until Ctrl-C; writes nothing",
        _cmd_router,
    )
    p.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="default tcp/127.0.0.1:7447"
    )
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="other routers to join")
    p.add_argument(
        "--zenoh-config", metavar="FILE", help="a JSON5 Zenoh config (TLS, access control)"
    )
    add_log_format(p)

    p = groups.command(
        "bench",
        "bus",
        "bus figures: command-to-cell latency (median, p99) over Zenoh during a push at the "
        "control rate (realtime cell), and the lockstep speed of a push job (simulated s per "
        "wall s); spawns a cell and a control worker on loopback; prints one JSON object",
        _cmd_bench,
    )
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--push-length", type=float, default=0.10, help="push length, m (default 0.10)")
    p.add_argument("--driver", default="sim", help="cell driver (default sim)")

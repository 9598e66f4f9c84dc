"""CLI of the bus area: one cell, one worker or one router joining a Zenoh network, and the
bus benchmark.

    pushpick cell sim --cell cell0 --connect tcp/10.0.0.5:7447
    pushpick worker control --cell cell0 --connect tcp/10.0.0.5:7447
    pushpick router --listen tcp/0.0.0.0:7447
    pushpick bus certs --out certs/ --host router-ops=ops.example
    pushpick bus credentials --out secrets/
    pushpick bench bus --json
"""

from __future__ import annotations

import argparse
import re
from typing import Any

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
    _auth_args(p)


def _auth_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", metavar="PATH", help="pushpick.toml to read the [bus] credentials from"
    )
    p.add_argument(
        "--user", help="bus user to authenticate as (bus.user; $PUSHPICK_BUS_USER), e.g. control"
    )
    p.add_argument(
        "--password-file",
        metavar="FILE",
        help="file holding its password (bus.password_file; or $PUSHPICK_BUS_PASSWORD)",
    )
    p.add_argument("--tls-root-ca", metavar="PEM", help="CA of the routers' certificates")
    p.add_argument("--tls-cert", metavar="PEM", help="this host's certificate (mutual TLS)")
    p.add_argument("--tls-key", metavar="PEM", help="this host's private key")


def _auth(args: argparse.Namespace) -> dict[str, Any]:
    """The [bus] credentials and TLS files: pushpick.toml < PUSHPICK_BUS_* env < flags."""
    from pathlib import Path

    from server.bus_backend import bus_password
    from server.config import ConfigError, load_config

    try:
        cfg = load_config(
            args.config,
            overrides={
                "bus.user": args.user,
                "bus.password_file": args.password_file,
                "bus.tls_root_ca": args.tls_root_ca,
                "bus.tls_cert": args.tls_cert,
                "bus.tls_key": args.tls_key,
            },
        )
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    for what, f in (
        ("bus.password_file", cfg.bus.password_file),
        ("bus.tls_root_ca", cfg.bus.tls_root_ca),
        ("bus.tls_cert", cfg.bus.tls_cert),
        ("bus.tls_key", cfg.bus.tls_key),
    ):
        if f and not Path(f).expanduser().is_file():
            raise CliError(f"{what}: {f} does not exist")
    if bool(cfg.bus.tls_cert) != bool(cfg.bus.tls_key):
        raise CliError("--tls-cert and --tls-key go together")
    try:
        password = bus_password(cfg)
    except OSError as exc:
        raise CliError(f"cannot read {cfg.bus.password_file}: {exc.strerror}") from None
    if cfg.bus.user and not password:
        raise CliError(f"bus user {cfg.bus.user} has no password (bus.password_file)")
    return {
        "user": cfg.bus.user,
        "password": password,
        "tls_root_ca": cfg.bus.tls_root_ca,
        "tls_cert": cfg.bus.tls_cert,
        "tls_key": cfg.bus.tls_key,
    }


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
        **_auth(args),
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

    options = (("physics", args.physics),) if args.driver == "sim" else ()
    if args.physics != "model" and args.driver != "sim":
        raise CliError("--physics is a sim driver option")
    try:  # fail on an unknown driver before opening any session
        make_driver(
            args.driver, cell=args.cell, seed=args.seed, period_s=args.period, options=dict(options)
        )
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
        options=options,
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

    if args.zenoh_config:
        from pathlib import Path

        if not Path(args.zenoh_config).is_file():
            raise CliError(f"Zenoh config {args.zenoh_config} does not exist")
    # With a config file and no --listen, the file says where to listen (docker/zenoh/).
    listen = _endpoints(args.listen, "listen") or (
        () if args.zenoh_config else ("tcp/127.0.0.1:7447",)
    )
    cfg = RouterConfig(
        listen=listen,
        connect=_endpoints(args.connect, "connect"),
        config_file=args.zenoh_config,
        **_auth(args),
    )
    return _run(run_router, cfg, "router", None, args)


def _cmd_certs(args: argparse.Namespace) -> int:
    from pathlib import Path

    from server.bus_certs import make_certs, parse_host
    from server.cli._common import emit_json

    try:
        hosts = [parse_host(h) for h in (args.host or [])]
        out = make_certs(Path(args.out), hosts or None, days=args.days)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot write certificates to {args.out}: {exc.strerror}") from None
    emit_json(out)
    return 0


def _cmd_router_config(args: argparse.Namespace) -> int:
    from server.bus_certs import parse_host
    from server.bus_security import site_router_json5

    try:
        for n in [args.name or "x", *(args.peer or [])]:
            parse_host(n)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    print(site_router_json5(args.site, args.name or "", args.peer or ()), end="")
    return 0


def _cmd_credentials(args: argparse.Namespace) -> int:
    from pathlib import Path

    from server.bus_security import write_deployment_credentials
    from server.cli._common import emit_json

    try:
        emit_json(write_deployment_credentials(Path(args.out)))
    except OSError as exc:
        raise CliError(f"cannot write credentials to {args.out}: {exc.strerror}") from None
    return 0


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
    p.add_argument(
        "--physics",
        choices=("model", "mujoco"),
        default="model",
        help="sim driver: the push plant (default model; mujoco: sim/mujoco_plant.py)",
    )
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
        "--zenoh-config",
        metavar="FILE",
        help="a JSON5 Zenoh config (TLS, access control; its listen endpoints unless --listen)",
    )
    add_log_format(p)
    _auth_args(p)

    groups.group("bus", "bus security: certificates and credentials for a multi-host bus")
    p = groups.command(
        "bus",
        "certs",
        "make (or extend) a CA and one certificate per host (router) for TLS between hosts; "
        "writes DIR/ca.pem, DIR/ca-key.pem and DIR/<name>.pem, DIR/<name>-key.pem (keys 0600); "
        "an existing CA in DIR is reused, so adding a host keeps the others valid; prints the "
        "files as one JSON object",
        _cmd_certs,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="where the files go")
    p.add_argument(
        "--host",
        action="append",
        metavar="NAME[=SAN,...]",
        help="a host certificate: its common name (the ACL subject) and the DNS names / IPs "
        "it is reached at (repeatable; default router-ops and router-cell)",
    )
    p.add_argument("--days", type=int, default=825, help="validity, days (default 825)")

    p = groups.command(
        "bus",
        "credentials",
        "make (or read) a user/password per role for a deployment: DIR/bus_credentials.json, "
        "the routers' dictionary DIR/bus_users.txt and DIR/<role>.password for --password-file "
        "(all 0600); prints the file names as one JSON object",
        _cmd_credentials,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="where the files go")

    p = groups.command(
        "bus",
        "router-config",
        "print the Zenoh router config of one host of the docker layout (TLS, usrpwd, access "
        "control per role), as shipped in docker/zenoh/router-<site>.json5; writes nothing",
        _cmd_router_config,
    )
    p.add_argument("--site", choices=("ops", "cell"), required=True, help="which host")
    p.add_argument(
        "--name", help="this router's certificate name (default router-ops / router-cell)"
    )
    p.add_argument(
        "--peer",
        action="append",
        metavar="NAME",
        help="certificate name of a router it links with (repeatable; the ops router lists "
        "every cell host's; default router-cell / router-ops)",
    )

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

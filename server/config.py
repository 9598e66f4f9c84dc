"""``pushpick.toml``: the one configuration file of the service.

Precedence, lowest first: the defaults below (the embedded single-machine setup: everything on
loopback, one sim cell), the TOML file, ``PUSHPICK_<SECTION>_<KEY>`` environment variables
(e.g. ``PUSHPICK_ORCHESTRATOR_PORT=8001``, lists comma-separated), then CLI flags. Every key is
declared once here with its documentation; ``example_toml()`` writes ``pushpick.example.toml``
from the same declarations, so the file and the code cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ENV_PREFIX = "PUSHPICK_"
DEFAULT_FILE = "pushpick.toml"


class ConfigError(ValueError):
    """A bad configuration value: reported as one line (CLI exit code 2)."""


def _doc(text: str, default: Any) -> Any:
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata={"doc": text})
    return field(default=default, metadata={"doc": text})


@dataclass(frozen=True)
class OrchestratorConfig:
    host: str = _doc(
        "address the REST API binds to "
        "(loopback by default; put a TLS proxy in front for remote use)",
        "127.0.0.1",
    )
    port: int = _doc("REST API port", 8000)
    data_dir: str = _doc(
        "where the job store (jobs.sqlite3), the API key and the MCAP recordings live",
        "pushpick-data",
    )
    api_key: str = _doc(
        "API key for X-API-Key; empty: generated on first start and stored in data_dir/api_key", ""
    )
    query_timeout_s: float = _doc(
        "how long the orchestrator waits for a worker's answer to a query, s", 10.0
    )
    approval_timeout_s: float = _doc(
        "an operator approval not given within this time cancels the job, s (0: wait forever)", 0.0
    )
    flagged_auto: str = _doc(
        "an `approval: auto` job whose plan failed its checks (flagged): wait = it waits for an "
        "operator (who must override), fail = it fails with the flag as its reason",
        "wait",
    )


@dataclass(frozen=True)
class BusSection:
    mode: str = _doc("Zenoh mode of the service's processes: peer, client or router", "peer")
    router: str = _doc(
        "endpoint of the Zenoh router `pushpick up` starts and every process connects to; "
        "empty: start none",
        "tcp/127.0.0.1:7447",
    )
    connect: list[str] = _doc(
        "extra Zenoh endpoints to connect to (routers on other hosts), e.g. ['tcp/10.0.0.2:7447']",
        [],
    )
    listen: list[str] = _doc(
        "endpoints each process listens on; empty: loopback, ephemeral port", []
    )
    config_file: str = _doc(
        "a Zenoh JSON5 config file (TLS, access control); the keys above override it", ""
    )
    auth: bool = _doc(
        "`pushpick up`: generate a bus user/password per role on first start (data_dir/"
        "bus_credentials.json, mode 0600) and start the router accepting only those, with "
        "access control per role (docs/bus.md, Security)",
        True,
    )
    user: str = _doc(
        "headless processes (`pushpick serve|worker|cell`): the bus user this process "
        "authenticates as (its role's, e.g. control); empty: no authentication",
        "",
    )
    password: str = _doc("its password (prefer password_file or the environment variable)", "")
    password_file: str = _doc(
        "a file holding the password (mode 0600), read when password is empty", ""
    )
    tls_root_ca: str = _doc(
        "tls/ endpoints: the CA certificate that signed the routers' (`pushpick bus certs`)", ""
    )
    tls_cert: str = _doc("tls/ endpoints: this host's certificate (mutual TLS)", "")
    tls_key: str = _doc("tls/ endpoints: this host's private key", "")


@dataclass(frozen=True)
class CellsConfig:
    count: int = _doc("number of independent sim cells `pushpick up` starts", 1)
    prefix: str = _doc("cell names are <prefix>0, <prefix>1, ...", "cell")
    clock: str = _doc(
        "sim clock: lockstep (advances when the tick's command arrived) or realtime", "lockstep"
    )
    driver: str = _doc(
        "cell driver: 'sim' or 'package.module:Class' of a CellDriver (sim.cell)", "sim"
    )
    seed: int = _doc("seed of the first cell's scene (cell i uses seed + i)", 0)
    physics: str = _doc(
        "sim driver's push plant: model (the quasi-static equations) or mujoco (the pushed "
        "brick on its corners in MuJoCo, sim/mujoco_plant.py)",
        "model",
    )


@dataclass(frozen=True)
class ControlConfig:
    mc_runs: int = _doc(
        "Monte-Carlo runs of a push plan's outcome band "
        "(-1: the planner's default; fewer plan faster, the band is coarser)",
        -1,
    )


@dataclass(frozen=True)
class DashboardConfig:
    enabled: bool = _doc("start the viser dashboard with `pushpick up`", True)
    host: str = _doc("address the dashboard binds to", "127.0.0.1")
    port: int = _doc("dashboard port", 8080)
    shadows: bool = _doc(
        "shadow maps in the 3D scene (a browser without a GPU draws them in software, on the "
        "thread that also handles the E-STOP's click)",
        False,
    )


@dataclass(frozen=True)
class RecordingConfig:
    enabled: bool = _doc("record every job to data_dir/recordings/<job id>.mcap", True)
    max_image_width: int = _doc(
        "camera images are downsampled to at most this width (pixels) in recordings", 320
    )


@dataclass(frozen=True)
class LoggingConfig:
    level: str = _doc("log level of every process: DEBUG, INFO, WARNING or ERROR", "INFO")
    format: str = _doc(
        "log lines on stderr; auto: text on a terminal, JSON lines otherwise",
        "auto",
    )


@dataclass(frozen=True)
class Config:
    orchestrator: OrchestratorConfig = field(default_factory=OrchestratorConfig)
    bus: BusSection = field(default_factory=BusSection)
    cells: CellsConfig = field(default_factory=CellsConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    dashboard: DashboardConfig = field(default_factory=DashboardConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    # -- derived ---------------------------------------------------------------------------

    @property
    def data_path(self) -> Path:
        return Path(self.orchestrator.data_dir).expanduser()

    @property
    def cell_names(self) -> list[str]:
        return [f"{self.cells.prefix}{i}" for i in range(self.cells.count)]

    @property
    def api_url(self) -> str:
        return f"http://{self.orchestrator.host}:{self.orchestrator.port}"

    def bus_endpoints(self) -> tuple[str, ...]:
        """Endpoints every process connects to: the embedded router, then ``connect``."""
        eps = [self.bus.router] if self.bus.router else []
        return tuple(eps + [e for e in self.bus.connect if e not in eps])

    def with_overrides(self, overrides: Mapping[str, Any]) -> Config:
        """A copy with ``{"section.key": value}`` applied (CLI flags); None values are skipped."""
        return _apply(self, {k: v for k, v in overrides.items() if v is not None}, "flag")


_SECTIONS = tuple(f.name for f in dataclasses.fields(Config))
_CHOICES = {
    "bus.mode": ("peer", "client", "router"),
    "cells.clock": ("lockstep", "realtime"),
    "cells.physics": ("model", "mujoco"),
    "orchestrator.flagged_auto": ("wait", "fail"),
    "logging.level": ("DEBUG", "INFO", "WARNING", "ERROR"),
    "logging.format": ("auto", "text", "json"),
}


# Not pydantic-settings: pydantic stays at the wire; comma lists and one-line errors need shims.
def _section_types() -> dict[str, type]:
    hints = typing.get_type_hints(Config)
    return {name: hints[name] for name in _SECTIONS}


def _coerce(name: str, typ: Any, value: Any, source: str) -> Any:
    """Check/convert one value; strings (env vars) are parsed to the key's type."""
    origin = typing.get_origin(typ)
    try:
        if typ is bool:
            if isinstance(value, str):
                low = value.strip().lower()
                if low not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError(value)
                return low in ("1", "true", "yes", "on")
            if not isinstance(value, bool):
                raise ValueError(value)
            return value
        if typ is int:
            if isinstance(value, bool) or not isinstance(value, int | str):
                raise ValueError(value)
            return int(value)
        if typ is float:
            if isinstance(value, bool) or not isinstance(value, int | float | str):
                raise ValueError(value)
            return float(value)
        if typ is str:
            if not isinstance(value, str):
                raise ValueError(value)
            return value
        if origin is list:
            if isinstance(value, str):
                return [v.strip() for v in value.split(",") if v.strip()]
            if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
                raise ValueError(value)
            return list(value)
    except ValueError:
        tname = getattr(typ, "__name__", str(typ))
        raise ConfigError(f"{source}: {name} must be {tname}, got {value!r}") from None
    raise ConfigError(f"{source}: {name}: unsupported type {typ}")


def _validate(name: str, value: Any, source: str) -> None:
    if name in _CHOICES and value not in _CHOICES[name]:
        raise ConfigError(
            f"{source}: {name} must be one of {', '.join(_CHOICES[name])}, got {value!r}"
        )
    if name.endswith(".port") and not 0 <= value <= 65535:
        raise ConfigError(f"{source}: {name} must be a port number 0..65535, got {value}")
    if name == "control.mc_runs" and value < -1:
        raise ConfigError(
            f"{source}: control.mc_runs must be -1 (default) or a count >= 0, got {value}"
        )
    if name == "cells.count" and not 0 <= value <= 64:
        raise ConfigError(f"{source}: cells.count must be 0..64, got {value}")


def _apply(cfg: Config, values: Mapping[str, Any], source: str) -> Config:
    types = _section_types()
    sections = {name: getattr(cfg, name) for name in _SECTIONS}
    for dotted, raw in values.items():
        sec, _, key = dotted.partition(".")
        if sec not in sections:
            raise ConfigError(f"{source}: unknown section [{sec}] (known: {', '.join(_SECTIONS)})")
        hints = typing.get_type_hints(types[sec])
        if key not in hints:
            raise ConfigError(
                f"{source}: unknown key {dotted} (known in [{sec}]: {', '.join(hints)})"
            )
        value = _coerce(dotted, hints[key], raw, source)
        _validate(dotted, value, source)
        sections[sec] = dataclasses.replace(sections[sec], **{key: value})
    return Config(**sections)


def load_config(
    path: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Config:
    """Defaults ← ``path`` (or ./pushpick.toml when present) ← ``PUSHPICK_*`` env ← ``overrides``.

    An explicitly given ``path`` must exist; ``$PUSHPICK_CONFIG`` names the file too.
    """
    env = os.environ if env is None else env
    cfg = Config()
    explicit = path if path is not None else env.get(f"{ENV_PREFIX}CONFIG") or None
    p = Path(explicit) if explicit else Path(DEFAULT_FILE)
    if explicit and not p.is_file():
        raise ConfigError(f"config file {p} not found")
    if p.is_file():
        try:
            doc = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
        flat: dict[str, Any] = {}
        for sec, body in doc.items():
            if not isinstance(body, dict):
                raise ConfigError(f"{p}: top-level key {sec!r} must be a [section]")
            flat.update({f"{sec}.{k}": v for k, v in body.items()})
        cfg = _apply(cfg, flat, str(p))
    from_env = {}
    for sec, typ in _section_types().items():
        for key in typing.get_type_hints(typ):
            var = f"{ENV_PREFIX}{sec}_{key}".upper()
            if var in env:
                from_env[f"{sec}.{key}"] = env[var]
    cfg = _apply(cfg, from_env, "environment")
    return cfg.with_overrides(overrides or {})


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def example_toml() -> str:
    """The documented example file: every key, its default, what it does, its env variable."""
    lines = [
        "# pushpick.toml: configuration of the pushpick service (`pushpick up`, `pushpick serve`).",
        "# Every key is shown with its default (the embedded single-machine setup).",
        "# Precedence: defaults < this file < PUSHPICK_<SECTION>_<KEY> env vars < CLI flags.",
        "# Generated by server.config.example_toml(); "
        "keep it in sync with `pushpick config --example`.",
    ]
    cfg = Config()
    for sec in _SECTIONS:
        lines += ["", f"[{sec}]"]
        body = getattr(cfg, sec)
        for f in dataclasses.fields(body):
            choices = _CHOICES.get(f"{sec}.{f.name}")
            doc = f.metadata.get("doc", "")
            if choices:
                doc += f" ({' | '.join(choices)})"
            lines.append(f"# {doc}  [env {ENV_PREFIX}{sec.upper()}_{f.name.upper()}]")
            lines.append(f"{f.name} = {_toml_value(getattr(body, f.name))}")
    return "\n".join(lines) + "\n"


def as_dict(cfg: Config) -> dict[str, Any]:
    """Plain nested dict (for `pushpick config` and the logs); the API key is masked."""
    d = dataclasses.asdict(cfg)
    if d["orchestrator"]["api_key"]:
        d["orchestrator"]["api_key"] = "***"
    if d["bus"]["password"]:
        d["bus"]["password"] = "***"
    return d

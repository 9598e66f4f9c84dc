"""The authenticated bus: a real Zenoh router started the way ``pushpick up`` starts it (the
launcher's own plan: generated credentials, the usrpwd dictionary, the access-control rules),
a cell behind it, and sessions of each role on loopback."""

from __future__ import annotations

import json
import stat
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.bus import Bus, BusConfig, free_endpoint, open_session, zenoh_config
from server.bus_io import estop, release_estop
from server.bus_security import (
    BUS_ROLES,
    CREDENTIALS_FILE,
    ROUTER_CONFIG_FILE,
    USERS_FILE,
    Credentials,
    load_credentials,
)
from server.cli.launcher import Launcher, _wait_tcp
from server.config import load_config
from server.protocol import (
    CELL_CMD,
    CELL_STATE,
    HEALTH,
    CellCommand,
    CellState,
    EstopReleaseRequest,
    HealthMsg,
    alive_selector,
    decode,
    encode,
    key,
)
from tests.bus_helpers import FAKE, Procs, procs

CELL = "sec0"


class Secured:
    def __init__(self, data: Path, router: str, ps: Procs) -> None:
        self.data, self.router, self.ps = data, router, ps
        self.creds = load_credentials(data / CREDENTIALS_FILE)
        self.opened: list[Bus] = []

    def config(self, role: str | None, password: str | None = None) -> BusConfig:
        if role is None:
            return BusConfig(mode="client", connect=(self.router,))
        c = self.creds[role]
        return BusConfig(
            connect=(self.router,),
            user=c.user,
            password=c.password if password is None else password,
        )

    def bus(self, role: str, subject: str | None = None) -> Bus:
        b = Bus.open(self.config(role))
        if subject is not None:
            b.subject = subject  # a forger naming someone else in the key and the message
        self.opened.append(b)
        return b


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secured]:
    data = tmp_path_factory.mktemp("secbus") / "data"
    router = free_endpoint()
    cfg = load_config(
        path=None,
        env={},
        overrides={
            "orchestrator.data_dir": str(data),
            "bus.router": router,
            "cells.prefix": "sec",
            "cells.driver": FAKE,
            "dashboard.enabled": False,
        },
    )
    plan = {c.name: c for c in Launcher(cfg, api_key="k").plan()}
    with procs() as ps:
        ps.start(plan["router"].target, plan["router"].arg)
        _wait_tcp(router, timeout_s=30.0)  # as the launcher waits for its router
        ps.start(plan[f"cell@{CELL}"].target, plan[f"cell@{CELL}"].arg)
        s = Secured(data, router, ps)
        orch = s.bus("orchestrator")
        assert orch.presence(alive_selector(CELL, "cell")).wait_for(CELL, "cell", timeout_s=20.0)
        try:
            yield s
        finally:
            for b in s.opened:
                b.close()


def _states(bus: Bus) -> object:
    inbox = bus.inbox()
    bus.subscribe(key(CELL, "cell", CELL_STATE), inbox, "state")
    return inbox


def _applied(inbox: object, wait_s: float) -> set[str]:
    """The command ids the cell reports as applied within ``wait_s``."""
    seen: set[str] = set()
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        item = inbox.get(timeout=0.1)  # type: ignore[attr-defined]
        if item is not None:
            st = decode(CellState, item.payload)
            if st.applied is not None:
                seen.add(st.applied.cmd_id)
    return seen


def _hold(cmd_id: str) -> CellCommand:
    return CellCommand(cmd_id=cmd_id, valid_until_s=1e9, kind="hold", source="test")


def _accepted(bus: Bus) -> int:
    h = bus.request(key(CELL, "cell", HEALTH), None, HealthMsg, timeout_s=5.0)
    return int(h.detail["accepted"])


def test_credentials_and_router_files_are_private_and_complete(secured: Secured) -> None:
    for name in (CREDENTIALS_FILE, USERS_FILE, ROUTER_CONFIG_FILE):
        mode = stat.S_IMODE((secured.data / name).stat().st_mode)
        assert mode == 0o600, (name, oct(mode))
    assert set(BUS_ROLES) <= set(secured.creds)
    assert len({c.password for c in secured.creds.values()}) == len(secured.creds)
    lines = (secured.data / USERS_FILE).read_text().splitlines()
    assert sorted(lines) == sorted(f"{c.user}:{c.password}" for c in secured.creds.values())
    acl = json.loads((secured.data / ROUTER_CONFIG_FILE).read_text())["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert "secret-pw" not in repr(Credentials("u", "secret-pw"))
    assert "secret-pw" not in repr(BusConfig(user="u", password="secret-pw"))


def test_a_session_without_credentials_cannot_open(secured: Secured) -> None:
    with pytest.raises(Exception, match="Unable to connect"):
        open_session(secured.config(None))


def test_a_session_with_a_wrong_password_cannot_open(secured: Secured) -> None:
    with pytest.raises(Exception, match="Unable to connect"):
        open_session(secured.config("control", password="not-the-password"))


def test_an_unauthenticated_peer_reaches_nothing(secured: Secured) -> None:
    """A peer (which opens without a router) never gets its command to the cell."""
    watcher = secured.bus("orchestrator")
    states = _states(watcher)
    before = _accepted(watcher)
    peer = Bus.open(BusConfig(connect=(secured.router,)))
    try:
        peer.put(key(CELL, "cell", CELL_CMD), _hold("from-anonymous"))
        assert "from-anonymous" not in _applied(states, 1.5)
    finally:
        peer.close()
    assert _accepted(watcher) == before


def test_perception_may_not_command_the_cell_and_control_may(secured: Secured) -> None:
    watcher = secured.bus("orchestrator")
    states = _states(watcher)
    before = _accepted(watcher)
    perception = secured.bus("perception")
    perception.put(key(CELL, "cell", CELL_CMD), _hold("from-perception"))
    pub = perception.publisher(key(CELL, "cell", CELL_CMD), never_drop=True)
    pub.put(_hold("from-perception-publisher"))
    got = _applied(states, 1.5)
    assert not {"from-perception", "from-perception-publisher"} & got, got
    assert _accepted(watcher) == before
    # the orchestrator and the dashboard may not command either (DESIGN.md's table)
    for role in ("orchestrator", "dashboard"):
        secured.bus(role).put(key(CELL, "cell", CELL_CMD), _hold(f"from-{role}"))
    assert not {"from-orchestrator", "from-dashboard"} & _applied(states, 1.0)
    control = secured.bus("control")
    control.put(key(CELL, "cell", CELL_CMD), _hold("from-control"))
    assert "from-control" in _applied(states, 5.0)
    assert _accepted(watcher) == before + 1


def test_perception_publishes_its_estimates(secured: Secured) -> None:
    """Denial is per key, not per role: perception's own keys pass."""
    watcher = secured.bus("orchestrator")
    inbox = watcher.inbox()
    watcher.subscribe(key(CELL, "perception", "track"), inbox, "track")
    time.sleep(0.3)
    secured.bus("perception").session.put(key(CELL, "perception", "track"), b"{}")
    item = inbox.get(timeout=5.0)
    assert item is not None and item.payload == b"{}"


def _latched(bus: Bus) -> bool:
    h = bus.request(key(CELL, "cell", HEALTH), None, HealthMsg, timeout_s=5.0)
    return h.status == "estopped"


def test_only_the_orchestrator_and_the_dashboard_release_an_estop(secured: Secured) -> None:
    orch = secured.bus("orchestrator")
    assert [r.latched for r in estop(orch, CELL, "security test")] == [True]
    for role in ("control", "perception", "cell"):
        assert release_estop(secured.bus(role), CELL, source=f"test-{role}") == []
        assert _latched(orch), role
    # a forger naming an allowed subject in the key and the message is refused by the router
    forger = secured.bus("control", subject="orchestrator")
    assert release_estop(forger, CELL, source="forged") == []
    assert _latched(orch)
    # an explicit raw query on the bare release key (no subject) is refused too
    bare = EstopReleaseRequest(source="bare")
    replies = list(
        orch.session.get(key(CELL, "cell", "estop/release"), payload=encode(bare), timeout=1.0)
    )
    assert [r for r in replies if r.ok is not None] == []
    assert _latched(orch)

    released = release_estop(orch, CELL, source="operator-ann")
    assert [(r.latched, r.released_by) for r in released] == [(False, "orchestrator")]
    assert not _latched(orch)
    h = orch.request(key(CELL, "cell", HEALTH), None, HealthMsg, timeout_s=5.0)
    assert h.detail["stopped_reason"] == "estop released by orchestrator (operator-ann)"

    dash = secured.bus("dashboard")
    assert [r.latched for r in estop(dash, CELL, "dashboard e-stop")] == [True]
    released = release_estop(dash, CELL, source="operator-bob")
    assert [(r.latched, r.released_by) for r in released] == [(False, "dashboard")]


def test_the_orchestrators_wildcard_health_poll_is_answered(secured: Secured) -> None:
    """The poll is one query on pushpick/*/*/health (server/bus_backend.py); access rules match
    the query's own key expression, so a rule for pushpick/*/cell/health alone would drop it."""
    orch = secured.bus("orchestrator")
    got = [
        decode(HealthMsg, r.ok.payload.to_bytes())
        for r in orch.session.get(key("*", "*", HEALTH), timeout=3.0)
        if r.ok is not None
    ]
    assert [(h.cell, h.role) for h in got] == [(CELL, "cell")]


# -- the shipped multi-host configs (docker/zenoh/), with TLS, on loopback ---------------------

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def _json5_body(text: str) -> dict:
    return json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))


@pytest.mark.parametrize("site", ["ops", "cell"])
def test_the_shipped_router_configs_are_the_generated_ones(site: str) -> None:
    from server.bus_security import site_router_config

    text = (DOCKER / "zenoh" / f"router-{site}.json5").read_text()
    cfg = _json5_body(text)
    assert cfg == site_router_config(site)
    assert "//" not in text.split("{", 1)[1], "nothing commented out in the body"
    assert cfg["access_control"]["default_permission"] == "deny"
    assert cfg["transport"]["link"]["tls"]["enable_mtls"] is True


def test_two_hosts_over_tls_with_the_shipped_configs(tmp_path: Path) -> None:
    """The ops and cell routers of docker/ with real certificates from `pushpick bus certs`:
    the e-stop crosses from the ops host to the cell, the state back; a cell-host router
    whose certificate is not the expected one links to nothing."""
    import zenoh

    from server.bus_certs import make_certs, parse_host
    from server.bus_security import (
        DOCKER_CERTS,
        DOCKER_SECRETS,
        write_deployment_credentials,
    )

    certs, secrets = tmp_path / "certs", tmp_path / "secrets"
    make_certs(
        certs,
        [
            parse_host("router-ops=localhost,127.0.0.1"),
            parse_host("router-cell=localhost"),
            parse_host("impostor=localhost"),
        ],
    )
    written = write_deployment_credentials(secrets)
    creds = load_credentials(secrets / CREDENTIALS_FILE)
    for f in [*secrets.iterdir(), *certs.glob("*-key.pem")]:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    assert set(written["roles"]) == {*BUS_ROLES, "router"}

    def local(site: str, cert: str = "") -> str:
        text = (DOCKER / "zenoh" / f"router-{site}.json5").read_text()
        text = text.replace(DOCKER_CERTS, str(certs)).replace(DOCKER_SECRETS, str(secrets))
        if cert:
            text = text.replace(f"router-{site}", cert)
        p = tmp_path / f"router-{site}{cert}.json5"
        p.write_text(text)
        return str(p)

    ops_tls, ops_tcp, cell_tcp = (
        free_endpoint().replace("tcp/127.0.0.1", "tls/localhost"),
        free_endpoint(),
        free_endpoint(),
    )
    link = creds["router"]
    opened = []

    def session(cfg: BusConfig):  # noqa: ANN202
        s = zenoh.open(zenoh_config(cfg))
        opened.append(s)
        return s

    try:
        session(BusConfig(mode="router", listen=(ops_tls, ops_tcp), config_file=local("ops")))
        session(
            BusConfig(
                mode="router",
                listen=(cell_tcp,),
                connect=(ops_tls,),
                config_file=local("cell"),
                user=link.user,
                password=link.password,
            )
        )
        time.sleep(1.0)

        def client(ep: str, role: str):  # noqa: ANN202
            c = creds[role]
            return session(BusConfig(connect=(ep,), user=c.user, password=c.password))

        cell, orch = client(cell_tcp, "cell"), client(ops_tcp, "orchestrator")
        got_estop: list[bytes] = []
        got_state: list[bytes] = []
        cell.declare_subscriber(
            "pushpick/c/estop", lambda s: got_estop.append(s.payload.to_bytes())
        )
        orch.declare_subscriber(
            "pushpick/c/cell/state", lambda s: got_state.append(s.payload.to_bytes())
        )
        time.sleep(1.0)
        orch.put("pushpick/c/estop", b"E")
        cell.put("pushpick/c/cell/state", b"S")
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (got_estop and got_state):
            time.sleep(0.05)
        assert (got_estop, got_state) == ([b"E"], [b"S"])
        # a cell-host router with a certificate of the same CA but another name passes no data
        fake_tcp = free_endpoint()
        session(
            BusConfig(
                mode="router",
                listen=(fake_tcp,),
                connect=(ops_tls,),
                config_file=local("cell", cert="impostor"),
                user=link.user,
                password=link.password,
            )
        )
        fake_cell = client(fake_tcp, "cell")
        time.sleep(1.0)
        fake_cell.put("pushpick/c/cell/state", b"forged")
        time.sleep(1.0)
        assert got_state == [b"S"]
        # a process of the ops host cannot reach the TLS port without a certificate
        with pytest.raises(Exception, match="Unable to connect"):
            c = creds["control"]
            session(BusConfig(connect=(ops_tls,), user=c.user, password=c.password))
    finally:
        for s in reversed(opened):
            s.close()


# -- headless processes take their credentials from flags / env ------------------------------


def test_a_headless_worker_joins_with_its_password_file(secured: Secured, tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys

    pw = tmp_path / "perception.password"
    pw.write_text(secured.creds["perception"].password + "\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PUSHPICK_")}
    env["PUSHPICK_BUS_USER"] = "perception"
    worker = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "worker", "perception", "--cell", CELL,
         "--connect", secured.router, "--password-file", str(pw)],
        cwd=Path(__file__).resolve().parents[1], env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        orch = secured.bus("orchestrator")
        seen = orch.presence(alive_selector(CELL, "perception"))
        assert seen.wait_for(CELL, "perception", timeout_s=90.0), "worker never appeared"
    finally:
        worker.send_signal(signal.SIGINT)
        try:
            worker.wait(30)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait(5)


def test_a_user_without_a_password_exits_2_with_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "worker", "control", "--user", "control",
         "--connect", free_endpoint()],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "pushpick: error: bus user control has no password (bus.password_file)"
    ]


def test_every_key_of_the_protocol_is_served_or_published_by_some_role() -> None:
    """A key added to server/protocol.py without an access rule would be silently dropped by
    the router on the authenticated bus: this fails first."""
    import zenoh

    import server.protocol as p
    from server.bus_security import PERMISSIONS

    owners = {"CELL_": "cell", "PERCEPTION_": "perception", "CONTROL_": "control"}
    topics = [
        (owner, getattr(p, name))
        for name in dir(p)
        for prefix, owner in owners.items()
        if name.startswith(prefix) and isinstance(getattr(p, name), str)
    ]
    topics += [(r, p.HEALTH) for r in ("cell", "perception", "control")]
    assert len(topics) >= 14
    for owner, topic in topics:
        k = zenoh.KeyExpr(p.key("c0", owner, topic))
        allowed = [
            zenoh.KeyExpr(e) for perm in PERMISSIONS.values() for e in (*perm.publish, *perm.serve)
        ]
        assert any(a.includes(k) for a in allowed), (owner, topic)

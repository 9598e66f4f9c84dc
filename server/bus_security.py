"""Who may say what on the bus: per-role Zenoh credentials and the router's access control.

Zenoh's own mechanisms, the way rmw_zenoh's security configs use them:

- **authentication**: user/password (``transport/auth/usrpwd``). The router holds a dictionary
  file of ``user:password`` lines and refuses any session that does not present one of them;
  the password is never sent in clear (Zenoh proves it with a challenge);
- **access control** (``access_control``, ``default_permission: deny``): every role is a
  subject (its user name) with rules that allow only its own keys, per DESIGN.md's table;
- **TLS** (``transport/link/tls``, mutual) on links that leave a host: see ``server/bus_certs.py``
  and ``docker/``.

The rules are enforced by the router, so every process must talk *through* it: a process that
presents credentials joins in ``client`` mode (no listening socket of its own that could be a
side door around the router; ``server.bus.zenoh_config``).

Flows are the router's point of view: ``ingress`` is what a subject sends to the router,
``egress`` what the router delivers to it. A publisher needs ``put`` ingress, a subscriber
``declare_subscriber`` ingress and ``put`` egress, a querier ``query`` ingress and ``reply``
egress, a queryable ``declare_queryable`` and ``reply`` ingress and ``query`` egress.

``pushpick up`` calls ``ensure_credentials`` and ``write_router_config`` on first start; the
files live in the data dir beside the API key, mode 0600.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.bus import BusConfig
from server.protocol import ROOT

# The roles that hold credentials (DESIGN.md "Safety and the bus"). ``router`` is for links
# between routers (a cell host's router joining the ops host's).
BUS_ROLES = ("orchestrator", "dashboard", "control", "perception", "cell")
LINK_ROLE = "router"
CREDENTIALS_FILE = "bus_credentials.json"
USERS_FILE = "bus_users.txt"
ROUTER_CONFIG_FILE = "bus_router.json5"

_ANY = f"{ROOT}/*"  # any cell (and ``all`` for the broadcast e-stop)


@dataclass(frozen=True)
class Credentials:
    """One role's Zenoh user name and password."""

    user: str
    password: str = field(repr=False)


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` with mode 0600 (created so, never readable by others)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o600)
    tmp.replace(path)


def load_credentials(path: Path) -> dict[str, Credentials]:
    """The ``{role: Credentials}`` stored in ``path`` (``bus_credentials.json``)."""
    doc = json.loads(path.read_text())
    return {role: Credentials(v["user"], v["password"]) for role, v in doc.items()}


def role_bus_config(data_dir: Path, role: str, connect: Iterable[str]) -> BusConfig:
    """How an outside observer (a test, a bench) joins a running service's authenticated bus as
    ``role``: that role's stored credentials from ``data_dir``, connecting to ``connect``.

    An unauthenticated session is refused by the router and reaches nobody."""
    cred = load_credentials(data_dir / CREDENTIALS_FILE)[role]
    return BusConfig(connect=tuple(connect), user=cred.user, password=cred.password)


def ensure_credentials(
    data_dir: Path, roles: Iterable[str] = (*BUS_ROLES, LINK_ROLE)
) -> dict[str, Credentials]:
    """The bus credentials of ``data_dir``: read when stored, else generated and stored (0600).

    Each role's user name is the role; passwords are 32 random URL-safe characters (no ``:``,
    which separates user and password in the router's dictionary file). A role missing from
    an existing file is added."""
    path = data_dir / CREDENTIALS_FILE
    creds = load_credentials(path) if path.is_file() else {}
    missing = [r for r in roles if r not in creds]
    if missing or not path.is_file():
        for r in missing:
            creds[r] = Credentials(r, secrets.token_urlsafe(24))
        _write_private(
            path,
            json.dumps(
                {r: {"user": c.user, "password": c.password} for r, c in creds.items()}, indent=2
            )
            + "\n",
        )
    os.chmod(path, 0o600)  # an older file copied with looser permissions
    return creds


def write_users_file(path: Path, creds: Mapping[str, Credentials]) -> Path:
    """The router's usrpwd dictionary (``user:password`` a line), mode 0600."""
    _write_private(path, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    return path


# ---------------------------------------------------------------------------------------------
# Access control
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RolePermissions:
    """The key expressions one role may use, by kind of use."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()


def release_key_for(subject: str) -> str:
    """The e-stop release key a subject may query (its name is the last chunk: the cell reads
    the releaser's authenticated subject from the key, which the ACL binds to the user)."""
    return f"{_ANY}/cell/estop/release/{subject}"


def _alive(role: str) -> str:
    return f"{ROOT}/alive/*/{role}/*"


_OPERATOR_WATCH = (
    f"{_ANY}/cell/state",
    f"{_ANY}/control/**",
    f"{_ANY}/perception/**",
    f"{_ANY}/sim/**",
    f"{_ANY}/estop",
)


def _operator_query(role: str, *workers: str) -> tuple[str, ...]:
    return (
        f"{_ANY}/cell/info",
        f"{_ANY}/cell/frame",
        f"{_ANY}/cell/estop",
        release_key_for(role),
        *workers,
        f"{_ANY}/*/health",
    )


# DESIGN.md "Safety and the bus", key by key (server/protocol.py lists every key).
PERMISSIONS: dict[str, RolePermissions] = {
    "cell": RolePermissions(
        publish=(f"{_ANY}/cell/state", f"{_ANY}/cell/camera", f"{_ANY}/sim/**"),
        subscribe=(f"{_ANY}/cell/cmd", f"{_ANY}/estop"),
        serve=(
            f"{_ANY}/cell/info",
            f"{_ANY}/cell/frame",
            f"{_ANY}/cell/estop",
            f"{_ANY}/cell/estop/release/**",
            f"{_ANY}/cell/health",
        ),
        tokens=(_alive("cell"),),
    ),
    "control": RolePermissions(
        publish=(f"{_ANY}/cell/cmd", f"{_ANY}/control/**"),
        # the push loop runs on the perception worker's slider track (never on the cell)
        subscribe=(f"{_ANY}/cell/state", f"{_ANY}/perception/track", f"{_ANY}/estop"),
        query=(f"{_ANY}/cell/info", f"{_ANY}/perception/track/start"),
        serve=(f"{_ANY}/control/**",),
        tokens=(_alive("control"),),
    ),
    "perception": RolePermissions(
        publish=(f"{_ANY}/perception/**",),
        subscribe=(
            f"{_ANY}/cell/camera",
            f"{_ANY}/control/telemetry",
            f"{_ANY}/control/result",
            f"{_ANY}/estop",
        ),
        query=(f"{_ANY}/cell/info", f"{_ANY}/cell/frame"),
        serve=(f"{_ANY}/perception/**",),
        tokens=(_alive("perception"),),
    ),
    # The operator roles watch and query the same keys; the orchestrator also records the
    # commands and queries the workers, the dashboard only reads what they publish.
    "orchestrator": RolePermissions(
        publish=(f"{_ANY}/estop",),
        subscribe=(f"{_ANY}/cell/cmd", *_OPERATOR_WATCH),  # cmd: recorded into the MCAP, never sent
        query=_operator_query("orchestrator", f"{_ANY}/control/**", f"{_ANY}/perception/**"),
        tokens=(_alive("orchestrator"),),
    ),
    "dashboard": RolePermissions(
        publish=(f"{_ANY}/estop",),
        subscribe=_OPERATOR_WATCH,
        query=_operator_query("dashboard"),
        tokens=(_alive("dashboard"),),
    ),
}

_PUB_IN, _PUB_OUT = ["put", "delete"], ["declare_subscriber"]
_SUB_IN, _SUB_OUT = ["declare_subscriber"], ["put", "delete"]
_QRY_IN, _QRY_OUT = ["query"], ["reply", "declare_queryable"]
_SRV_IN, _SRV_OUT = ["declare_queryable", "reply"], ["query"]


def _rule(rid: str, messages: list[str], flow: str, keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": list(keys),
    }


def access_control(
    users: Mapping[str, str] | None = None,
    link_subject: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, each role only its keys.

    ``users`` maps a role to the user name that authenticates it (default: the role's name).
    ``link_subject`` (e.g. ``{"cert_common_names": ["router-cell-a"]}``) names the other
    routers this one links with; they may pass any ``pushpick/**`` traffic (each router
    enforces the rules for its own clients)."""
    users = dict(users or {r: r for r in PERMISSIONS})
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    everyone_watches = f"{ROOT}/alive/**"
    rules.append(
        _rule(
            "presence-watch-in",
            ["declare_liveliness_subscriber", "liveliness_query"],
            "ingress",
            [everyone_watches],
        )
    )
    rules.append(
        _rule("presence-watch-out", ["liveliness_token", "reply"], "egress", [everyone_watches])
    )
    for role, perm in PERMISSIONS.items():
        if role not in users:
            continue
        ids: list[str] = ["presence-watch-in", "presence-watch-out"]
        for kind, keys, m_in, m_out in (
            ("publish", perm.publish, _PUB_IN, _PUB_OUT),
            ("subscribe", perm.subscribe, _SUB_IN, _SUB_OUT),
            ("query", perm.query, _QRY_IN, _QRY_OUT),
            ("serve", perm.serve, _SRV_IN, _SRV_OUT),
        ):
            if not keys:
                continue
            rules.append(_rule(f"{role}-{kind}-in", m_in, "ingress", keys))
            out_keys = list(keys)
            if kind == "serve":
                # The orchestrator's health poll is one wildcard query (pushpick/*/*/health);
                # egress rules match the query's own key expression, so let it reach everyone.
                out_keys.append(f"{_ANY}/*/health")
            rules.append(_rule(f"{role}-{kind}-out", m_out, "egress", out_keys))
            ids += [f"{role}-{kind}-in", f"{role}-{kind}-out"]
        if perm.tokens:
            rules.append(_rule(f"{role}-token", ["liveliness_token"], "ingress", perm.tokens))
            ids.append(f"{role}-token")
        subjects.append({"id": role, "usernames": [users[role]]})
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    if link_subject:
        every = [
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
            "declare_liveliness_subscriber",
            "liveliness_query",
        ]
        rules.append(
            {
                "id": "router-link",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": every,
                "key_exprs": [f"{ROOT}/**"],
            }
        )
        subjects.append({"id": LINK_ROLE, **link_subject})
        policies.append({"id": LINK_ROLE, "rules": ["router-link"], "subjects": [LINK_ROLE]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(users_file: str, acl: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The security part of a router's Zenoh config: only users of ``users_file``, the ACL."""
    return {
        "transport": {"auth": {"usrpwd": {"dictionary_file": users_file}}},
        "access_control": dict(acl if acl is not None else access_control()),
    }


def write_router_config(data_dir: Path, creds: Mapping[str, Credentials]) -> Path:
    """``pushpick up``'s router config (dictionary file + ACL) in ``data_dir``, both 0600."""
    users = write_users_file(data_dir / USERS_FILE, creds)
    acl = access_control({r: c.user for r, c in creds.items() if r in PERMISSIONS})
    path = data_dir / ROUTER_CONFIG_FILE
    _write_private(path, json.dumps(router_config(str(users.resolve()), acl), indent=2) + "\n")
    return path


def write_deployment_credentials(out: Path) -> dict[str, Any]:
    """``pushpick bus credentials --out DIR``: the credentials of a multi-host deployment.

    The same files ``pushpick up`` keeps in its data dir (``bus_credentials.json``, the routers'
    ``bus_users.txt``), plus ``<role>.password`` per role for a headless process's
    ``--password-file``; all mode 0600. Existing credentials in ``out`` are kept."""
    creds = ensure_credentials(out)
    users = write_users_file(out / USERS_FILE, creds)
    files = {}
    for role, c in creds.items():
        p = out / f"{role}.password"
        _write_private(p, c.password + "\n")
        files[role] = {"user": c.user, "password_file": str(p)}
    return {"credentials": str(out / CREDENTIALS_FILE), "dictionary": str(users), "roles": files}


# ---------------------------------------------------------------------------------------------
# The multi-host router configs shipped in docker/zenoh/ (tests check the files equal these)
# ---------------------------------------------------------------------------------------------

DOCKER_CERTS = "/etc/zenoh/certs"
DOCKER_SECRETS = "/run/secrets/pushpick"
SITES = ("ops", "cell")


def site_router_config(site: str, name: str = "", peers: Iterable[str] = ()) -> dict[str, Any]:
    """The router of one host of the two-host layout (``docker/compose.yaml``).

    ``ops`` (orchestrator side): TLS with client certificates on 7447 for the cell hosts'
    routers (the only port published), plain TCP on 7448 for its own host's processes (compose
    network only). ``cell``: TCP on 7447 for the cell host's processes (compose network only),
    a TLS link to the ops router. Both: only users of the dictionary, deny by default, each role
    its own keys; the other host's router is matched by its certificate's common name (and, at
    the ops router, by the ``router`` user it authenticates as)."""
    if site not in SITES:
        raise ValueError(f"site must be one of {', '.join(SITES)}, got {site!r}")
    # ``name``: this router's certificate (its common name); ``peers``: the common names of
    # the routers it links with (the ops router lists every cell host's).
    me = name or f"router-{site}"
    others = list(peers) or ["router-cell" if site == "ops" else "router-ops"]
    tls: dict[str, Any] = {
        "root_ca_certificate": f"{DOCKER_CERTS}/ca.pem",
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    side = "listen" if site == "ops" else "connect"
    tls[f"{side}_certificate"] = f"{DOCKER_CERTS}/{me}.pem"
    tls[f"{side}_private_key"] = f"{DOCKER_CERTS}/{me}-key.pem"
    link: dict[str, Any] = {"cert_common_names": others}
    if site == "ops":
        link["usernames"] = [LINK_ROLE]
    sec = router_config(f"{DOCKER_SECRETS}/{USERS_FILE}", access_control(link_subject=link))
    sec["transport"]["link"] = {"protocols": ["tls", "tcp"], "tls": tls}
    return {
        "mode": "router",
        "listen": {
            "endpoints": ["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"]
            if site == "ops"
            else ["tcp/0.0.0.0:7447"]
        },
        "connect": {"endpoints": [] if site == "ops" else ["tls/router-ops:7447"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        **sec,
    }


def site_router_json5(site: str, name: str = "", peers: Iterable[str] = ()) -> str:
    """``site_router_config`` as the shipped file (a comment header, then plain JSON)."""
    head = [
        f"// Router of the {site} host: generated by `pushpick bus router-config --site {site}`",
        "// (server/bus_security.py); tests/test_bus_security.py checks this file equals it.",
        f"// Certificates: `pushpick bus certs --out docker/certs` -> {DOCKER_CERTS}.",
        f"// Users: `pushpick bus credentials --out docker/secrets` -> {DOCKER_SECRETS}.",
    ]
    body = json.dumps(site_router_config(site, name, peers), indent=2)
    return "\n".join(head) + "\n" + body + "\n"

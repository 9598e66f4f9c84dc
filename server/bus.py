"""Zenoh sessions and the few bus helpers every pushpick process uses.

Why these rules (``reference/platform_viser_zenoh_fastapi.md`` §2):
- sessions are opened in the process that uses them, after start-up, never at import time
  (a forked child of a process with a session hangs or silently drops everything);
- peer mode on loopback with multicast scouting off and explicit endpoints, so test processes on
  one machine never discover each other by accident; ``connect`` joins routers on other hosts;
- callbacks run on Zenoh's few dispatch threads: they only enqueue (``Inbox``), the owner's
  thread does the work and answers queries.

This module imports only zenoh, the stdlib and ``server.protocol``. Workers and cells never import
it (direction rules): their entry functions (``server.cli.processes``) open a ``Bus`` and hand it
to them.
"""

from __future__ import annotations

import json
import queue
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from pydantic import BaseModel

from server.protocol import M, decode, encode, parse_alive_key

BusMode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class BusConfig:
    """How one process joins the bus. Defaults: an isolated loopback peer."""

    mode: BusMode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    # Gossip lets peers that only know a router find each other; off for a fixed star on one host.
    gossip: bool = True
    config_file: str | None = None  # a JSON5 Zenoh config; the fields above override it
    # Zenoh user/password authentication (server/bus_security.py); empty: none. A session
    # with credentials joins as a client: the router that checks them must see all its traffic.
    user: str = ""
    password: str = field(default="", repr=False)
    # TLS for tls/ endpoints: the CA that signed the router's certificate, and this process's
    # own certificate and key (mutual TLS); empty: none.
    tls_root_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""

    def with_listen(self, *endpoints: str) -> BusConfig:
        return replace(self, listen=tuple(endpoints))

    @property
    def subject(self) -> str:
        """Who this process is on the bus: its user name, or ``unauthenticated``."""
        return self.user or "unauthenticated"


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/host:port`` endpoint on a port free right now (for tests and embedded setups)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def zenoh_config(cfg: BusConfig) -> Any:
    """The Zenoh config of ``cfg``: its file (if any), mode, endpoints, no multicast scouting."""
    import zenoh

    c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    # An authenticated session that also listened (a peer) would be a door around the router
    # that checks credentials and access rules: it joins as a client, through the router only.
    mode = "client" if cfg.user and cfg.mode == "peer" else cfg.mode
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", json.dumps(cfg.gossip))
    # Never the default all-interfaces listen: no endpoint given means loopback, ephemeral port
    # (unless a config file says where: the shipped router configs bind deliberately).
    listen = list(cfg.listen) if mode != "client" else []
    if not listen and mode != "client" and not cfg.config_file:
        listen = ["tcp/127.0.0.1:0"]
    if listen or mode == "client" or not cfg.config_file:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    if cfg.connect or not cfg.config_file:
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.user:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(cfg.user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(cfg.password))
    if cfg.tls_root_ca:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(cfg.tls_root_ca))
    if cfg.tls_cert and cfg.tls_key:
        # A router presents its certificate both to those who connect and where it connects.
        for side in ("listen", "connect") if mode == "router" else ("connect",):
            c.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(cfg.tls_cert))
            c.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(cfg.tls_key))
        c.insert_json5("transport/link/tls/enable_mtls", "true")
    return c


def open_session(cfg: BusConfig) -> Any:
    """Open a Zenoh session for this process (call it in the process that uses it)."""
    import zenoh

    return zenoh.open(zenoh_config(cfg))


# ---------------------------------------------------------------------------------------------
# Callbacks that only enqueue
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Item:
    """One thing a callback received: a sample (``query`` None) or a query to answer."""

    tag: str
    key: str
    payload: bytes
    attachment: bytes | None
    query: Any = None
    received_wall_s: float = field(default_factory=time.time)
    # Where a reply goes: the queryable's own key when it has no wildcard (a wildcard query,
    # e.g. the health poll's pushpick/*/*/health, is answered on the concrete key the
    # access rules allow this role to answer), else the query's key.
    reply_key: str = ""


class Inbox:
    """A thread-safe queue fed by Zenoh callbacks; the owner drains it on its own thread."""

    def __init__(self, maxsize: int = 0) -> None:
        self._q: queue.Queue[Item] = queue.Queue(maxsize)

    def put(self, item: Item) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            pass  # a bounded inbox drops the newest (used only for latest-wins streams)

    def get(self, timeout: float | None = None) -> Item | None:
        try:
            return (
                self._q.get(timeout=timeout)
                if timeout is None or timeout > 0
                else self._q.get_nowait()
            )
        except queue.Empty:
            return None

    def drain(self) -> Iterator[Item]:
        while True:
            item = self.get(0)
            if item is None:
                return
            yield item


def _bytes(z: Any) -> bytes | None:
    return None if z is None else z.to_bytes()


class BusError(RuntimeError):
    """A query got no usable answer (nobody serves the key, timeout, bad reply)."""


class Publisher:
    """Publishes messages on one key (JSON, optional attachment)."""

    def __init__(self, pub: Any) -> None:
        self._pub = pub

    def put(self, msg: BaseModel, attachment: bytes | None = None) -> None:
        self._pub.put(encode(msg), attachment=attachment)

    def put_raw(self, payload: bytes, header: BaseModel) -> None:
        """Bulk arrays as the payload, their JSON header (``header``) as the attachment."""
        self._pub.put(payload, attachment=encode(header))

    def undeclare(self) -> None:
        try:
            self._pub.undeclare()
        except Exception:
            pass


class Bus:
    """One process's view of the bus: an open session plus the helpers its code needs.

    Workers and cells receive a ``Bus`` from their entry function (``server.cli.processes``)
    instead of importing this module, so the direction rules hold (workers import only
    ``server.protocol``); tests may hand them any object with the same methods."""

    def __init__(self, session: Any, subject: str = "unauthenticated") -> None:
        self.session = session
        # The user name this session authenticated with (names an e-stop release's releaser).
        self.subject = subject
        self._declared: list[Any] = []
        self.subscriptions: list[str] = []  # every key expression subscribed to (health shows it)

    @classmethod
    def open(cls, cfg: BusConfig) -> Bus:
        return cls(open_session(cfg), cfg.subject)

    def zid(self) -> str:
        return str(self.session.info.zid())

    # -- callbacks only enqueue -------------------------------------------------------------
    @staticmethod
    def inbox(maxsize: int = 0) -> Inbox:
        """A new queue for ``subscribe``/``serve`` (the caller drains it on its own thread)."""
        return Inbox(maxsize)

    def subscribe(self, keyexpr: str, inbox: Inbox, tag: str) -> Any:
        """Subscriber whose callback only enqueues ``Item(tag, ...)`` into ``inbox``."""

        def cb(sample: Any) -> None:
            inbox.put(
                Item(
                    tag, str(sample.key_expr), sample.payload.to_bytes(), _bytes(sample.attachment)
                )
            )

        sub = self.session.declare_subscriber(keyexpr, cb)
        self._declared.append(sub)
        self.subscriptions.append(keyexpr)
        return sub

    def serve(self, keyexpr: str, inbox: Inbox, tag: str) -> Any:
        """Queryable whose callback only enqueues the query; answer it later with ``reply``.

        The query stays open while its ``Item`` is referenced and closes when that is dropped."""

        concrete = "*" not in keyexpr and "$" not in keyexpr

        def cb(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            asked = str(query.key_expr)
            inbox.put(
                Item(
                    tag,
                    asked,
                    payload,
                    _bytes(query.attachment),
                    query=query,
                    reply_key=keyexpr if concrete else asked,
                )
            )

        qa = self.session.declare_queryable(keyexpr, cb)
        self._declared.append(qa)
        return qa

    @staticmethod
    def reply(item: Item, msg: BaseModel, payload: bytes | None = None) -> None:
        """Answer a queued query with ``msg``, or with a raw ``payload`` and ``msg`` attached."""
        if item.query is None:
            return
        where = item.reply_key or item.key
        try:
            if payload is not None:
                item.query.reply(where, payload, attachment=encode(msg))
            else:
                item.query.reply(where, encode(msg))
        except Exception:  # the querier timed out and left: nothing to answer
            pass

    @staticmethod
    def reply_error(item: Item, text: str) -> None:
        """Answer a queued query with an error (the querier's ``BusError`` carries ``text``)."""
        if item.query is None:
            return
        try:
            item.query.reply_err(text.encode())
        except Exception:
            pass

    def publisher(self, keyexpr: str, never_drop: bool = False) -> Publisher:
        """JSON publisher; ``never_drop`` for commands, e-stop and results (blocks, not drops)."""
        import zenoh

        pub = self.session.declare_publisher(
            keyexpr,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK
            if never_drop
            else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if never_drop else zenoh.Priority.DATA,
            express=never_drop,
        )
        self._declared.append(pub)
        return Publisher(pub)

    def put(self, keyexpr: str, msg: BaseModel) -> None:
        """One-off publication (e-stop broadcast and the like)."""
        import zenoh

        self.session.put(
            keyexpr,
            encode(msg),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
        )

    # -- queries ----------------------------------------------------------------------------
    def request(
        self, keyexpr: str, msg: BaseModel | None, model: type[M], timeout_s: float = 5.0
    ) -> M:
        """Query ``keyexpr``; the first good reply decoded as ``model``, else ``BusError``."""
        payload, _ = self.request_raw(keyexpr, msg, timeout_s)
        try:
            return decode(model, payload)
        except ValueError as exc:
            raise BusError(f"bad reply on {keyexpr}: {exc}") from exc

    def request_retried(
        self, keyexpr: str, msg: BaseModel | None, model: type[M], within_s: float
    ) -> M:
        """``request`` (1 s a try) asked again every 0.1 s until ``within_s`` has passed: a peer
        that is still joining answers a later try (its liveliness token can cross two routers
        before its queryable does). The last try's ``BusError`` when none answered."""
        deadline = time.monotonic() + within_s
        while True:
            try:
                return self.request(keyexpr, msg, model, timeout_s=1.0)
            except BusError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def request_all(
        self, keyexpr: str, msg: BaseModel | None, model: type[M], timeout_s: float = 5.0
    ) -> list[M]:
        """Every decodable reply (a wildcard query, e.g. e-stop of all cells)."""
        out = []
        for payload, _ in self._get(keyexpr, msg, timeout_s):
            try:
                out.append(decode(model, payload))
            except ValueError:
                continue
        return out

    def request_raw(
        self, keyexpr: str, msg: BaseModel | None, timeout_s: float = 5.0
    ) -> tuple[bytes, bytes | None]:
        """(payload, attachment) of the first good reply to a query on ``keyexpr``."""
        errors: list[str] = []
        for got in self._get(keyexpr, msg, timeout_s, first=True, errors=errors):
            return got
        if errors:
            raise BusError(f"{keyexpr}: {errors[0]}")
        raise BusError(f"no answer on {keyexpr} within {timeout_s:g} s")

    def _get(
        self,
        keyexpr: str,
        msg: BaseModel | None,
        timeout_s: float,
        first: bool = False,
        errors: list[str] | None = None,
    ) -> Iterator[tuple[bytes, bytes | None]]:
        import zenoh

        kwargs: dict[str, Any] = {
            "timeout": timeout_s,
            "consolidation": zenoh.ConsolidationMode.NONE,
        }
        if msg is not None:
            kwargs["payload"] = encode(msg)
        for r in self.session.get(keyexpr, **kwargs):
            if r.ok is not None:
                yield r.ok.payload.to_bytes(), _bytes(r.ok.attachment)
                if first:
                    return
            elif errors is not None and r.err is not None:
                errors.append(r.err.payload.to_string())

    # -- liveliness -------------------------------------------------------------------------
    def declare_alive(self, alive_keyexpr: str) -> Any:
        """This process's liveliness token; Zenoh drops it when the process dies."""
        tok = self.session.liveliness().declare_token(alive_keyexpr)
        self._declared.append(tok)
        return tok

    def presence(self, selector: str) -> Presence:
        p = Presence(self.session, selector)
        self._declared.append(p)
        return p

    def undeclare(self, declared: Any) -> None:
        """Undeclare one subscriber/queryable/publisher/token made here (e.g. per job)."""
        try:
            self._declared.remove(declared)
        except ValueError:
            pass
        try:
            (declared.close if isinstance(declared, Presence) else declared.undeclare)()
        except Exception:
            pass

    def close(self) -> None:
        """Undeclare everything (subscribers first, known to hang a close otherwise), close."""
        for d in reversed(self._declared):
            try:
                (d.close if isinstance(d, Presence) else d.undeclare)()
            except Exception:
                pass
        self._declared.clear()
        close_session(self.session)


def close_session(session: Any, timeout_s: float = 5.0) -> bool:
    """Close a Zenoh session, waiting at most ``timeout_s``; whether it closed in time.

    Bounded because a router stopped by SIGINT did not exit within 20 s in 1 of 14 starts of
    tests/test_logs.py's router tests (none of 20 with the bound); a process past the bound
    exits without it."""

    def close() -> None:
        try:
            session.close()
        except Exception:
            pass

    closer = threading.Thread(target=close, daemon=True, name="zenoh-close")
    closer.start()
    closer.join(timeout_s)
    return not closer.is_alive()


# ---------------------------------------------------------------------------------------------
# Liveliness: presence of processes
# ---------------------------------------------------------------------------------------------


def declare_alive(session: Any, alive_keyexpr: str) -> Any:
    """Declare this process's liveliness token (dropped by Zenoh when the process dies)."""
    return session.liveliness().declare_token(alive_keyexpr)


class Presence:
    """Which processes are alive, from liveliness (history replayed, then PUT/DELETE).

    The Zenoh callback only enqueues; ``alive()`` and ``wait_*`` apply the queued changes on the
    caller's thread, so no lock is held inside a callback."""

    def __init__(self, session: Any, selector: str) -> None:
        import zenoh

        self._inbox = Inbox()
        self._alive: dict[str, tuple[str, str, str]] = {}
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._lost: list[tuple[str, str, str]] = []

        def cb(sample: Any) -> None:
            gone = sample.kind == zenoh.SampleKind.DELETE
            self._inbox.put(Item("del" if gone else "put", str(sample.key_expr), b"", None))
            with self._changed:  # wake waiters; they apply the change themselves
                self._changed.notify_all()

        self._sub = session.liveliness().declare_subscriber(selector, cb, history=True)

    def _apply(self) -> None:
        for item in self._inbox.drain():
            parsed = parse_alive_key(item.key)
            if parsed is None:
                continue
            if item.tag == "put":
                self._alive[item.key] = parsed
            elif self._alive.pop(item.key, None) is not None:
                self._lost.append(parsed)

    def alive(self, cell: str | None = None, role: str | None = None) -> list[tuple[str, str, str]]:
        """(cell, role, id) of every live process matching ``cell``/``role``."""
        with self._lock:
            self._apply()
            return sorted(
                v
                for v in self._alive.values()
                if (cell is None or v[0] == cell) and (role is None or v[1] == role)
            )

    def lost(self) -> list[tuple[str, str, str]]:
        """Processes whose token disappeared since the last call (each reported once)."""
        with self._lock:
            self._apply()
            out, self._lost = self._lost, []
            return out

    def wait_for(self, cell: str, role: str, present: bool = True, timeout_s: float = 5.0) -> bool:
        """Block until a ``role`` process of ``cell`` is (or is no longer) alive."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                self._apply()
                here = any(v[0] == cell and v[1] == role for v in self._alive.values())
                if here == present:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(min(left, 0.1))

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass

"""The durable job store: SQLite in WAL mode, one row per job plus an append-only event log.

Every state change of a job is written as an event and as the job's current state in one
transaction, so a crash between the two cannot happen. ``recover()`` runs once at start-up:
jobs that were running when the orchestrator died are ended ``failed`` with reason
``orchestrator restarted`` (a half-executed push or grasp cannot be resumed safely: the world
moved), and jobs that were still ``queued`` are handed back to be run (nothing happened to them
yet, so running them now is safe). No job and no event is ever deleted.

The store speaks JSON-able dicts and plain dataclasses; pydantic lives at the REST boundary.
One connection guarded by a lock serves every thread: SQLite serialises writers anyway, and
the job threads write a few rows a second at most.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.protocol import TERMINAL_STATES, JobState, json_safe

RESTART_REASON = "orchestrator restarted"

log = logging.getLogger(__name__)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    n           INTEGER PRIMARY KEY AUTOINCREMENT,   -- submission order
    id          TEXT NOT NULL UNIQUE,
    kind        TEXT NOT NULL,
    cell        TEXT NOT NULL,
    approval    TEXT NOT NULL,
    request     TEXT NOT NULL,                        -- the JobRequest as JSON
    state       TEXT NOT NULL,
    reason      TEXT NOT NULL DEFAULT '',
    plan        TEXT,                                 -- latest plan (JSON) or NULL
    progress    REAL NOT NULL DEFAULT 0,
    result      TEXT,                                 -- JSON or NULL
    created_at  REAL NOT NULL,
    updated_at  REAL NOT NULL,
    started_at  REAL,
    ended_at    REAL,
    idem_key    TEXT UNIQUE,
    idem_hash   TEXT
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE TABLE IF NOT EXISTS events (
    job_id   TEXT NOT NULL REFERENCES jobs(id),
    seq      INTEGER NOT NULL,                        -- 1, 2, ... per job
    ts       REAL NOT NULL,
    state    TEXT NOT NULL,
    message  TEXT NOT NULL,
    data     TEXT NOT NULL,                           -- JSON object
    PRIMARY KEY (job_id, seq)
);
"""


@dataclass(frozen=True)
class JobRecord:
    id: str
    kind: str
    cell: str
    approval: str
    request: dict[str, Any]
    state: JobState
    reason: str
    plan: dict[str, Any] | None
    progress: float
    result: dict[str, Any] | None
    created_at: float
    updated_at: float
    started_at: float | None
    ended_at: float | None

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES


@dataclass(frozen=True)
class EventRecord:
    job_id: str
    seq: int
    ts: float
    state: JobState
    message: str
    data: dict[str, Any]


class IdempotencyConflict(Exception):
    """The Idempotency-Key was used before with a different request body."""


class JobNotFound(KeyError):
    pass


def request_hash(request: dict[str, Any]) -> str:
    """Canonical hash of a request body (key order and whitespace do not matter)."""
    return hashlib.sha256(
        json.dumps(request, sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()


def _loads(s: str | None) -> Any:
    return None if s is None else json.loads(s)


def _dumps(obj: Any) -> str:
    """JSON without NaN/inf (they are not JSON; the REST layer would refuse them): null."""
    return json.dumps(json_safe(obj), allow_nan=False)


class JobStore:
    """SQLite (WAL) jobs and events; safe to call from any thread."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        # Called with the job, under the store's lock, when a job reaches its end: whatever it
        # records (the duration histogram) is there for anyone who can read the job as ended.
        self.on_end: Callable[[JobRecord], None] | None = None
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        # NORMAL in WAL mode survives a crash of the process (SIGKILL); only a power cut can
        # lose the last commits. busy_timeout covers a second process (a CLI) reading.
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA busy_timeout=5000")
        self._db.execute("PRAGMA foreign_keys=ON")
        with self._lock:
            self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def db_mode(self) -> str:
        """SQLite's journal mode (``wal``)."""
        with self._lock:
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    # -- jobs ------------------------------------------------------------------------------

    def create_job(
        self, request: dict[str, Any], idem_key: str | None = None
    ) -> tuple[JobRecord, bool]:
        """Insert a ``queued`` job for ``request`` (a JobRequest as a dict).

        With an ``idem_key`` already used for the same body, return that job and False; for a
        different body raise ``IdempotencyConflict``. The first event (``queued``) is written
        in the same transaction.
        """
        h = request_hash(request)
        now = time.time()
        job_id = uuid.uuid4().hex[:16]
        with self._lock:
            if idem_key is not None:
                row = self._db.execute(
                    "SELECT id, idem_hash FROM jobs WHERE idem_key=?", (idem_key,)
                ).fetchone()
                if row is not None:
                    if row["idem_hash"] != h:
                        raise IdempotencyConflict(idem_key)
                    return self.get(row["id"]), False
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    "INSERT INTO jobs(id, kind, cell, approval, request, state, created_at,"
                    " updated_at, idem_key, idem_hash) VALUES (?,?,?,?,?,?,?,?,?,?)",
                    (
                        job_id,
                        request["spec"]["kind"],
                        request["cell"],
                        request["approval"],
                        _dumps(request),
                        JobState.queued.value,
                        now,
                        now,
                        idem_key,
                        h,
                    ),
                )
                self._insert_event(job_id, now, JobState.queued, "job submitted", {})
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return self.get(job_id), True

    def get(self, job_id: str) -> JobRecord:
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone()
        if row is None:
            raise JobNotFound(job_id)
        return self._job(row)

    def list_jobs(
        self,
        state: str | None = None,
        kind: str | None = None,
        cell: str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> list[JobRecord]:
        """Jobs, newest first, optionally filtered."""
        where, args = [], []
        for col, val in (("state", state), ("kind", kind), ("cell", cell)):
            if val is not None:
                where.append(f"{col}=?")
                args.append(val)
        sql = "SELECT * FROM jobs" + (" WHERE " + " AND ".join(where) if where else "")
        sql += " ORDER BY n DESC LIMIT ? OFFSET ?"
        with self._lock:
            rows = self._db.execute(sql, (*args, limit, offset)).fetchall()
        return [self._job(r) for r in rows]

    def count_by(self) -> dict[tuple[str, str], int]:
        """Number of jobs per (kind, state), for the metrics."""
        with self._lock:
            rows = self._db.execute(
                "SELECT kind, state, COUNT(*) AS c FROM jobs GROUP BY kind, state"
            ).fetchall()
        return {(r["kind"], r["state"]): int(r["c"]) for r in rows}

    def transition(
        self,
        job_id: str,
        state: JobState,
        message: str,
        data: dict[str, Any] | None = None,
        *,
        reason: str | None = None,
        result: dict[str, Any] | None = None,
    ) -> EventRecord:
        """Append an event and move the job to ``state`` in one transaction.

        A job that is terminal already stays as it is (its end is final); the event is still
        logged so nothing reported late is lost, but the state column does not change.
        """
        data = data or {}
        now = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                row = self._db.execute(
                    "SELECT state, started_at FROM jobs WHERE id=?", (job_id,)
                ).fetchone()
                if row is None:
                    raise JobNotFound(job_id)
                current = JobState(row["state"])
                ev = self._insert_event(job_id, now, state, message, data)
                if current not in TERMINAL_STATES:
                    sets = ["state=?", "updated_at=?"]
                    args: list[Any] = [state.value, now]
                    if row["started_at"] is None and state != JobState.queued:
                        sets.append("started_at=?")
                        args.append(now)
                    if state in TERMINAL_STATES:
                        sets += ["ended_at=?", "reason=?"]
                        args += [now, reason if reason is not None else message]
                        if result is not None:
                            sets.append("result=?")
                            args.append(_dumps(result))
                        if state == JobState.succeeded:
                            sets.append("progress=1.0")
                    self._db.execute(
                        f"UPDATE jobs SET {', '.join(sets)} WHERE id=?", (*args, job_id)
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            if (
                self.on_end is not None
                and current not in TERMINAL_STATES
                and state in TERMINAL_STATES
            ):
                try:
                    self.on_end(self.get(job_id))
                except Exception:  # noqa: BLE001 - a metrics hook never undoes a job's end
                    log.exception("on_end hook failed for job %s", job_id)
        return ev

    def set_plan(self, job_id: str, plan: dict[str, Any]) -> None:
        with self._lock:
            self._db.execute(
                "UPDATE jobs SET plan=?, updated_at=? WHERE id=?",
                (_dumps(plan), time.time(), job_id),
            )

    def set_progress(self, job_id: str, progress: float) -> None:
        with self._lock:
            self._db.execute(
                "UPDATE jobs SET progress=?, updated_at=? WHERE id=?",
                (float(min(max(progress, 0.0), 1.0)), time.time(), job_id),
            )

    def events(self, job_id: str, after_seq: int = 0) -> list[EventRecord]:
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM events WHERE job_id=? AND seq>? ORDER BY seq", (job_id, after_seq)
            ).fetchall()
        return [self._event(r) for r in rows]

    def recover(self) -> list[str]:
        """Close out jobs left running by a previous orchestrator; return the ids still queued.

        Called once before any job thread starts, so every non-terminal, non-queued job in the
        table belonged to the dead process.
        """
        with self._lock:
            running = [
                r["id"]
                for r in self._db.execute(
                    "SELECT id FROM jobs WHERE state NOT IN (?,?,?,?,?,?) ORDER BY n",
                    (*(s.value for s in TERMINAL_STATES), JobState.queued.value),
                ).fetchall()
            ]
            queued = [
                r["id"]
                for r in self._db.execute(
                    "SELECT id FROM jobs WHERE state=? ORDER BY n", (JobState.queued.value,)
                ).fetchall()
            ]
        for job_id in running:
            self.transition(job_id, JobState.failed, RESTART_REASON, reason=RESTART_REASON)
        return queued

    # -- rows ------------------------------------------------------------------------------

    def _insert_event(
        self, job_id: str, ts: float, state: JobState, message: str, data: dict[str, Any]
    ) -> EventRecord:
        seq = int(
            self._db.execute(
                "SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE job_id=?", (job_id,)
            ).fetchone()[0]
        )
        self._db.execute(
            "INSERT INTO events(job_id, seq, ts, state, message, data) VALUES (?,?,?,?,?,?)",
            (job_id, seq, ts, state.value, message, _dumps(data)),
        )
        return EventRecord(job_id, seq, ts, state, message, json_safe(data))

    @staticmethod
    def _job(r: sqlite3.Row) -> JobRecord:
        return JobRecord(
            id=r["id"],
            kind=r["kind"],
            cell=r["cell"],
            approval=r["approval"],
            request=json.loads(r["request"]),
            state=JobState(r["state"]),
            reason=r["reason"],
            plan=_loads(r["plan"]),
            progress=float(r["progress"]),
            result=_loads(r["result"]),
            created_at=r["created_at"],
            updated_at=r["updated_at"],
            started_at=r["started_at"],
            ended_at=r["ended_at"],
        )

    @staticmethod
    def _event(r: sqlite3.Row) -> EventRecord:
        return EventRecord(
            job_id=r["job_id"],
            seq=int(r["seq"]),
            ts=r["ts"],
            state=JobState(r["state"]),
            message=r["message"],
            data=json.loads(r["data"]),
        )

"""The SQLite job store.

Transactions, idempotency, restart recovery, durability across processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import threading
from pathlib import Path

import pytest

from server.protocol import JobState
from server.store import RESTART_REASON, IdempotencyConflict, JobNotFound, JobRecord, JobStore

REQ = {
    "cell": "cell0",
    "approval": "auto",
    "spec": {"kind": "push", "object_id": "brick_0", "target": None, "waypoints_W": None},
}


def test_create_transition_and_events(tmp_path: Path) -> None:
    s = JobStore(tmp_path / "j.sqlite3")
    job, created = s.create_job(REQ)
    assert (
        created and job.state == JobState.queued and job.kind == "push" and job.started_at is None
    )
    s.transition(job.id, JobState.perceiving, "perceiving the scene")
    s.transition(job.id, JobState.planning, "planning", {"pushes_done": 0})
    s.set_plan(job.id, {"object_id": "brick_0", "cost": float("nan")})
    s.set_progress(job.id, 1.7)  # clamped
    s.transition(
        job.id, JobState.succeeded, "done", {"pushes": 1}, reason="done", result={"pushes": 1}
    )
    got = s.get(job.id)
    assert got.state == JobState.succeeded and got.reason == "done" and got.result == {"pushes": 1}
    assert got.plan == {"object_id": "brick_0", "cost": None}  # NaN is not JSON: stored as null
    assert got.progress == 1.0 and got.started_at is not None and got.ended_at is not None
    evs = s.events(job.id)
    assert [e.seq for e in evs] == [1, 2, 3, 4]
    assert [e.state for e in evs] == [
        JobState.queued,
        JobState.perceiving,
        JobState.planning,
        JobState.succeeded,
    ]
    assert [e.seq for e in s.events(job.id, after_seq=2)] == [3, 4]
    # a terminal job stays terminal; a late event is still logged
    s.transition(job.id, JobState.failed, "late")
    assert s.get(job.id).state == JobState.succeeded and len(s.events(job.id)) == 5
    with pytest.raises(JobNotFound):
        s.get("nope")
    with pytest.raises(JobNotFound):
        s.transition("nope", JobState.failed, "x")
    assert s.count_by() == {("push", "succeeded"): 1}
    assert s.db_mode() == "wal"


def test_the_end_hook_sees_each_job_end_once_and_never_undoes_it(tmp_path: Path) -> None:
    """The hook runs before anyone can read the job as ended (the /metrics duration count), once."""
    s = JobStore(tmp_path / "j.sqlite3")
    a, _ = s.create_job(REQ)
    b, _ = s.create_job(REQ)
    seen: list[tuple[str, JobState, bool]] = []

    def hook(job: JobRecord) -> None:
        seen.append((job.id, job.state, job.ended_at is not None))
        if job.id == b.id:
            raise RuntimeError("a broken metrics sink")

    s.on_end = hook
    s.transition(a.id, JobState.executing, "running")
    assert seen == []
    s.transition(a.id, JobState.succeeded, "done")
    s.transition(a.id, JobState.failed, "late")  # logged, not a second end
    s.transition(b.id, JobState.cancelled, "by operator")  # the hook raises: the end stands
    assert seen == [(a.id, JobState.succeeded, True), (b.id, JobState.cancelled, True)]
    assert s.get(b.id).state == JobState.cancelled


def test_idempotency(tmp_path: Path) -> None:
    s = JobStore(tmp_path / "j.sqlite3")
    a, c1 = s.create_job(REQ, "k1")
    b, c2 = s.create_job(dict(reversed(list(REQ.items()))), "k1")  # same body, other key order
    assert c1 and not c2 and a.id == b.id
    with pytest.raises(IdempotencyConflict):
        s.create_job({**REQ, "approval": "operator"}, "k1")
    c, c3 = s.create_job(REQ, "k2")
    assert c3 and c.id != a.id
    assert len(s.list_jobs()) == 2


def test_concurrent_submissions_lose_nothing(tmp_path: Path) -> None:
    s = JobStore(tmp_path / "j.sqlite3")
    ids: list[str] = []
    lock = threading.Lock()

    def work(i: int) -> None:
        job, _ = s.create_job({**REQ, "cell": f"cell{i % 4}"})
        for st in (JobState.perceiving, JobState.planning, JobState.executing):
            s.transition(job.id, st, st.value)
        s.transition(job.id, JobState.succeeded, "done")
        with lock:
            ids.append(job.id)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(ids)) == 20
    assert all(len(s.events(i)) == 5 for i in ids)
    assert s.count_by() == {("push", "succeeded"): 20}
    assert [j.id for j in s.list_jobs(cell="cell1")] and len(s.list_jobs(limit=5, offset=18)) == 2


def test_recover_fails_running_and_keeps_queued(tmp_path: Path) -> None:
    s = JobStore(tmp_path / "j.sqlite3")
    queued, _ = s.create_job(REQ)
    running, _ = s.create_job(REQ)
    waiting, _ = s.create_job(REQ)
    done, _ = s.create_job(REQ)
    s.transition(running.id, JobState.executing, "executing")
    s.transition(waiting.id, JobState.awaiting_approval, "awaiting approval")
    s.transition(done.id, JobState.succeeded, "done")
    s.close()
    s2 = JobStore(tmp_path / "j.sqlite3")
    assert s2.recover() == [queued.id]
    for j in (running, waiting):
        r = s2.get(j.id)
        assert r.state == JobState.failed and r.reason == RESTART_REASON
        assert s2.events(j.id)[-1].message == RESTART_REASON
    assert s2.get(done.id).state == JobState.succeeded
    assert s2.get(queued.id).state == JobState.queued
    assert s2.recover() == [queued.id]  # idempotent


def _writer(path: str, ready: mp.synchronize.Event) -> None:  # type: ignore[name-defined]
    s = JobStore(path)
    job, _ = s.create_job(REQ)
    n = 0
    while True:
        s.transition(job.id, JobState.executing, f"step {n}")
        n += 1
        if n == 50:
            ready.set()


def test_sigkill_mid_write_loses_no_committed_event(tmp_path: Path) -> None:
    """A writer killed with SIGKILL leaves a consistent database: every committed event of the
    job is there, numbered without a gap, and the job row agrees with the last event."""
    path = str(tmp_path / "j.sqlite3")
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    p = ctx.Process(target=_writer, args=(path, ready))
    p.start()
    assert ready.wait(60)
    os.kill(p.pid, signal.SIGKILL)  # type: ignore[arg-type]
    p.join(10)
    s = JobStore(path)
    (job,) = s.list_jobs()
    evs = s.events(job.id)
    assert len(evs) >= 51 and [e.seq for e in evs] == list(range(1, len(evs) + 1))
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    s.recover()
    assert s.get(job.id).state == JobState.failed

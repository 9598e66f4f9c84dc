"""Helpers of the bus, worker and multi-host tests: spawned processes on loopback."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

FAKE = "tests.fake_driver:FakeDriver"


class Procs:
    """Processes started with the spawn method; all stopped (SIGTERM, then SIGKILL) at the end."""

    def __init__(self) -> None:
        self.ctx = mp.get_context("spawn")
        self.procs: list[Any] = []

    def start(self, target: Callable[..., Any], cfg: Any) -> Any:
        p = self.ctx.Process(
            target=target, args=(cfg,), daemon=False
        )  # may have children (renderer)
        p.start()
        self.procs.append(p)
        return p

    def kill(self, p: Any) -> None:
        os.kill(p.pid, signal.SIGKILL)
        p.join(5)

    def close(self) -> None:
        for p in self.procs:
            if p.is_alive():
                p.terminate()
        for p in self.procs:
            p.join(5)
            if p.is_alive():
                p.kill()
                p.join(5)


@contextmanager
def procs() -> Iterator[Procs]:
    ps = Procs()
    try:
        yield ps
    finally:
        ps.close()


class TruthTracker:
    """A stand-in perception worker for bus tests whose cell is the fake driver (no images to
    track): it answers ``perception/track/start`` and publishes, for every ``sim/truth``
    message, a ``TrackMsg`` of the named object stamped with that cell time. Only tests may
    read the truth key; the real workers never do (tests/test_no_truth.py)."""

    def __init__(self, bus: Any, cell: str, stale_after_s: float | None = None) -> None:
        import threading

        from server.protocol import (
            PERCEPTION_TRACK,
            PERCEPTION_TRACK_START,
            key,
            sim_truth_key,
        )

        self.bus, self.cell = bus, cell
        self.stale_after_s = stale_after_s  # cell time after which it stops publishing
        self.job, self.obj, self.seq = "", "", 0
        self.inbox = bus.inbox()
        bus.serve(key(cell, "perception", PERCEPTION_TRACK_START), self.inbox, "start")
        bus.subscribe(sim_truth_key(cell), self.inbox, "truth")
        self.pub = bus.publisher(key(cell, "perception", PERCEPTION_TRACK))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from server.protocol import SimTruthMsg, TrackMsg, TrackRequest, decode

        while not self.stop.is_set():
            item = self.inbox.get(timeout=0.05)
            if item is None:
                continue
            if item.tag == "start":
                req = decode(TrackRequest, item.payload)
                self.job, self.obj, self.seq = req.job_id, req.object_id, 0
                ack = TrackMsg(
                    cell=self.cell, job_id=req.job_id, seq=0, stamp_s=0.0,
                    object_id=req.object_id, pose=req.pose, success=True,
                )  # fmt: skip
                self.bus.reply(item, ack)
                continue
            if not self.job:
                continue
            truth = decode(SimTruthMsg, item.payload)
            if self.stale_after_s is not None and truth.t_s > self.stale_after_s:
                continue
            pose = next(iter(truth.objects.values()))
            self.seq += 1
            msg = TrackMsg(
                cell=self.cell, job_id=self.job, seq=self.seq, stamp_s=truth.t_s,
                object_id=self.obj, pose=pose, quality=1.0, success=True,
            )  # fmt: skip
            self.pub.put(msg)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)

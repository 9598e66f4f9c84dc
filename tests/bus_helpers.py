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

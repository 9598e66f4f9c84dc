"""The cell's frame thread under a camera stream it cannot keep up with (a renderer slower than
the camera rate): a frame query is still answered, first, and the newest capture is the stream
frame that comes next.

Regressions: a realtime sim cell made a stream render job every period whether or not the last
one was done, so the renders piled up in its renderer and the frame queue stayed full; a scene
estimate's frame query was refused ('too many frame requests') and the estimate had no objects.
Then a capture while one frame was being produced was dropped: in lockstep the clock waits for
the controller, which waits for the frame of the current tick, so that frame never came and a
push under load stopped with "slider track lost: newest estimate 0.250 s old".
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from sim.cell import CellRuntime, CellRuntimeConfig, DriverConfig, Frame
from tests.fake_driver import FakeDriver


class SlowStreamDriver(FakeDriver):
    """Stream frames that take until ``release`` is set; counts the stream jobs made."""

    def __init__(self, config: DriverConfig) -> None:
        super().__init__(config)
        self.stream_jobs = 0
        self.release = threading.Event()
        self.produced: list[str] = []

    def stream_job(self) -> Callable[[], Frame | None]:
        self.stream_jobs += 1

        def job() -> Frame:
            self.release.wait(30.0)
            self.produced.append("stream")
            return self.frame()

        return job

    def frame_job(self) -> Callable[[], Frame | None]:
        def job() -> Frame:
            self.produced.append("query")
            return self.frame()

        return job


class Recorder:
    """The bus as the runtime's frame thread uses it: replies and published frames."""

    def __init__(self) -> None:
        self.replies: list[tuple[Any, Any]] = []
        self.errors: list[str] = []
        self.published = 0
        self.stamps: list[float] = []  # capture stamps of the published stream frames
        self.done = threading.Event()

    def reply(self, item: Any, header: Any, payload: bytes = b"") -> None:
        self.replies.append((item, header))
        self.done.set()

    def reply_error(self, item: Any, msg: str) -> None:
        self.errors.append(msg)
        self.done.set()

    def put_raw(self, payload: bytes, header: Any) -> None:
        self.published += 1
        self.stamps.append(header.stamp_s)


def last_capture(rt: CellRuntime) -> float:
    """The cell time of ``rt``'s newest camera capture."""
    assert rt.camera_period_s is not None
    return round(rt._next_frame_t - rt.camera_period_s, 9)


class Query:
    tag = "frame"
    payload = b""


def test_a_frame_query_is_served_before_a_stream_the_renderer_cannot_keep_up_with() -> None:
    driver = SlowStreamDriver(DriverConfig(cell="slow", period_s=0.05))
    bus = Recorder()
    rt = CellRuntime(driver, CellRuntimeConfig(cell="slow", clock="realtime"), bus)
    rt._camera_pub = bus  # what run() sets up: the cell/camera publisher
    assert rt.camera_period_s is not None
    periods = 10 * round(rt.camera_period_s / rt.period_s)
    for _ in range(periods):  # the clock goes on while no stream frame was produced
        rt.tick()
    # one stream frame waits, the newest; each earlier capture was replaced before it ran
    assert rt.counters["frames_dropped"] == 9
    for _ in range(6):  # a scene estimate's frame queries, as many as the cell accepts and more
        rt._handle(Query(), None, "test")
    assert len(bus.errors) == 2 and "too many frame requests" in bus.errors[0]
    stop = threading.Event()
    th = threading.Thread(target=rt._frame_loop, args=(stop,), daemon=True)
    th.start()
    try:
        assert bus.done.wait(30.0)
        driver.release.set()  # the slow stream frame may finish now
        deadline = threading.Event()
        for _ in range(300):
            if bus.published:
                break
            deadline.wait(0.1)
    finally:
        stop.set()
        th.join(10.0)
    # the queries came first, each answered with a frame; the stream frame after them
    assert driver.produced == ["query"] * 4 + ["stream"], driver.produced
    assert len(bus.replies) == 4 and bus.published == 1
    assert bus.stamps == [last_capture(rt)]  # the frame of the newest capture


def test_a_lockstep_capture_while_a_frame_is_produced_comes_next() -> None:
    driver = SlowStreamDriver(DriverConfig(cell="slow", period_s=0.05))
    bus = Recorder()
    rt = CellRuntime(driver, CellRuntimeConfig(cell="slow", clock="lockstep"), bus)
    rt._camera_pub = bus
    assert rt.camera_period_s is not None
    per_frame = round(rt.camera_period_s / rt.period_s)
    stop = threading.Event()
    th = threading.Thread(target=rt._frame_loop, args=(stop,), daemon=True)
    th.start()
    try:
        for _ in range(per_frame):  # capture A; the frame thread starts producing it (slowly)
            rt.tick()
        t_a = last_capture(rt)
        for _ in range(300):
            if driver.stream_jobs == 1 and rt._stream_next is None:
                break
            threading.Event().wait(0.01)
        assert rt._stream_next is None, "the frame thread did not take capture A"
        for _ in range(per_frame):  # capture B, the tick a lockstep controller now waits on
            rt.tick()
        t_b = last_capture(rt)
        driver.release.set()
        for _ in range(300):
            if bus.published == 2:
                break
            threading.Event().wait(0.01)
    finally:
        stop.set()
        th.join(10.0)
    assert bus.stamps == [t_a, t_b]
    assert rt.counters["frames_dropped"] == 0

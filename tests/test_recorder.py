"""The per-job MCAP recorder: JSON-schema channels, downsampled images, crash repair."""

from __future__ import annotations

import base64
import json
import multiprocessing as mp
import os
import signal
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from server.protocol import JobEvent, JobState, Pose2D, TelemetryMsg
from server.recorder import JobRecorder, is_complete, repair


def _read(path: Path) -> tuple[dict, dict[str, list[dict]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs: dict[str, list[dict]] = {}
        for _, ch, m in reader.iter_messages():
            msgs.setdefault(ch.topic, []).append(json.loads(m.data))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    return {"schemas": schemas, "meta": meta}, msgs


def _tele(i: int) -> TelemetryMsg:
    return TelemetryMsg(
        job_id="j",
        seq=i,
        t_s=0.05 * i,
        x=[0, 0, 0, 0],
        x_ref=[0, 0, 0, 0],
        u=[0.01, 0.0],
        mode="ST",
        costs={"ST": 1.0, "SL": None},
        statuses={},
        solve_ms=2.0,
        progress=0.5,
    )


def test_channels_schemas_and_images(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    rec = JobRecorder(p, {"job_id": "j", "cell": "cell0"}, max_image_width=160)
    for i in range(3):
        rec.log("/control/telemetry", _tele(i), stamp_s=0.05 * i)
    rec.log("/job/events", JobEvent(seq=1, ts=1.0, state=JobState.queued, message="", data={}))
    rgb = np.zeros((120, 200, 3), np.uint8)
    rgb[:, :100] = (255, 0, 0)  # left half red
    rec.log_image("/camera/rgb", rgb, stamp_s=12.5)
    rec.close()
    rec.log(
        "/job/events", JobEvent(seq=2, ts=2.0, state=JobState.failed, message="", data={})
    )  # after close: ignored, no error
    assert is_complete(p)
    info, msgs = _read(p)
    sch = info["schemas"]["/control/telemetry"]
    assert sch.name == "TelemetryMsg" and sch.encoding == "jsonschema"
    assert "solve_ms" in json.loads(sch.data)["properties"]
    assert [m["seq"] for m in msgs["/control/telemetry"]] == [0, 1, 2]
    assert msgs["/control/telemetry"][0]["costs"]["SL"] is None  # an infeasible family: null
    assert info["schemas"]["/job/events"].name == "JobEvent"
    assert info["schemas"]["/camera/rgb"].name == "foxglove.CompressedImage"
    img = msgs["/camera/rgb"][0]
    assert img["timestamp"] == {"sec": 12, "nsec": 500000000} and img["format"] == "jpeg"
    dec = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert dec.shape == (96, 160, 3)
    assert dec[48, 20, 2] > 200 and dec[48, 140, 2] < 50  # red (BGR) stays on the left
    assert info["meta"]["job"] == {"job_id": "j", "cell": "cell0"}


def _record_forever(path: str, ready) -> None:
    rec = JobRecorder(path, {"job_id": "k"})
    i = 0
    while True:
        rec.log("/pose", Pose2D(x=(i % 50_000) * 1e-3, y=0.0, theta=0.0))
        i += 1
        if i == 3000:
            ready.set()


def test_a_killed_writer_leaves_a_repairable_file(tmp_path: Path) -> None:
    p = tmp_path / "k.mcap"
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=_record_forever, args=(str(p), ready))
    proc.start()
    assert ready.wait(60)
    os.kill(proc.pid, signal.SIGKILL)  # type: ignore[arg-type]
    proc.join(10)
    assert not is_complete(p)
    kept = repair(p)
    assert kept >= 1000  # everything up to the last flushed chunk
    assert is_complete(p) and repair(p) == -1
    info, msgs = _read(p)
    xs = [m["x"] for m in msgs["/pose"]]
    assert xs == [(i % 50_000) * 1e-3 for i in range(len(xs))] and len(xs) == kept
    assert "repair" in info["meta"] and info["meta"]["job"] == {"job_id": "k"}


def _record_slowly(path: str, ready, t0: float) -> None:
    """A quiet job: a small message every 50 ms (a chunk would take minutes to fill); x is the
    time since t0 (a pose's coordinates are bounded on the wire)."""
    import time

    rec = JobRecorder(path, {"job_id": "s"})
    i = 0
    while True:
        rec.log("/pose", Pose2D(x=time.time() - t0, y=float(i), theta=0.0))
        i += 1
        if i == 40:
            ready.set()
        time.sleep(0.05)


def test_a_crash_loses_at_most_the_last_second(tmp_path: Path) -> None:
    import time

    p = tmp_path / "s.mcap"
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    t0 = time.time()
    proc = ctx.Process(target=_record_slowly, args=(str(p), ready, t0))
    proc.start()
    assert ready.wait(60)
    t_kill = time.time()
    os.kill(proc.pid, signal.SIGKILL)  # type: ignore[arg-type]
    proc.join(10)
    kept = repair(p)
    assert kept >= 20
    _, msgs = _read(p)
    stamps = [t0 + m["x"] for m in msgs["/pose"]]
    assert [m["y"] for m in msgs["/pose"]] == [float(i) for i in range(kept)]
    assert max(stamps) >= t_kill - 1.0, f"lost the last {t_kill - max(stamps):.2f} s"

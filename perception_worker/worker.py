"""The perception worker process: scene estimates on request, slider tracking during pushes.

Keys served: ``perception/estimate`` (``EstimateRequest`` → ``SceneEstimateMsg``, from one RGB-D
frame the worker fetches from ``cell/frame``), ``perception/health``, the liveliness token, and
``perception/track`` (``TrackMsg``): while a push runs (``control/telemetry`` arrives for a job)
the slider is tracked at the camera rate of ``CellInfo`` with ``perception_worker.tracking``.

The worker gets only images over the bus, so it uses the weight-free detectors of
``perception_worker.scene_estimate`` (no ground truth). It is handed a bus object by its entry
function and imports only ``server.protocol`` from server; callbacks only enqueue, a work thread
computes (estimates take seconds), the main thread answers health at once.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.protocol import (
    CELL_FRAME,
    CELL_INFO,
    CONTROL_RESULT,
    CONTROL_TELEMETRY,
    HEALTH,
    PERCEPTION_ESTIMATE,
    PERCEPTION_TRACK,
    CellInfo,
    EstimateRequest,
    FrameHeader,
    HealthMsg,
    Pose2D,
    Pose3D,
    SceneEstimateMsg,
    TelemetryMsg,
    TrackMsg,
    alive_key,
    decode,
    key,
    split_arrays,
)

log = logging.getLogger("pushpick.perception")

_DTYPES = {"uint8": "<u1", "uint16": "<u2", "float32": "<f4", "float64": "<f8"}


@dataclass(frozen=True)
class PerceptionWorkerSettings:
    cell: str = "cell0"
    detector: str = "auto"  # "auto": scene_estimate's weight-free default
    cell_wait_s: float = 10.0
    frame_timeout_s: float = 20.0
    track_idle_s: float = 1.0  # stop tracking this long after the last telemetry of the push
    ident: str | None = None


def pose3d_matrix(p: Pose3D) -> np.ndarray:
    """The 4×4 homogeneous transform of a wire pose (quaternion w, x, y, z)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = p.q_wxyz
    X = np.eye(4)
    X[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    X[:3, 3] = p.p
    return X


def decode_frame(payload: bytes, header: FrameHeader) -> dict[str, np.ndarray]:
    """The arrays of a ``cell/frame`` reply by encoding, plus K and X_WC.

    Encodings: ``rgb8``, ``depth_m_f32``.
    """
    out: dict[str, np.ndarray] = {
        "K": np.asarray(header.K, float),
        "X_WC": pose3d_matrix(header.X_WC),
    }
    for encoding, (a, raw) in split_arrays(payload, header).items():
        out[encoding] = np.frombuffer(raw, dtype=_DTYPES[a.dtype]).reshape(a.shape)
    return out


class PerceptionWorker:
    def __init__(self, bus: Any, settings: PerceptionWorkerSettings) -> None:
        self.bus = bus
        self.s = settings
        self.cell = settings.cell
        self.ident = settings.ident or f"perception-{os.uname().nodename}-{os.getpid()}".replace(
            "/", "_"
        )
        self._work: queue.Queue[Any] = queue.Queue()
        self._started = time.monotonic()
        self.busy = ""
        self.last_scene: SceneEstimateMsg | None = None
        self.info: CellInfo | None = None
        # tracking state (work thread only)
        self._track_job = ""
        self._track_last_wall = 0.0
        self._track_t = 0.0  # cell time of the latest telemetry of the tracked push
        self._track_next_t = 0.0
        self._tracker: Any = None
        self._track_id = ""
        self._track_seq = 0

    def frame(self) -> dict[str, np.ndarray]:
        payload, att = self.bus.request_raw(
            key(self.cell, "cell", CELL_FRAME), None, timeout_s=self.s.frame_timeout_s
        )
        if att is None:
            raise ValueError("frame reply without a header")
        header = decode(FrameHeader, att)
        return decode_frame(payload, header) | {"stamp_s": np.array(header.stamp_s)}

    def estimate(self, req: EstimateRequest) -> SceneEstimateMsg:
        from perception_worker.scene_estimate import estimate_scene
        from perception_worker.wire import scene_to_msg

        try:
            f = self.frame()
        except Exception as exc:  # noqa: BLE001 - the job fails with the reason
            return SceneEstimateMsg(
                cell=self.cell,
                stamp_s=0.0,
                objects=[],
                success=False,
                reason=f"no frame from the cell: {exc}",
            )
        est = estimate_scene(f["rgb8"], f["depth_m_f32"], f["K"], f["X_WC"])
        msg = scene_to_msg(est, self.cell, float(f["stamp_s"]), f["X_WC"])
        self.last_scene = msg
        return msg

    # -- loops -------------------------------------------------------------------------------
    def run(self, stop: Any) -> None:
        cell = self.cell
        inbox = self.bus.inbox()
        self.bus.serve(key(cell, "perception", PERCEPTION_ESTIMATE), inbox, "estimate")
        self.bus.serve(key(cell, "perception", HEALTH), inbox, "health")
        self.bus.subscribe(key(cell, "control", CONTROL_TELEMETRY), inbox, "telemetry")
        self.bus.subscribe(key(cell, "control", CONTROL_RESULT), inbox, "result")
        self.track_pub = self.bus.publisher(key(cell, "perception", PERCEPTION_TRACK))
        worker = threading.Thread(
            target=self._work_loop, args=(stop,), daemon=True, name="perception-work"
        )
        worker.start()
        self.bus.declare_alive(alive_key(cell, "perception", self.ident))
        log.info("perception worker %s serving cell %s", self.ident, cell)
        while not stop.is_set():
            item = inbox.get(timeout=0.1)
            if item is None:
                continue
            if item.tag == "health":
                self.bus.reply(
                    item,
                    HealthMsg(
                        cell=cell,
                        role="perception",
                        ident=self.ident,
                        pid=os.getpid(),
                        ok=True,
                        status="busy" if self.busy else "idle",
                        uptime_s=time.monotonic() - self._started,
                        job_id=self.busy,
                        detail={"tracking": self._track_job},
                    ),
                )
            else:
                self._work.put(item)
        worker.join(timeout=5.0)

    def _work_loop(self, stop: Any) -> None:
        while not stop.is_set():
            try:
                items = [self._work.get(timeout=0.05)]
            except queue.Empty:
                items = []
            while True:  # take everything queued: telemetry is coalesced, estimates go first
                try:
                    items.append(self._work.get_nowait())
                except queue.Empty:
                    break
            try:
                for item in items:
                    if item.tag in ("telemetry", "result"):
                        self._track_event(item)
                for item in items:
                    if item.tag == "estimate":
                        self._estimate_item(item)
                self._maybe_track()
            except Exception:  # noqa: BLE001 - never take the worker down
                log.error("perception: %s", traceback.format_exc())

    def _estimate_item(self, item: Any) -> None:
        try:
            req = decode(EstimateRequest, item.payload) if item.payload else EstimateRequest()
        except ValueError as exc:
            self.bus.reply_error(item, f"bad estimate request: {exc}")
            return
        self.busy = req.job_id or "estimate"
        try:
            self.bus.reply(item, self.estimate(req))
        finally:
            self.busy = ""

    def _track_event(self, item: Any) -> None:
        if item.tag == "result":
            self._track_job, self._tracker = "", None
            return
        try:
            t = decode(TelemetryMsg, item.payload)
        except ValueError:
            return
        if t.job_id != self._track_job:
            self._start_tracking(t)
        self._track_last_wall = time.monotonic()
        self._track_t = t.t_s

    def _start_tracking(self, t: TelemetryMsg) -> None:
        from perception_worker.tracking import SliderTracker

        self._track_job, self._tracker, self._track_seq = t.job_id, None, 0
        x, y, th = t.x[0], t.x[1], t.x[2]
        scene = self.last_scene
        best = None
        if scene is not None:
            near = [o for o in scene.objects if o.success and o.kind != "apple"]
            if near:
                best = min(near, key=lambda o: (o.X_WO.p[0] - x) ** 2 + (o.X_WO.p[1] - y) ** 2)
        if best is None:
            self.track_pub.put(
                TrackMsg(
                    cell=self.cell,
                    job_id=t.job_id,
                    seq=0,
                    stamp_s=t.t_s,
                    object_id="",
                    success=False,
                    reason="no scene estimate of the pushed object's size",
                )
            )
            return
        self._track_id = best.id
        self._tracker = SliderTracker(np.asarray(best.size_m), np.array([x, y, th]))
        if self.info is None:
            try:
                self.info = self.bus.request(
                    key(self.cell, "cell", CELL_INFO), None, CellInfo, timeout_s=2.0
                )
            except Exception:  # noqa: BLE001 - tracking waits for the next telemetry
                self._track_job = ""
                return
        self._track_next_t = t.t_s

    def _maybe_track(self) -> None:
        if not self._track_job or self._tracker is None or self.info is None:
            return
        if time.monotonic() - self._track_last_wall > self.s.track_idle_s:
            self._track_job, self._tracker = "", None
            return
        # Paced on the cell's clock (the push's telemetry): one frame per camera period of cell
        # time at most, so a lockstep cell is not asked for more frames than a camera would give.
        if self._track_t < self._track_next_t:
            return
        rate = self.info.cameras[0].rate_hz if self.info.cameras else 10.0
        self._track_next_t = self._track_t + 1.0 / rate
        f = self.frame()
        pose = self._tracker.update(f["depth_m_f32"], f["rgb8"], f["K"], f["X_WC"])
        self._track_seq += 1
        self.track_pub.put(
            TrackMsg(
                cell=self.cell,
                job_id=self._track_job,
                seq=self._track_seq,
                stamp_s=float(f["stamp_s"]),
                object_id=self._track_id,
                pose=Pose2D(x=pose.x, y=pose.y, theta=pose.theta),
                success=bool(pose.success),
                reason=pose.reason,
            )
        )

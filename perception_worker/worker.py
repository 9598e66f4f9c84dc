"""The perception worker process: scene estimates on request, slider tracking during pushes.

Keys served: ``perception/estimate`` (``EstimateRequest`` → ``SceneEstimateMsg``, from one RGB-D
frame the worker fetches from ``cell/frame``; object ids kept across estimates by
``perception_worker.association``), ``perception/track/start`` (``TrackRequest``: the control
worker names the slider it pushes and where the plan expects it), ``perception/health``, the
liveliness token, and ``perception/track`` (``TrackMsg``): while a track runs, every frame the
cell publishes on ``cell/camera`` (capture-stamped on the cell clock) is tracked with
``perception_worker.tracking.SliderTrack`` and the estimate published with its capture stamp,
its processing time, its quality and a lost flag; a lost track re-acquires from a scene
estimate of the frame. The track ends with the push's ``control/result``.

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
    CELL_CAMERA,
    CELL_FRAME,
    CONTROL_RESULT,
    HEALTH,
    PERCEPTION_ESTIMATE,
    PERCEPTION_TRACK,
    PERCEPTION_TRACK_START,
    EstimateRequest,
    ExecResultMsg,
    FrameHeader,
    HealthMsg,
    Pose2D,
    Pose3D,
    SceneEstimateMsg,
    TrackMsg,
    TrackRequest,
    alive_key,
    decode,
    key,
    process_ident,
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
        self.ident = settings.ident or process_ident("perception")
        self._work: queue.Queue[Any] = queue.Queue()
        self._started = time.monotonic()
        self.busy = ""
        self.last_scene: SceneEstimateMsg | None = None
        # tracking state (work thread only)
        self._track: Any = None  # perception_worker.tracking.SliderTrack
        self._track_job = ""
        self._track_last_wall = 0.0
        self._track_seq = 0
        self.frames_tracked = 0
        self._last_frame: Any = None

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
        from perception_worker.association import associate

        est = estimate_scene(f["rgb8"], f["depth_m_f32"], f["K"], f["X_WC"])
        msg = associate(
            self.last_scene, scene_to_msg(est, self.cell, float(f["stamp_s"]), f["X_WC"])
        )
        self.last_scene = msg
        return msg

    # -- loops -------------------------------------------------------------------------------
    def run(self, stop: Any) -> None:
        cell = self.cell
        inbox = self.bus.inbox()
        self.bus.serve(key(cell, "perception", PERCEPTION_ESTIMATE), inbox, "estimate")
        self.bus.serve(key(cell, "perception", HEALTH), inbox, "health")
        self.bus.serve(key(cell, "perception", PERCEPTION_TRACK_START), inbox, "track_start")
        self.bus.subscribe(key(cell, "control", CONTROL_RESULT), inbox, "result")
        self.bus.subscribe(key(cell, "cell", CELL_CAMERA), inbox, "camera")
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
                        detail={
                            "tracking": self._track_job,
                            "frames_tracked": self.frames_tracked,
                            "subscriptions": list(getattr(self.bus, "subscriptions", [])),
                        },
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
            while True:  # take everything queued
                try:
                    items.append(self._work.get_nowait())
                except queue.Empty:
                    break
            # Frames: only the newest matters (a late estimate is worth less than a fresh one).
            frames = [i for i in items if i.tag == "camera"]
            for item in [i for i in items if i.tag != "camera"] + frames[-1:]:
                try:
                    if item.tag == "track_start":
                        self._track_start(item)
                    elif item.tag == "result":
                        self._track_end(item)
                    elif item.tag == "camera":
                        self._track_frame(item)
                    elif item.tag == "estimate":
                        self._estimate_item(item)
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

    # -- tracking ------------------------------------------------------------------------
    def _track_start(self, item: Any) -> None:
        """``perception/track/start``: track the slider a push names, from the plan's pose."""
        from perception_worker.tracking import SliderTrack

        try:
            req = decode(TrackRequest, item.payload)
        except ValueError as exc:
            self.bus.reply_error(item, f"bad track request: {exc}")
            return
        size = req.size_m
        if size is None and self.last_scene is not None:
            near = [o for o in self.last_scene.objects if o.success and o.kind != "apple"]
            if near:
                o = min(
                    near,
                    key=lambda o: (o.X_WO.p[0] - req.pose.x) ** 2 + (o.X_WO.p[1] - req.pose.y) ** 2,
                )
                size = o.size_m
        if size is None:
            why = "no scene estimate of the pushed object's size"
            self.bus.reply(item, self._track_msg(req.job_id, req.object_id, None, False, why))
            return
        self._track = SliderTrack(
            req.object_id,
            np.asarray(size, float),
            np.array([req.pose.x, req.pose.y, req.pose.theta]),
        )
        self._track_job, self._track_seq = req.job_id, 0
        self._track_last_wall = time.monotonic()
        self.bus.reply(item, self._track_msg(req.job_id, req.object_id, req.pose, True, "started"))
        if self._last_frame is not None:  # the newest frame (lockstep: the current tick's)
            self._track_frame(self._last_frame)

    def _track_msg(
        self, job_id: str, object_id: str, pose: Pose2D | None, ok: bool, reason: str, **kw: Any
    ) -> TrackMsg:
        return TrackMsg(
            cell=self.cell,
            job_id=job_id,
            seq=self._track_seq,
            stamp_s=kw.pop("stamp_s", 0.0),
            estimate_wall_s=time.time(),
            object_id=object_id,
            pose=pose,
            success=ok,
            reason=reason,
            **kw,
        )

    def _track_end(self, item: Any) -> None:
        try:
            res = decode(ExecResultMsg, item.payload)
        except ValueError:
            return
        tr = self._track
        if tr is None or res.job_id != self._track_job:
            return
        if self.last_scene is not None and not tr.lost:
            from perception_worker.association import moved

            x, y, th = (float(v) for v in tr.tracker.pose)
            self.last_scene = moved(self.last_scene, tr.object_id, Pose2D(x=x, y=y, theta=th))
        self._track, self._track_job, self._last_frame = None, "", None

    def _track_frame(self, item: Any) -> None:
        """One published camera frame: update the track, publish the estimate with its stamps."""
        tr = self._track
        self._last_frame = item
        if tr is None:
            return
        header = decode(FrameHeader, item.attachment)
        f = decode_frame(item.payload, header)
        self._track_last_wall = time.monotonic()
        est = tr.update(f.get("depth_m_f32"), f.get("rgb8"), f["K"], f["X_WC"], header.stamp_s)
        if est.lost:
            self._reacquire(tr, f)
        self._track_seq += 1
        x, y, th = (float(v) for v in est.pose)
        self.frames_tracked += 1
        self.track_pub.put(
            self._track_msg(self._track_job, tr.object_id, Pose2D(x=x, y=y, theta=th), est.success,
                            est.reason, stamp_s=header.stamp_s, processing_s=est.seconds,
                            quality=est.quality, lost=est.lost)
        )  # fmt: skip

    def _reacquire(self, tr: Any, f: dict[str, np.ndarray]) -> None:
        """A lost track restarts from a scene estimate of the frame (weight-free detectors)."""
        from perception_worker.tracking import reacquire_from_frame

        if reacquire_from_frame(tr, f["rgb8"], f["depth_m_f32"], f["K"], f["X_WC"]):
            log.info("perception: track of %s re-acquired from a scene estimate", tr.object_id)

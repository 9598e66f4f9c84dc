"""One MCAP file per job: JSON-schema channels that Foxglove opens as they are.

Topics (one channel each; its schema is the JSON Schema of the pydantic model that travels on
the bus, so a reader can validate every message against its channel):

    /job/request           JobRequest, as submitted
    /job/events            JobEvent: every job event, from ``queued`` on, including each
                           operator decision (approve, reject, cancel) with the operator's name
    /perception/estimate   SceneEstimateMsg
    /plan/<kind>           PickPlanMsg, PushPlanMsg, GraspPlanMsg, AssemblyPlanMsg ...
    /control/telemetry     TelemetryMsg, one per MPC period
    /control/result        ExecResultMsg
    /cell/cmd              CellCommand: the commands the cell received
    <topic>/invalid        InvalidRecord: what arrived on <topic> but did not validate
    /camera/rgb            foxglove.CompressedImage, downsampled JPEG

Messages are JSON; images are shrunk to at most ``max_image_width`` pixels wide and JPEG
encoded (base64 in the JSON, as Foxglove's JSON encoding of ``bytes`` expects), so an hour of
recording stays small. The chunk in progress is written out at least every ``FLUSH_EVERY_S``
(when it fills, on the next message after that time, and by a small flusher thread when the
job is quiet), so a crash loses at most the last second; ``repair()`` rewrites a file whose
writer died before ``finish`` (no footer) into a complete one.
"""

from __future__ import annotations

import base64
import json
import math
import threading
import time
from pathlib import Path
from typing import IO, Any

from mcap.writer import Writer
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.protocol import json_safe

LIBRARY = "pushpick-recorder"
_CHUNK_BYTES = 64 * 1024
FLUSH_EVERY_S = 0.5  # a crash loses at most this much (plus a flusher wake-up) of recording

# Foxglove's well-known schema for compressed images (JSON encoding: bytes as base64).
_COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


class InvalidRecord(BaseModel):
    """Something that arrived for a topic but is not a valid message of its model."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    error: str = Field(description="why it does not validate")
    payload: dict[str, Any] = Field(description="what arrived, as JSON")


def channel_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The JSON Schema a channel of ``model`` carries: the model's own (aliases as on the wire)."""
    return model.model_json_schema(by_alias=True)


class JobRecorder:
    """Writes one job's MCAP file; thread-safe (job thread, bus callbacks' consumers)."""

    def __init__(
        self, path: str | Path, metadata: dict[str, str] | None = None, max_image_width: int = 320
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_image_width = max_image_width
        self._lock = threading.Lock()
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, chunk_size=_CHUNK_BYTES)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._closed = False
        self._unflushed_since: float | None = None  # monotonic time of the oldest unwritten message
        if metadata:
            self._writer.add_metadata("job", {k: str(v) for k, v in metadata.items()})
        self._wake = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_loop, name=f"mcap-flush-{self.path.stem}", daemon=True
        )
        self._flusher.start()

    # -- writing ---------------------------------------------------------------------------

    def log(self, topic: str, msg: BaseModel, stamp_s: float | None = None) -> None:
        """Record ``msg`` on ``topic``; the channel's schema is the model's, on first use.

        ``stamp_s`` (the message's own time, e.g. the simulated time of a telemetry period)
        becomes the publish time; the log time is the wall clock of the recording.
        """
        schema_name = type(msg).__name__
        data = msg.model_dump(mode="json", by_alias=True)
        with self._lock:
            if self._closed:
                return
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channel(topic, schema_name, channel_schema(type(msg)))
            self._write(cid, json.dumps(json_safe(data), allow_nan=False).encode(), stamp_s)

    def log_dict(
        self, topic: str, model: type[BaseModel], data: dict[str, Any], stamp_s: float | None = None
    ) -> None:
        """Record ``data`` (JSON from the bus) as ``model`` on ``topic``; when it does not
        validate, as an ``InvalidRecord`` on ``<topic>/invalid`` (nothing is dropped)."""
        try:
            msg: BaseModel = model.model_validate(data)
        except ValidationError as exc:
            err = "; ".join(
                f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                for e in exc.errors(include_url=False, include_input=False)[:3]
            )
            self.log(f"{topic}/invalid", InvalidRecord(error=err, payload=json_safe(data)), stamp_s)
            return
        self.log(topic, msg, stamp_s)

    def log_image(
        self, topic: str, rgb: Any, stamp_s: float | None = None, frame_id: str = "C"
    ) -> None:
        """Record an RGB image (H×W×3 uint8) downsampled to ``max_image_width`` and JPEG-coded."""
        import cv2
        import numpy as np

        img = np.asarray(rgb)
        if img.ndim != 3 or img.shape[2] != 3 or img.size == 0:
            raise ValueError(f"expected an H×W×3 RGB image, got shape {img.shape}")
        h, w = img.shape[:2]
        if w > self.max_image_width:
            scale = self.max_image_width / w
            img = cv2.resize(
                img, (self.max_image_width, max(1, round(h * scale))), interpolation=cv2.INTER_AREA
            )
        ok, buf = cv2.imencode(
            ".jpg",
            cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, 80],
        )
        if not ok:
            raise ValueError("JPEG encoding failed")
        t = time.time() if stamp_s is None else stamp_s
        sec = int(math.floor(t))
        msg = {
            "timestamp": {"sec": sec, "nsec": int((t - sec) * 1e9)},
            "frame_id": frame_id,
            "data": base64.b64encode(buf.tobytes()).decode(),
            "format": "jpeg",
        }
        with self._lock:
            if self._closed:
                return
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channel(topic, "foxglove.CompressedImage", _COMPRESSED_IMAGE_SCHEMA)
            self._write(cid, json.dumps(msg).encode(), stamp_s)

    def close(self) -> None:
        """Finish the file (summary, footer); further logs are ignored."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()
        self._wake.set()
        if self._flusher is not threading.current_thread():
            self._flusher.join(2.0)

    def _flush_loop(self) -> None:
        """Write out the chunk in progress of a quiet recording (no message to trigger it)."""
        while not self._wake.wait(FLUSH_EVERY_S / 4):
            with self._lock:
                if self._closed:
                    return
                self._flush_if_due()

    # -- internals (lock held) -------------------------------------------------------------

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._writer.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._schemas[schema_name] = sid
        cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = cid
        return cid

    def _write(self, cid: int, data: bytes, stamp_s: float | None) -> None:
        now = time.time_ns()
        pub = now if stamp_s is None else int(stamp_s * 1e9)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=now, data=data, publish_time=pub, sequence=seq
        )
        if self._unflushed_since is None:
            self._unflushed_since = time.monotonic()
        self._flush_if_due()

    def _flush_if_due(self) -> None:
        t = self._unflushed_since
        if t is not None and time.monotonic() - t >= FLUSH_EVERY_S:
            self._writer.flush()  # finishes the chunk in progress and flushes the file
            self._unflushed_since = None


def is_complete(path: str | Path) -> bool:
    """True when the file ends with the MCAP magic (its writer called ``finish``)."""
    from mcap.stream_reader import MAGIC_SIZE

    p = Path(path)
    if p.stat().st_size < 2 * MAGIC_SIZE:
        return False
    with open(p, "rb") as f:
        f.seek(-MAGIC_SIZE, 2)
        return f.read() == b"\x89MCAP0\r\n"


def repair(path: str | Path) -> int:
    """Rewrite an unfinished MCAP file (writer killed) as a complete one; return messages kept.

    Reads records in order until the first truncated one; a file that is complete already is
    left alone.
    """
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    p = Path(path)
    if is_complete(p):
        return -1
    kept: list[Any] = []
    try:
        for rec in StreamReader(str(p), emit_chunks=False).records:
            if isinstance(rec, Schema | Channel | Message | Metadata):
                kept.append(rec)
    except Exception:  # noqa: BLE001 - a truncated tail is what we are repairing
        pass
    tmp = p.with_suffix(".repair")
    n = 0
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=_CHUNK_BYTES)
        w.start(profile="", library=LIBRARY)
        sids: dict[int, int] = {}
        cids: dict[int, int] = {}
        for rec in kept:
            if isinstance(rec, Schema):
                sids[rec.id] = w.register_schema(
                    name=rec.name, encoding=rec.encoding, data=rec.data
                )
            elif isinstance(rec, Channel) and rec.schema_id in sids:
                cids[rec.id] = w.register_channel(
                    topic=rec.topic,
                    message_encoding=rec.message_encoding,
                    schema_id=sids[rec.schema_id],
                    metadata=dict(rec.metadata),
                )
            elif isinstance(rec, Message) and rec.channel_id in cids:
                w.add_message(
                    channel_id=cids[rec.channel_id],
                    log_time=rec.log_time,
                    data=rec.data,
                    publish_time=rec.publish_time,
                    sequence=rec.sequence,
                )
                n += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
        w.add_metadata("repair", {"reason": "writer stopped before finish", "messages": str(n)})
        w.finish()
    tmp.replace(p)
    return n

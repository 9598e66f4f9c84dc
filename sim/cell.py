"""The shared cell runtime: one ``CellDriver`` (simulated or real) behind the cell keys.

What lives here and not in a driver (DESIGN.md, "The cell contract"): the clock (``lockstep``:
one tick per accepted command, deterministic and faster than real time; ``realtime``: one tick
per wall period), command de-duplication and expiry, the watchdog, the e-stop latch, stopping
motion when the cell's control worker disappears (liveliness), and serving ``cell/info``,
``cell/state``, ``cell/cmd``, ``cell/frame``, ``cell/estop``, ``cell/estop/release``,
``cell/health`` and the liveliness token. A driver only connects, reads, applies (clipping to its
limits, saying why), stops, and (a simulator) advances its world by one period.

The runtime gets a bus object from its entry function (``server.cli.processes.run_cell``); it
never imports the orchestrator side. All bus callbacks only enqueue; one thread (``run``) does
everything, so the driver is never called concurrently.
"""

from __future__ import annotations

import importlib
import logging
import os
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from server.protocol import (
    CELL_CAMERA,
    CELL_CMD,
    CELL_ESTOP,
    CELL_ESTOP_RELEASE,
    CELL_FRAME,
    CELL_INFO,
    CELL_STATE,
    ESTOP_ALL,
    HEALTH,
    AppliedCommand,
    ArrayHeader,
    CellCommand,
    CellInfo,
    CellState,
    EstopReleaseRequest,
    EstopReply,
    EstopRequest,
    FrameHeader,
    HealthMsg,
    Pose3D,
    SimTruthMsg,
    alive_key,
    alive_selector,
    decode,
    estop_key,
    key,
    release_subject,
    sim_truth_key,
)

log = logging.getLogger("pushpick.cell")
MAX_FRAME_QUERIES = 4  # frame queries waiting at once; more are refused with a reason

# ---------------------------------------------------------------------------------------------
# The driver interface
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DriverConfig:
    """What every driver is built from; ``options`` carries driver-specific settings."""

    cell: str = "cell0"
    seed: int = 0
    period_s: float | None = None  # None: the driver's own period
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Applied:
    """What a driver did with a command: the velocity it executes, whether and why it clipped."""

    v_WP: tuple[float, float] = (0.0, 0.0)
    clipped: bool = False
    reason: str = ""
    ok: bool = True  # False: the command could not be carried out (reason says why)
    details: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Reading:
    """One read of the cell's sensors, in SI units and the world frame W."""

    p_WP: tuple[float, float, float]
    v_WP: tuple[float, float]
    contact: bool = False  # the pusher touches something (force / contact sensing)
    gripper_width_m: float = 0.0
    gripper_force_n: float = 0.0
    gripper_z_m: float = 0.0
    tactile: tuple[float, ...] = ()  # per finger (left, right): f_n, f_t x, f_t y, τ_n
    faults: tuple[str, ...] = ()
    holding: str = ""  # what the gripper holds


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame: ``rgb`` uint8 H×W×3, ``depth_m`` float32 H×W (0 = invalid)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    X_WC: np.ndarray  # 4×4
    camera: str = "wrist"


class DriverError(RuntimeError):
    """A driver could not be created or connected (unknown name, missing SDK, no device)."""


class CellDriver(ABC):
    """One cell's hardware (or simulator). Called from a single thread only."""

    name: str = "driver"
    version: str = "0"

    def __init__(self, config: DriverConfig) -> None:
        self.config = config

    @abstractmethod
    def info(self) -> CellInfo:
        """Capabilities, limits, cameras, period: must work before ``connect``. The runtime
        overrides ``cell``, ``clock`` and ``watchdog_periods`` with its own settings."""

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None: ...

    @abstractmethod
    def read(self) -> Reading: ...

    @abstractmethod
    def apply(self, cmd: CellCommand) -> Applied:
        """Execute ``cmd`` (see ``server.protocol.CommandKind``), clipped to the limits; a kind the
        driver cannot do comes back ``ok=False`` with the reason."""

    @abstractmethod
    def stop(self) -> None:
        """Stop all motion now (zero pusher velocity, hold the gripper)."""

    def advance(self, period_s: float) -> None:  # noqa: B027 - optional: hardware moves on its own
        """Advance a simulated world by ``period_s`` (one period, or a gripper command's
        ``dt_s``); a hardware driver does nothing."""

    def frame(self) -> Frame | None:
        """The latest RGB-D frame, or None when the cell has no camera."""
        return None

    def stream_job(self) -> Callable[[], Frame | None]:
        """Like ``frame_job`` for the published camera stream (``cell/camera``), which may use a
        lower-resolution camera profile than the stills; the default is ``frame_job``."""
        return self.frame_job()

    def truth(self) -> SimTruthMsg | None:
        """A simulator's ground truth for ``sim/truth`` (metrics, recordings); None for hardware."""
        return None

    def frame_job(self) -> Callable[[], Frame | None]:
        """Called on the runtime's thread; returns what produces the current frame on the frame
        thread (so a slow camera or renderer never stalls the control clock). It may use only
        what it captures now, and must not start costly work itself: a stream capture's job is
        replaced, never called, when a newer capture comes before the frame thread is free. The
        default grabs the frame right away."""
        f = self.frame()
        return lambda: f


# Drivers by name, imported lazily so a missing hardware SDK fails only when chosen.
DRIVERS: dict[str, str] = {"sim": "sim.sim_driver:SimDriver"}


def make_driver(
    name: str,
    cell: str = "cell0",
    seed: int = 0,
    period_s: float | None = None,
    options: dict[str, Any] | None = None,
) -> CellDriver:
    """Build the driver ``name`` (a key of ``DRIVERS`` or ``package.module:Class``)."""
    target = DRIVERS.get(name, name)
    if ":" not in target:
        raise DriverError(f"unknown cell driver {name!r} (known: {', '.join(sorted(DRIVERS))})")
    mod_name, _, cls_name = target.partition(":")
    try:
        cls = getattr(importlib.import_module(mod_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise DriverError(f"cell driver {name!r} cannot be loaded: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, CellDriver)):
        raise DriverError(f"{target} is not a CellDriver")
    return cls(DriverConfig(cell=cell, seed=seed, period_s=period_s, options=dict(options or {})))


# ---------------------------------------------------------------------------------------------
# The runtime
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CellRuntimeConfig:
    cell: str = "cell0"
    clock: Literal["lockstep", "realtime"] = "lockstep"
    watchdog_periods: int = 5  # realtime: stop after this many periods without a valid command
    # lockstep: stop after this wall time without one. Nothing moves between lockstep commands,
    # so this only catches a controller gone silent; it outlasts a control worker's longest
    # legitimate wait between two commands (the tick's track, 5 s): a stop inside that wait
    # dropped the command already in flight, and a lockstep sender waiting for its tick hung.
    lockstep_watchdog_s: float = 6.0
    idle_publish_s: float = 0.1  # republish the latest state this often when nothing ticks
    dedup_window: int = 4096  # how many recent command ids are remembered
    camera_rate_hz: float | None = None  # frames published on cell/camera; None: the camera's


def _pose3d(X: np.ndarray) -> Pose3D:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(X)[:3, :3]).as_quat()
    return Pose3D(
        p=[float(v) for v in np.asarray(X)[:3, 3]], q_wxyz=[float(w), float(x), float(y), float(z)]
    )


class CellRuntime:
    """Serves one driver on the bus; ``run(stop)`` blocks until ``stop`` is set."""

    def __init__(self, driver: CellDriver, cfg: CellRuntimeConfig, bus: Any) -> None:
        self.driver = driver
        self.cfg = cfg
        self.bus = bus
        base = driver.info()
        self.period_s = float(driver.config.period_s or base.period_s)
        self.info = base.model_copy(
            update={
                "cell": cfg.cell,
                "clock": cfg.clock,
                "period_s": self.period_s,
                "watchdog_periods": cfg.watchdog_periods,
            }
        )
        CellInfo.model_validate(self.info.model_dump())  # the driver's answer must be valid
        self.t_s = 0.0
        self.seq = 0
        self.estopped = False
        self.stopped_reason = ""
        self.applied: AppliedCommand | None = None
        self.moving = False
        self.periods_since_cmd = 0
        self.last_cmd_wall = time.monotonic()
        self._stopped_wall = (
            0.0  # commands received or sent (wall clock) before the last stop are void
        )
        self._seen: set[str] = set()
        self._seen_order: deque[str] = deque()
        # Frames to produce on the frame thread: queries (item, frame job, capture stamp) are
        # served before the stream. The stream holds one slot, newest capture wins: a capture
        # replaces one still waiting (that one is dropped) and waits behind one being produced,
        # so a renderer slower than the camera rate never piles up work in front of a query, and
        # the newest tick's frame always comes (a lockstep controller waits for exactly that one).
        self._frame_cv = threading.Condition()
        self._frame_queries: deque[tuple[Any, Callable[[], Frame | None], float]] = deque()
        self._stream_next: tuple[Callable[[], Frame | None], float] | None = None
        cams = self.info.cameras
        rate = cfg.camera_rate_hz or (cams[0].rate_hz if cams else 0.0)
        self.camera_period_s = 1.0 / rate if cams and rate > 0 else None
        self._next_frame_t = 0.0
        self._camera_pub: Any = None
        self._truth_pub: Any = None
        self.counters = {
            "accepted": 0,
            "duplicate": 0,
            "expired": 0,
            "invalid": 0,
            "watchdog": 0,
            "estop": 0,
            "dropped": 0,
            "frames_dropped": 0,
        }
        self._started = time.monotonic()

    # -- commands -----------------------------------------------------------------------------
    def _remember(self, cmd_id: str) -> bool:
        """False when ``cmd_id`` was seen before (a duplicate)."""
        if cmd_id in self._seen:
            return False
        self._seen.add(cmd_id)
        self._seen_order.append(cmd_id)
        if len(self._seen_order) > self.cfg.dedup_window:
            self._seen.discard(self._seen_order.popleft())
        return True

    def handle_command(self, payload: bytes, received_wall_s: float) -> float | None:
        """Validate and apply one command; the time step it asks for when accepted (lockstep
        ticks by it: one period, or the command's shorter ``dt_s``), None when ignored."""
        try:
            cmd = decode(CellCommand, payload)
        except ValueError:
            self.counters["invalid"] += 1
            return None
        if received_wall_s <= self._stopped_wall or 0.0 < cmd.sent_wall_s <= self._stopped_wall:
            # Queued, or sent, before a stop (e.g. by a worker that is gone, delivered late): a
            # stop drops them all.
            self.counters["dropped"] += 1
            return None
        if not self._remember(cmd.cmd_id):
            self.counters["duplicate"] += 1
            return None
        if cmd.valid_until_s < self.t_s - 1e-9:
            self.counters["expired"] += 1
            return None
        self.counters["accepted"] += 1
        self.periods_since_cmd = 0
        self.last_cmd_wall = time.monotonic()
        if self.estopped and cmd.kind != "hold":
            # Latched: nothing moves, but time still passes in lockstep so a sender never hangs.
            self.driver.stop()
            done = Applied((0.0, 0.0), True, "estopped", ok=False)
        else:
            done = self.driver.apply(cmd)
        self.moving = abs(done.v_WP[0]) + abs(done.v_WP[1]) > 0.0
        self.applied = AppliedCommand(
            cmd_id=cmd.cmd_id,
            kind=cmd.kind,
            v_WP=[float(done.v_WP[0]), float(done.v_WP[1])],
            clipped=done.clipped,
            ok=done.ok,
            reason=done.reason,
            details=done.details,
            received_wall_s=received_wall_s,
            sent_wall_s=cmd.sent_wall_s,
        )
        if self.moving:
            self.stopped_reason = ""
        return min(cmd.dt_s, self.period_s) if cmd.dt_s else self.period_s

    def stop_motion(self, reason: str) -> None:
        """Every stop (e-stop, watchdog, control worker lost, hold): the driver halts the
        actuator now (its queued motion flushed) and commands already queued here are dropped."""
        self._stopped_wall = time.time()
        self.driver.stop()
        if self.moving or not self.stopped_reason:
            log.warning("cell %s: motion stopped: %s", self.cfg.cell, reason)
        self.moving = False
        self.stopped_reason = reason

    def latch_estop(self, reason: str) -> None:
        if not self.estopped:
            self.counters["estop"] += 1
        self.estopped = True
        self.stop_motion(f"estop: {reason}" if reason else "estop")

    def release_estop(self, req: EstopReleaseRequest, subject: str = "") -> None:
        """Release the latch; ``subject`` is the releaser's bus user (from the release key,
        which the router's access control binds to the authenticated user)."""
        who = subject or "unauthenticated"
        log.warning(
            "cell %s: e-stop released by subject %s (source %s): %s",
            self.cfg.cell,
            who,
            req.source,
            req.reason,
            extra={"event": "estop_released", "subject": who, "source": req.source},
        )
        self.estopped = False
        self.stopped_reason = f"estop released by {who} ({req.source})"

    # -- clock --------------------------------------------------------------------------------
    def tick(self, dt: float | None = None) -> None:
        """One period (or a shorter step ``dt``): watchdog, advance the world."""
        dt = self.period_s if dt is None else dt
        self.periods_since_cmd += 1
        if (
            self.cfg.clock == "realtime"
            and self.moving
            and self.periods_since_cmd > self.cfg.watchdog_periods
        ):
            self.counters["watchdog"] += 1
            self.stop_motion(f"watchdog: no valid command for {self.cfg.watchdog_periods} periods")
        self.driver.advance(dt)
        self.t_s = round(self.t_s + dt, 9)
        self.seq += 1
        self._maybe_capture()

    def _maybe_capture(self) -> None:
        """Publish a frame when the camera period has elapsed on the cell clock (the frame is
        stamped with the tick it shows: its capture time)."""
        if self._camera_pub is None or self.camera_period_s is None:
            return
        if self.t_s + 1e-9 < self._next_frame_t:
            return
        self._next_frame_t = self.t_s + self.camera_period_s
        with self._frame_cv:
            if self._stream_next is not None:
                self.counters["frames_dropped"] += 1  # a camera drops frames; never the clock
            self._stream_next = (self.driver.stream_job(), self.t_s)
            self._frame_cv.notify()

    def publish_state(self, state_pub: Any) -> None:
        """``cell/state``, and the simulator's truth on ``sim/truth`` (a robot has none)."""
        state_pub.put(self.state())
        if self._truth_pub is not None:
            truth = self.driver.truth()
            if truth is not None:
                self._truth_pub.put(
                    truth.model_copy(update={"cell": self.cfg.cell, "t_s": self.t_s})
                )

    def state(self) -> CellState:
        r = self.driver.read()
        return CellState(
            cell=self.cfg.cell,
            seq=self.seq,
            t_s=self.t_s,
            stamp_wall_s=time.time(),
            clock=self.cfg.clock,
            applied=self.applied,
            p_WP=[float(v) for v in r.p_WP],
            v_WP=[float(v) for v in r.v_WP],
            contact=r.contact,
            gripper_width_m=r.gripper_width_m,
            gripper_force_n=r.gripper_force_n,
            gripper_z_m=r.gripper_z_m,
            tactile=[float(v) for v in r.tactile],
            holding=r.holding,
            estopped=self.estopped,
            stopped_reason=self.stopped_reason,
            faults=list(r.faults),
        )

    # -- queries ------------------------------------------------------------------------------
    def frame_reply(self, f: Frame | None, t_s: float) -> tuple[FrameHeader, bytes] | None:
        if f is None:
            return None
        rgb = np.ascontiguousarray(f.rgb, dtype=np.uint8)
        depth = np.ascontiguousarray(f.depth_m, dtype="<f4")
        arrays = [
            ArrayHeader(
                dtype="uint8",
                shape=list(rgb.shape),
                encoding="rgb8",
                stamp_s=t_s,
                frame="C",
                offset=0,
            ),
            ArrayHeader(
                dtype="float32",
                shape=list(depth.shape),
                encoding="depth_m_f32",
                stamp_s=t_s,
                frame="C",
                offset=rgb.nbytes,
            ),
        ]
        header = FrameHeader(
            cell=self.cfg.cell,
            camera=f.camera,
            stamp_s=t_s,
            K=np.asarray(f.K, dtype=float).tolist(),
            X_WC=_pose3d(f.X_WC),
            arrays=arrays,
        )
        return header, rgb.tobytes() + depth.tobytes()

    def health(self, ident: str) -> HealthMsg:
        status = "estopped" if self.estopped else ("busy" if self.moving else "idle")
        return HealthMsg(
            cell=self.cfg.cell,
            role="cell",
            ident=ident,
            pid=os.getpid(),
            ok=True,
            status=status,
            uptime_s=time.monotonic() - self._started,
            detail={
                "driver": self.info.driver,
                "clock": self.cfg.clock,
                "t_s": self.t_s,
                "seq": self.seq,
                "stopped_reason": self.stopped_reason,
                **self.counters,
            },
        )

    # -- the loop -----------------------------------------------------------------------------
    def run(self, stop: Any, ident: str | None = None) -> None:
        """Connect the driver, serve the cell keys until ``stop.is_set()``, then disconnect."""
        cell = self.cfg.cell
        ident = ident or f"cell-{os.getpid()}"
        inbox = self.bus.inbox()
        frames: threading.Thread | None = None
        self.driver.connect()
        try:
            self.bus.subscribe(key(cell, "cell", CELL_CMD), inbox, "cmd")
            self.bus.subscribe(estop_key(cell), inbox, "estop_bc")
            self.bus.subscribe(ESTOP_ALL, inbox, "estop_bc")
            for topic, tag in (
                (CELL_INFO, "info"),
                (CELL_FRAME, "frame"),
                (CELL_ESTOP, "estop"),
                (f"{CELL_ESTOP_RELEASE}/**", "release"),  # .../release/<subject>
                (HEALTH, "health"),
            ):
                self.bus.serve(key(cell, "cell", topic), inbox, tag)
            state_pub = self.bus.publisher(key(cell, "cell", CELL_STATE))
            if self.camera_period_s is not None:
                self._camera_pub = self.bus.publisher(key(cell, "cell", CELL_CAMERA))
            if self.driver.truth() is not None:
                self._truth_pub = self.bus.publisher(sim_truth_key(cell))
            controllers = self.bus.presence(alive_selector(cell, "control"))
            self.bus.declare_alive(alive_key(cell, "cell", ident))
            log.info(
                "cell %s serving driver %s (%s clock, %.3f s)",
                cell,
                self.info.driver,
                self.cfg.clock,
                self.period_s,
            )
            self.publish_state(state_pub)
            self._maybe_capture()
            frames = threading.Thread(
                target=self._frame_loop, args=(stop,), daemon=True, name="cell-frames"
            )
            frames.start()
            self._loop(stop, inbox, state_pub, controllers, ident)
        finally:
            try:
                self.driver.stop()
            finally:
                # Disconnected first: a driver may abandon a frame still being made (the sim's
                # renderer process), which the frame thread would otherwise wait out.
                self.driver.disconnect()
                if frames is not None:
                    frames.join(timeout=10.0)

    def _loop(self, stop: Any, inbox: Any, state_pub: Any, controllers: Any, ident: str) -> None:
        realtime = self.cfg.clock == "realtime"
        next_tick = time.monotonic() + self.period_s
        last_pub = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            wait = max(0.0, next_tick - now) if realtime else 0.02
            item = inbox.get(timeout=wait)
            publish = False
            if item is not None:
                publish = self._handle(item, state_pub, ident)
            if controllers.lost():
                self.stop_motion("control worker lost")
                publish = True
            now = time.monotonic()
            if realtime:
                if now >= next_tick:
                    self.tick()
                    publish = True
                    next_tick += self.period_s
                    if now - next_tick > 10 * self.period_s:  # far behind (suspended): resync
                        next_tick = now + self.period_s
            elif self.moving and now - self.last_cmd_wall > self.cfg.lockstep_watchdog_s:
                self.counters["watchdog"] += 1
                self.stop_motion(
                    f"watchdog: no valid command for {self.cfg.lockstep_watchdog_s:g} s"
                )
                publish = True
            if publish or now - last_pub > self.cfg.idle_publish_s:
                self.publish_state(state_pub)
                last_pub = now

    def _handle(self, item: Any, state_pub: Any, ident: str) -> bool:
        """Handle one queued item; True when the state changed and should be published."""
        tag = item.tag
        if tag == "cmd":
            dt = self.handle_command(item.payload, item.received_wall_s)
            if dt is not None and self.cfg.clock == "lockstep":
                self.tick(dt)
            return dt is not None
        if tag == "estop_bc":
            self.latch_estop(_estop_reason(item.payload) or "broadcast")
            return True
        if tag == "estop":
            self.latch_estop(_estop_reason(item.payload) or "requested")
            # Answer only once motion is latched off, with the state that proves it.
            state_pub.put(self.state())
            v = self.driver.read().v_WP
            self.bus.reply(
                item, EstopReply(cell=self.cfg.cell, latched=True, t_s=self.t_s, v_WP=[v[0], v[1]])
            )
            return False
        if tag == "release":
            try:
                req = decode(EstopReleaseRequest, item.payload)
            except ValueError as exc:
                self.bus.reply_error(item, f"bad e-stop release request: {exc}")
                return False
            subject = release_subject(item.key)
            if subject is None or (req.subject and req.subject != subject):
                self.bus.reply_error(
                    item,
                    f"e-stop release refused: the key {item.key} names no single subject "
                    f"matching {req.subject!r}",
                )
                return False
            self.release_estop(req, subject)
            v = self.driver.read().v_WP
            self.bus.reply(
                item,
                EstopReply(
                    cell=self.cfg.cell,
                    latched=False,
                    t_s=self.t_s,
                    v_WP=[v[0], v[1]],
                    released_by=subject or "unauthenticated",
                ),
            )
            return True
        if tag == "info":
            self.bus.reply(item, self.info)
        elif tag == "health":
            self.bus.reply(item, self.health(ident))
        elif tag == "frame":
            with self._frame_cv:
                if len(self._frame_queries) >= MAX_FRAME_QUERIES:
                    self.bus.reply_error(item, f"cell {self.cfg.cell}: too many frame requests")
                else:
                    self._frame_queries.append((item, self.driver.frame_job(), self.t_s))
                    self._frame_cv.notify()
        return False

    def _next_frame_job(
        self, timeout_s: float
    ) -> tuple[Any, Callable[[], Frame | None], float] | None:
        """The next frame to produce, queries first: (query item or None for the stream, job,
        capture stamp); None when nothing came within ``timeout_s``."""
        with self._frame_cv:
            if not self._frame_cv.wait_for(
                lambda: bool(self._frame_queries) or self._stream_next is not None, timeout_s
            ):
                return None
            if self._frame_queries:
                return self._frame_queries.popleft()
            assert self._stream_next is not None
            (job, t_s), self._stream_next = self._stream_next, None
            return None, job, t_s

    def _frame_loop(self, stop: Any) -> None:
        """Produce and send frames off the control thread (rendering takes many periods)."""
        while not stop.is_set():
            got_item = self._next_frame_job(0.1)
            if got_item is None:
                continue
            item, job, t_s = got_item
            try:
                got = self.frame_reply(job(), t_s)
            except Exception as exc:  # noqa: BLE001 - a failed frame is the querier's error, not ours
                if item is None:
                    if not stop.is_set():  # a frame abandoned at the stop is no failure
                        log.warning("cell %s: frame at %.3f s failed: %s", self.cfg.cell, t_s, exc)
                else:
                    self.bus.reply_error(item, f"frame failed: {type(exc).__name__}: {exc}")
                continue
            if item is None:
                if got is not None and not stop.is_set():
                    try:
                        self._camera_pub.put_raw(got[1], got[0])
                    except Exception as exc:  # noqa: BLE001 - the session closes under a late frame
                        log.debug("cell %s: frame not published: %s", self.cfg.cell, exc)
            elif got is None:
                self.bus.reply_error(item, f"cell {self.cfg.cell} has no camera")
            else:
                self.bus.reply(item, got[0], payload=got[1])


def _estop_reason(payload: bytes) -> str:
    """The reason an e-stop request gives; "" when it gives none or cannot be read (a stop
    that cannot be parsed still stops)."""
    try:
        return decode(EstopRequest, payload).reason if payload else ""
    except ValueError:
        return ""

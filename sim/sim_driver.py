"""The simulator as a cell driver: ``sim.world.SimWorld`` behind the ``CellDriver`` interface.

The world (scene, pusher–slider plant with its delay and noise, camera, grasp plant) is the
pick engineer's ``SimWorld``; this module only maps the cell commands onto it and its state
onto a ``Reading`` — what a robot cell measures: the pusher, contact, the gripper and tactile
readings, never an object's pose. The true scene goes out only through ``truth()`` (the
runtime publishes it on the sim-only ``sim/truth`` key). Driver options (``pushpick.toml`` /
``CellProcessConfig.options``): ``camera_scale`` (1.0 = 640 × 480, the ``cell/frame`` stills
the scene estimate reads), ``stream_scale`` (``sim.camera.STREAM_SCALE``: 0.5 = 320 × 240, the
``cell/camera`` stream the slider tracker reads: a profile a renderer on two cores sustains every
period),
``camera_rate_hz`` (default one frame per control period), ``physics`` (``"model"``, the
default, or ``"mujoco"``: the push plant of ``sim.world``) and ``support`` (MuJoCo: ``"corners"``
or ``"patch"``). Frames show the pusher rod.
The scene is the seed's section-6 layout drawn from ``seed``.

Grasping: ``grasp`` runs the world's approach-and-close check; each ``gripper`` command is one
period of the grasp force loop (``dt_s``, 2 ms by default in ``control_worker.grasp.execution``). In
a lockstep cell the world advances exactly ``dt_s`` per command; in a realtime cell the latest
command is held over the cell period (the force loop then runs at the cell's rate).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from server.protocol import (
    CameraInfo,
    CellCommand,
    CellInfo,
    CellLimits,
    Pose2D,
    Pose3D,
    SimTruthMsg,
)
from sim.camera import STREAM_SCALE, WIDTH
from sim.cell import Applied, CellDriver, DriverConfig, DriverError, Frame, Reading

TIP_Z = 0.02  # m, pusher tip height while pushing
PARKED_Z = 0.30  # m, where an unplaced pusher waits


def _X(p: Pose3D) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = p.q_wxyz
    X = np.eye(4)
    X[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    X[:3, 3] = p.p
    return X


class SimDriver(CellDriver):
    name = "sim"
    version = "1"

    def __init__(self, config: DriverConfig) -> None:
        super().__init__(config)
        from sim.scene import random_pick_scene
        from sim.world import SimWorld, SimWorldConfig

        opts = config.options
        rng = np.random.default_rng(config.seed)
        scene = random_pick_scene(rng)
        try:
            wcfg = SimWorldConfig(
                seed=config.seed,
                camera_scale=float(opts.get("camera_scale", 1.0)),
                physics=str(opts.get("physics", "model")),
                support=str(opts.get("support", "corners")),
            )
        except ValueError as exc:
            raise DriverError(f"sim driver: {exc}") from exc
        if config.period_s:
            from dataclasses import replace

            wcfg = replace(wcfg, period_s=float(config.period_s))
        self.world = SimWorld(scene, wcfg)
        self._pool: Any = None
        # A fresh frame every control period by default (the push loop's feedback), at the
        # stream's lower resolution (640 × 480 ray casting costs hundreds of ms on two cores).
        self._camera_rate_hz = float(opts.get("camera_rate_hz", 1.0 / self.world.period_s))
        self._stream_scale = float(opts.get("stream_scale", STREAM_SCALE))
        self._ticks = 0
        self._reading: Reading | None = None
        self._gripper_cmd: CellCommand | None = None
        self._holding = ""
        self._z = 0.0

    def info(self) -> CellInfo:
        w = self.world
        hx, hy = (e / 2 for e in w.scene.table_extent)
        cam = w.camera
        return CellInfo(
            cell=self.config.cell,
            driver=self.name,
            driver_version=self.version,
            clock="lockstep",
            period_s=w.period_s,
            watchdog_periods=1,
            frames=["W", "C", "G"],
            limits=CellLimits(
                workspace_min_W=[-hx, -hy],
                workspace_max_W=[hx, hy],
                max_pusher_speed_m_s=w.cfg.v_max_m_s,
                max_gripper_width_m=w.gripper.max_opening_m,
                max_grip_force_n=45.0,
            ),
            cameras=[
                CameraInfo(
                    name="wrist",
                    width=cam.width,
                    height=cam.height,
                    K=np.asarray(cam.K).tolist(),
                    encodings=["rgb8", "depth_m_f32"],
                    rate_hz=self._camera_rate_hz,
                )
            ],
            capabilities=["push", "grasp", "rgbd", "tactile"],
        )

    def truth(self) -> SimTruthMsg:
        # no w.state(): it draws the tracker noise, and truth is published at every state
        w = self.world
        p = w._p_WP
        return SimTruthMsg(
            cell=self.config.cell,
            t_s=w.t,
            objects={k: Pose2D(x=v[0], y=v[1], theta=v[2]) for k, v in w.true_poses().items()},
            sizes_m={o.id: [float(v) for v in o.size] for o in w.scene.objects},
            p_WP=None if p is None else [float(p[0]), float(p[1])],
            touching="" if w._push is None else w._push.obj,
        )

    def connect(self) -> None:
        pool = self._render_pool()  # start the renderer now, not at the first frame request
        if pool is not None:
            pool.submit(_warm_up)

    def disconnect(self) -> None:
        self.world.stop_motion()
        if self._pool is not None:
            # A frame still rendering is abandoned, not waited for (the renderer's first frame
            # includes its process start and Open3D's import: seconds). Its future then fails
            # with BrokenProcessPool. ProcessPoolExecutor has no public terminate before 3.14.
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                proc.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def read(self) -> Reading:
        # Cached between changes: the world draws the tracker's noise on every state(), and a
        # lockstep run must not depend on how often the runtime republishes an idle state.
        if self._reading is None:
            self._reading = self._read()
        return self._reading

    def _read(self) -> Reading:
        w = self.world
        st = w.state()
        p = st.p_WP
        tac: tuple[float, ...] = ()
        if st.tactile is not None:
            tac = tuple(v for r in st.tactile for v in (r.f_n, r.f_t[0], r.f_t[1], r.tau_n))
        return Reading(
            # placed: the tip at contact height; otherwise parked above the table (z = PARKED_Z)
            p_WP=(p[0], p[1], TIP_Z) if p is not None else (0.0, 0.0, PARKED_Z),
            v_WP=st.applied_v,
            contact=st.contact is not None,
            gripper_force_n=st.gripper_force_n,
            gripper_z_m=self._z,
            tactile=tac,
            faults=st.faults,
            holding=st.holding or "",
        )

    def apply(self, cmd: CellCommand) -> Applied:
        self._reading = None
        return self._apply(cmd)

    def _apply(self, cmd: CellCommand) -> Applied:
        w = self.world
        if cmd.kind == "velocity" and cmd.v_WP is not None:
            if w.state().p_WP is None:
                return Applied(ok=False, reason="the pusher is not placed")
            v, reason = w.command_pusher(cmd.v_WP)
            return Applied(v, bool(reason), reason)
        if cmd.kind == "place" and cmd.p_WP is not None:
            touched = w.place_pusher(cmd.p_WP)  # an object id, "free" or "inside <id>"
            if touched.startswith("inside"):  # a robot feels a collision, not whose it was
                return Applied((0.0, 0.0), False, "the tip collided on the way down", ok=False)
            return Applied((0.0, 0.0), False, "free" if touched == "free" else "contact")
        if cmd.kind == "retract":
            w.release_pusher()
            return Applied(reason="retracted")
        if cmd.kind == "grasp" and cmd.X_WG is not None:
            ok, why = w.begin_grasp(
                _X(cmd.X_WG), float(cmd.opening_m or 0.0), float(cmd.pre_distance_m or 0.0)
            )
            self._gripper_cmd = None
            return Applied(ok=ok, reason=why)
        if cmd.kind == "gripper":
            self._gripper_cmd = cmd
            return Applied(reason=cmd.phase)
        if cmd.kind == "release":
            self._gripper_cmd = None
            held, why, details = w.end_grasp()
            return Applied(ok=held, reason=why, details=details)
        if cmd.kind == "hold":
            w.stop_motion()
            return Applied()
        return Applied(ok=False, reason=f"incomplete {cmd.kind} command")

    def stop(self) -> None:
        self._reading = None
        self.world.stop_motion()
        self._gripper_cmd = None  # hold the grip as it is (no new motion)

    def advance(self, period_s: float) -> None:
        self._reading = None
        self._ticks += 1
        g = self._gripper_cmd
        if g is not None and g.p_WG is not None:
            from control_worker.grasp.execution import GripperCommand

            gc = GripperCommand(
                force_n=float(g.force_n or 0.0),
                p_WG=tuple(g.p_WG),  # type: ignore[arg-type]
                v_WG=tuple(g.v_WG or (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                a_WG=tuple(g.a_WG or (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                phase=g.phase,
                force=None,
            )
            dt = float(g.dt_s or period_s)
            steps = max(1, round(period_s / dt))
            for _ in range(steps):  # realtime: hold the latest command over the cell period
                self.world.command_gripper(gc, period_s / steps)
            self._z = float(g.p_WG[2])
            self.world.t += period_s
            return
        self.world.tick()

    def frame(self) -> Frame:
        return self.frame_job()()

    def frame_job(self) -> Callable[[], Frame]:
        return self._job(1.0, 1)

    def stream_job(self) -> Callable[[], Frame]:
        # stream_scale is of the 640 × 480 sensor, never finer than the stills
        return self._job(min(1.0, self._stream_scale * WIDTH / self.world.camera.width), 2)

    def _job(self, scale: float, stream: int) -> Callable[[], Frame]:
        # The scene is immutable and the camera pose copied, so the frame can be rendered
        # elsewhere; noise is seeded by the tick the frame shows (the same run, the same frames).
        c = self.world.camera
        K = np.asarray(c.K, float).copy()
        K[:2] *= scale
        p = self.world.state().p_WP
        args = (
            (K.tolist(), round(c.width * scale), round(c.height * scale), c.noise, c.z_max),
            self.world.scene,
            np.array(c.X_WC),
            [self.config.seed, stream, self._ticks],
            p,
        )
        pool = self._render_pool()
        if pool is None:
            return lambda: _render(*args)
        # submitted when called: a stream job replaced by a newer capture costs nothing
        return lambda: pool.submit(_render, *args).result(timeout=120.0)

    def _render_pool(self) -> Any:
        """A one-process pool for rendering: ray casting holds the GIL for 100+ ms stretches,
        which would stall the control clock if done in the cell process. None where a child
        process is not allowed (a daemonic parent): then the frame thread renders."""
        if self._pool is None and not mp.current_process().daemon:
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                max_workers=1,
                mp_context=mp.get_context("spawn"),
                initializer=_die_with_parent,
                initargs=(os.getpid(),),
            )
        return self._pool


_CAMERAS: dict[Any, Any] = {}  # per rendering process: cameras by their intrinsics


def _render(
    cam_spec: tuple, scene: Any, X_WC: np.ndarray, seed: list[int], p_WP: Any = None
) -> Frame:
    """Render one frame (in the rendering process, or in the frame thread), with the pusher
    rod where it is placed."""
    from sim.camera import RgbdCamera, pusher_body

    K, width, height, noise, z_max = cam_spec
    key = (tuple(map(tuple, K)), width, height, noise, z_max)
    cam = _CAMERAS.get(key)
    if cam is None:
        cam = _CAMERAS[key] = RgbdCamera(np.array(K), width, height, noise=noise, z_max=z_max)
    cam.X_WC = X_WC
    extra = () if p_WP is None else (pusher_body(p_WP),)
    f = cam.render(scene, np.random.default_rng(seed), extra)
    return Frame(
        rgb=f.rgb, depth_m=f.depth_m, K=np.asarray(f.K), X_WC=np.asarray(f.X_WC), camera="wrist"
    )


def _warm_up() -> None:
    import sim.camera  # noqa: F401 - import Open3D once, before the first frame is wanted


def _die_with_parent(parent_pid: int) -> None:
    """Pool initializer: a renderer whose cell was killed (SIGKILL: no shutdown) exits too."""
    import threading
    import time

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()

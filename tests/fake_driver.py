"""A loopback fake cell driver: a kinematic pusher tip and one box it drags while in contact,
and a gripper that can pick one fruit.

Used by the contract suite (``tests/contract``) beside the sim driver, and by the worker and
bus tests when the real world is not needed. It implements the whole ``CellDriver`` interface
and every command kind the control worker sends (``server.protocol.CommandKind``: velocity,
place, retract, hold, grasp, gripper, release) with its own clipping, so the runtime's
behaviour can be checked against a driver that is not the simulator.
"""

from __future__ import annotations

import math

import numpy as np

from server.protocol import CameraInfo, CellCommand, CellInfo, CellLimits, Pose2D, SimTruthMsg
from sim.cell import Applied, CellDriver, DriverConfig, Frame, Reading

MAX_SPEED = 0.2  # m/s
WORKSPACE = ((-0.5, -0.5), (0.5, 0.5))
BOX_HALF = 0.04  # m, the box's half side
FRUIT_W = (0.25, 0.25, 0.04)  # m, where the one fruit sits (its centre)
FRUIT_WIDTH = 0.07  # m
GRASP_TOL = 0.02  # m, the closed fingers hold the fruit when the TCP is this close to its centre
PARKED_Z = 0.30  # m, where a retracted pusher tip waits


class FakeDriver(CellDriver):
    name = "fake"
    version = "1"

    def __init__(self, config: DriverConfig) -> None:
        super().__init__(config)
        self.period = float(config.period_s or config.options.get("period_s", 0.02))
        self.connected = False
        self.p = np.array([0.0, -0.2, 0.0])
        self.v = np.zeros(2)
        self.box = np.array([0.0, 0.0, 0.0])  # x, y, θ
        self.width = 0.08
        self.force = 0.0
        self.placed = True  # the tip starts on the table (the worker and bus tests push at once)
        self.holding = ""
        self.X_WG: np.ndarray | None = None  # grasp pose while holding
        self.z = 0.0  # gripper displacement above the grasp pose (lift)
        self.fruit = np.array(FRUIT_W)

    def info(self) -> CellInfo:
        K = [[60.0, 0.0, 32.0], [0.0, 60.0, 24.0], [0.0, 0.0, 1.0]]
        return CellInfo(
            cell=self.config.cell,
            driver=self.name,
            driver_version=self.version,
            clock="lockstep",
            period_s=self.period,
            watchdog_periods=1,
            frames=["W", "C"],
            limits=CellLimits(
                workspace_min_W=list(WORKSPACE[0]),
                workspace_max_W=list(WORKSPACE[1]),
                max_pusher_speed_m_s=MAX_SPEED,
                max_gripper_width_m=0.1,
                max_grip_force_n=20.0,
            ),
            cameras=[
                CameraInfo(
                    name="wrist",
                    width=64,
                    height=48,
                    K=K,
                    encodings=["rgb8", "depth_m_f32"],
                    rate_hz=10.0,
                )
            ],
            capabilities=["push", "grasp", "rgbd", "tactile"],
        )

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def read(self) -> Reading:
        contact = self.placed and self._contact()
        f = self.force if self.holding else 0.0
        return Reading(
            p_WP=(float(self.p[0]), float(self.p[1]), float(self.p[2])),
            v_WP=(float(self.v[0]), float(self.v[1])),
            contact=contact,
            gripper_width_m=self.width,
            gripper_force_n=f,
            gripper_z_m=self.z,
            tactile=(f, 0.0, 0.0, 0.0, f, 0.0, 0.0, 0.0),
            holding=self.holding,
        )

    def truth(self) -> SimTruthMsg:
        """The box's true pose (``sim/truth``): what the test's stand-in tracker reports."""
        x, y, th = (float(v) for v in self.box)
        return SimTruthMsg(
            cell=self.config.cell, t_s=0.0, objects={"box_0": Pose2D(x=x, y=y, theta=th)},
            sizes_m={"box_0": [2 * BOX_HALF, 2 * BOX_HALF, 0.05]},
            p_WP=[float(self.p[0]), float(self.p[1])],
        )  # fmt: skip

    def _contact(self) -> bool:
        d = np.abs(self.p[:2] - self.box[:2])
        return bool(np.all(d <= BOX_HALF + 1e-3))

    def apply(self, cmd: CellCommand) -> Applied:
        if cmd.kind == "velocity" and cmd.v_WP is not None:
            if not self.placed:
                return Applied(ok=False, reason="the pusher is not placed")
            v = np.array(cmd.v_WP, dtype=float)
            speed = float(np.hypot(*v))
            clipped = speed > MAX_SPEED
            if clipped:
                v *= MAX_SPEED / speed
            self.v = v
            return Applied(
                (float(v[0]), float(v[1])),
                clipped,
                f"speed {speed:.3f} > {MAX_SPEED} m/s" if clipped else "",
            )
        if cmd.kind == "place" and cmd.p_WP is not None:
            lo, hi = np.array(WORKSPACE[0]), np.array(WORKSPACE[1])
            p = np.clip(np.array(cmd.p_WP, dtype=float), lo, hi)
            clipped = bool(np.any(p != np.array(cmd.p_WP)))
            self.p[:2], self.p[2] = p, 0.0
            self.v = np.zeros(2)
            self.placed = True
            return Applied((0.0, 0.0), clipped, "outside the workspace" if clipped else "")
        if cmd.kind == "retract":
            self.v = np.zeros(2)
            self.placed = False
            self.p[2] = PARKED_Z
            return Applied(reason="retracted")
        if cmd.kind == "grasp" and cmd.X_WG is not None:
            return self._grasp(cmd)
        if cmd.kind == "gripper":
            self.v = np.zeros(2)
            if cmd.width_m is not None:
                self.width = min(cmd.width_m, 0.1)
            if cmd.force_n is not None:
                self.force = min(cmd.force_n, 20.0)
            if cmd.p_WG is not None:
                self.z = float(cmd.p_WG[2])
                if self.holding and self.X_WG is not None:
                    self.fruit = self.X_WG[:3, 3] + np.asarray(cmd.p_WG, dtype=float)
            return Applied(reason=cmd.phase)
        if cmd.kind == "release":
            if not self.holding:
                return Applied(ok=False, reason="nothing grasped")
            held, self.holding, self.force = self.holding, "", 0.0
            self.fruit[2] = FRUIT_W[2]  # set down where the gripper took it
            return Applied(
                reason=f"released {held}", details={"placed_W": [float(v) for v in self.fruit]}
            )
        if cmd.kind == "hold":
            self.v = np.zeros(2)
            return Applied()
        return Applied(ok=False, reason=f"incomplete {cmd.kind} command")

    def _grasp(self, cmd: CellCommand) -> Applied:
        from scipy.spatial.transform import Rotation

        assert cmd.X_WG is not None
        w, x, y, z = cmd.X_WG.q_wxyz
        X = np.eye(4)
        X[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
        X[:3, 3] = cmd.X_WG.p
        if self.holding:
            return Applied(ok=False, reason=f"holding {self.holding} already")
        if float(np.linalg.norm(X[:3, 3] - self.fruit)) > GRASP_TOL:
            return Applied(ok=False, reason="missed fruit_0: the grasp pose is off its centre")
        if (cmd.opening_m or 0.0) < FRUIT_WIDTH:
            return Applied(ok=False, reason="fruit_0 is wider than the opening")
        self.holding, self.X_WG, self.z = "fruit_0", X, 0.0
        self.width = FRUIT_WIDTH
        return Applied(reason="closed on fruit_0")

    def stop(self) -> None:
        self.v = np.zeros(2)

    def advance(self, period_s: float) -> None:
        before = self._contact()
        step = self.v * period_s
        lo, hi = np.array(WORKSPACE[0]), np.array(WORKSPACE[1])
        self.p[:2] = np.clip(self.p[:2] + step, lo, hi)
        if before and self._contact():
            self.box[:2] += step  # dragged along (a kinematic stand-in for the pusher-slider plant)

    def frame(self) -> Frame:
        rgb = np.zeros((48, 64, 3), dtype=np.uint8)
        rgb[..., 1] = 128
        depth = np.full((48, 64), 0.5, dtype=np.float32)
        X_WC = np.eye(4)
        X_WC[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
        X_WC[2, 3] = 0.5
        return Frame(rgb=rgb, depth_m=depth, K=np.array(self.info().cameras[0].K), X_WC=X_WC)


def speed(v: tuple[float, float] | list[float]) -> float:
    return math.hypot(v[0], v[1])

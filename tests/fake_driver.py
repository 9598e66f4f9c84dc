"""A loopback fake cell driver: a kinematic pusher tip and one box it drags while in contact.

Used by the contract suite (``tests/contract``) beside the sim driver, and by the worker and
bus tests when the real world is not needed. It implements the whole ``CellDriver`` interface
with its own clipping so the runtime's behaviour can be checked against a driver that is not
the simulator.
"""

from __future__ import annotations

import math

import numpy as np

from server.protocol import CameraInfo, CellCommand, CellInfo, CellLimits
from sim.cell import Applied, CellDriver, DriverConfig, Frame, Reading

MAX_SPEED = 0.2  # m/s
WORKSPACE = ((-0.5, -0.5), (0.5, 0.5))
BOX_HALF = 0.04  # m, the box's half side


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
            capabilities=["push", "grasp", "rgbd"],
            objects=["box_0"],
        )

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def read(self) -> Reading:
        contact = self._contact()
        return Reading(
            p_WP=(float(self.p[0]), float(self.p[1]), float(self.p[2])),
            v_WP=(float(self.v[0]), float(self.v[1])),
            contact=contact,
            objects={"box_0": (float(self.box[0]), float(self.box[1]), float(self.box[2]))},
            gripper_width_m=self.width,
            gripper_force_n=self.force,
            tactile=(self.force, 0.0, 0.0, 0.0, self.force, 0.0, 0.0, 0.0),
            touching="box_0" if contact else "",
        )

    def _contact(self) -> bool:
        d = np.abs(self.p[:2] - self.box[:2])
        return bool(np.all(d <= BOX_HALF + 1e-3))

    def apply(self, cmd: CellCommand) -> Applied:
        if cmd.kind == "velocity" and cmd.v_WP is not None:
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
            self.p[:2] = p
            self.v = np.zeros(2)
            return Applied((0.0, 0.0), clipped, "outside the workspace" if clipped else "")
        if cmd.kind == "gripper":
            if cmd.width_m is not None:
                self.width = min(cmd.width_m, 0.1)
            if cmd.force_n is not None:
                self.force = min(cmd.force_n, 20.0)
            self.v = np.zeros(2)
            return Applied()
        self.v = np.zeros(2)  # hold
        return Applied()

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

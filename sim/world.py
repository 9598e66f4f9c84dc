"""The simulated pick cell: what a sim cell serves and what the in-process experiment drives.

``SimWorld`` owns the true scene and the clock. It renders camera frames (``sim.camera``),
moves the pusher tip, pushes the contacted brick through a per-push plant (with its own truth
for μ_p, the tracker's pose noise and the actuation delay), keeps every other object static,
detects collisions against the *true* geometry, and holds a grasped fruit in
``sim.grasp_plant``. Ground truth never leaves except through ``state()`` (for scoring).

The push plant is ``SimWorldConfig.physics``: ``"model"`` integrates the quasi-static
equations (``sim.pusher_plant``, its c = ``c_scale`` × the uniform-pressure value), ``"mujoco"``
the physics plant (``sim.mujoco_plant``: the pushed brick on its ``support`` — bottom corners
by default — with MuJoCo contact, mass and inertia; ``MuJoCoPlantParams``' table and mass).
Only the pushed brick is in MuJoCo; the other bricks and the fruit stay static, and touching
them is a collision fault on either physics (the planner's pushes must avoid them).

Collision truth: bricks are boxes; apples are their meshes (vertices tested against the other
body's box). The gripper's collision model is ``control_worker.grasp.gripper`` (the same hardware
the planner reasons about, placed at the *commanded* pose, checked against the *true* scene).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from control_worker.grasp.execution import GripperCommand
from control_worker.grasp.force import TactileReading
from control_worker.grasp.gripper import GripperModel, box_surface_points
from control_worker.grasp.selection import Obstacle, signed_distance, yaw_of
from control_worker.push.pusher_slider import rot_WS
from sim.camera import Frame, RgbdCamera
from sim.grasp_plant import Fruit, GraspPlant, GraspPlantParams
from sim.mujoco_plant import SUPPORTS, MuJoCoPlantParams, MuJoCoPusherPlant
from sim.pusher_plant import PlantParams, PusherSliderPlant, uniform_pressure_c
from sim.scene import Scene, SceneObject

PHYSICS = ("model", "mujoco")


@dataclass(frozen=True)
class SimWorldConfig:
    period_s: float = 0.05  # Table 4's T_s (the tracker's rate)
    seed: int = 0
    v_max_m_s: float = 0.05  # pusher speed limit (clipped)
    delay_periods: int = 3  # actuation delay the controller compensates (Table 4's d)
    pose_noise_xy_m: float = 0.0005  # tracker noise
    pose_noise_theta_rad: float = 0.005
    mu_p: float = 0.19  # true pusher–slider friction (Table 4)
    c_scale: float = 1.0  # true limit-surface constant / the uniform-pressure value
    contact_tol_m: float = 0.001  # a placed pusher this close to a face touches it
    camera_scale: float = 1.0  # 1 = 640 × 480 D435
    fruit_mass: tuple[float, float] = (0.1, 0.3)
    fruit_mu: tuple[float, float] = (0.6, 0.75)
    com_offset_m: tuple[float, float] = (0.0, 0.01)  # centre of mass from the fruit's centre
    pad_half_width_m: float = 0.012  # the fruit centre must pass between the pads within this
    physics: str = "model"  # the push plant: "model" (quasi-static equations) or "mujoco"
    support: str = "corners"  # mujoco: how the pushed brick rests on the table

    def __post_init__(self) -> None:
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {', '.join(PHYSICS)}, got {self.physics!r}")
        if self.support not in SUPPORTS:
            raise ValueError(f"support must be one of {', '.join(SUPPORTS)}, got {self.support!r}")
        if self.physics == "mujoco" and self.c_scale != 1.0:
            raise ValueError("c_scale is a model-plant setting (MuJoCo's c follows the support)")


@dataclass(frozen=True)
class WorldState:
    t: float
    p_WP: tuple[float, float] | None
    poses: dict[str, tuple[float, float, float]]  # true planar poses (x, y, yaw)
    tracked: dict[str, tuple[float, float, float]]  # what a tracker reports (noisy)
    contact: str | None  # id of the brick the pusher is pushing
    applied_v: tuple[float, float]
    clip_reason: str
    gripper_force_n: float
    holding: str | None
    tactile: tuple[TactileReading, TactileReading] | None
    faults: tuple[str, ...]


@dataclass
class _Push:
    obj: str
    face: int
    plant: PusherSliderPlant | MuJoCoPusherPlant


@dataclass
class _Grasp:
    obj: str
    plant: GraspPlant
    X_WG: np.ndarray
    lifted: float = 0.0


@dataclass
class _Faults:
    items: list[str] = field(default_factory=list)

    def add(self, msg: str) -> None:
        if msg not in self.items:
            self.items.append(msg)


class SimWorld:
    def __init__(self, scene: Scene, config: SimWorldConfig | None = None) -> None:
        self.cfg = config or SimWorldConfig()
        self.scene = scene
        self.period_s = self.cfg.period_s
        self.t = 0.0
        self.rng = np.random.default_rng(self.cfg.seed)
        cam = (
            RgbdCamera()
            if self.cfg.camera_scale == 1.0
            else RgbdCamera.scaled(self.cfg.camera_scale)
        )
        self.camera = cam
        self.gripper = GripperModel()
        self._p_WP: np.ndarray | None = None
        self._v = np.zeros(2)
        self._clip = ""
        self._push: _Push | None = None
        self._grasp: _Grasp | None = None
        self.faults = _Faults()
        self.removed: list[str] = []  # objects picked and placed elsewhere

    # -- sensing --------------------------------------------------------------------------------

    def camera_frame(self) -> Frame:
        return self.camera.render(self.scene, self.rng)

    def _planar(self, o: SceneObject) -> tuple[float, float, float]:
        return float(o.X_WO[0, 3]), float(o.X_WO[1, 3]), yaw_of(o.X_WO)

    def true_poses(self) -> dict[str, tuple[float, float, float]]:
        """Every object's true planar pose (x, y, yaw), drawing no noise (the sim/truth key)."""
        return {o.id: self._planar(o) for o in self.scene.objects}

    def state(self) -> WorldState:
        poses = {o.id: self._planar(o) for o in self.scene.objects}
        tracked = {}
        for k, (x, y, th) in poses.items():
            n = self.rng.normal(0.0, 1.0, 3) * [
                self.cfg.pose_noise_xy_m,
                self.cfg.pose_noise_xy_m,
                self.cfg.pose_noise_theta_rad,
            ]
            tracked[k] = (x + n[0], y + n[1], th + n[2])
        tactile = None
        if self._grasp is not None:
            tactile = self._grasp.plant.readings()[0]
        return WorldState(
            t=self.t,
            p_WP=None if self._p_WP is None else (float(self._p_WP[0]), float(self._p_WP[1])),
            poses=poses,
            tracked=tracked,
            contact=None if self._push is None else self._push.obj,
            applied_v=(float(self._v[0]), float(self._v[1])),
            clip_reason=self._clip,
            gripper_force_n=0.0 if self._grasp is None else float(self._grasp.plant.f[0]),
            holding=None if self._grasp is None else self._grasp.obj,
            tactile=tactile,
            faults=tuple(self.faults.items),
        )

    # -- pushing --------------------------------------------------------------------------------

    def place_pusher(self, p_WP) -> str:  # noqa: ANN001
        """Move the pusher tip to a start point (from above, then down); returns what it touches."""
        p = np.asarray(p_WP, float).reshape(2)
        self._p_WP = p
        self._v = np.zeros(2)
        self._push = None
        tip = np.array([[p[0], p[1], 0.02]])
        for o in self.scene.objects:
            if self._inside(o, tip, margin=-0.001):
                self.faults.add(f"pusher placed inside {o.id}")
                return f"inside {o.id}"
        best: tuple[float, str, int] | None = None
        for o in self.scene.of_kind("brick"):
            x, y, psi = self._planar(o)
            for face in range(4):
                theta = psi + face * np.pi / 2
                a, b = (o.size[0], o.size[1]) if face % 2 == 0 else (o.size[1], o.size[0])
                r = rot_WS(theta).T @ (p - np.array([x, y]))
                gap = -a / 2 - r[0]  # ≥ 0 behind the face
                if -1e-4 <= gap <= self.cfg.contact_tol_m and abs(r[1]) <= b / 2:
                    if best is None or gap < best[0]:
                        best = (gap, o.id, face)
        if best is None:
            return "free"
        _, oid, face = best
        o = self.scene[oid]
        x, y, psi = self._planar(o)
        theta = psi + face * np.pi / 2
        a, b = (o.size[0], o.size[1]) if face % 2 == 0 else (o.size[1], o.size[0])
        r = rot_WS(theta).T @ (p - np.array([x, y]))
        plant = self._push_plant(o, float(a), float(b), (x, y, theta, float(r[1])))
        self._push = _Push(oid, face, plant)
        self._p_WP = plant.pusher_W
        return oid

    def _push_plant(
        self, o: SceneObject, a: float, b: float, x0: tuple[float, float, float, float]
    ) -> PusherSliderPlant | MuJoCoPusherPlant:
        """The plant of one push of ``o``, its face a × b (a along the push), from state x0."""
        cfg = self.cfg
        seed = int(self.rng.integers(1 << 31))
        if cfg.physics == "mujoco":
            mj = MuJoCoPlantParams(
                a=a,
                b=b,
                height=float(o.size[2]),
                mu_p=cfg.mu_p,
                Ts=self.period_s,
                d=cfg.delay_periods,
                pose_noise_xy=cfg.pose_noise_xy_m,
                pose_noise_theta=cfg.pose_noise_theta_rad,
                support=cfg.support,
            )
            return MuJoCoPusherPlant(mj, x0=x0, seed=seed)
        params = PlantParams(
            a=a,
            b=b,
            mu_p=cfg.mu_p,
            Ts=self.period_s,
            d=cfg.delay_periods,
            pose_noise_xy=cfg.pose_noise_xy_m,
            pose_noise_theta=cfg.pose_noise_theta_rad,
            c=None if cfg.c_scale == 1.0 else uniform_pressure_c(a, b) * cfg.c_scale,
        )
        return PusherSliderPlant(params, x0=x0, seed=seed)

    def command_pusher(self, v_WP) -> tuple[tuple[float, float], str]:  # noqa: ANN001
        v = np.asarray(v_WP, float).reshape(2)
        reason = ""
        if not np.all(np.isfinite(v)):
            v, reason = np.zeros(2), "non-finite command refused"
        speed = float(np.hypot(*v))
        if speed > self.cfg.v_max_m_s:
            v = v * self.cfg.v_max_m_s / speed
            reason = f"speed {speed:.3f} m/s clipped to {self.cfg.v_max_m_s:.3f}"
        self._v, self._clip = v, reason
        return (float(v[0]), float(v[1])), reason

    def stop_motion(self) -> None:
        """Stop the pusher now: zero velocity and nothing left in the actuation delay line."""
        self._v = np.zeros(2)
        self._clip = "stopped"
        if self._push is not None:
            self._push.plant.halt()

    def tick(self) -> None:
        """Advance one period."""
        if self._push is not None:
            pl = self._push.plant
            pl.apply(self._v)
            pl.step()
            q = pl.true_state
            o = self.scene[self._push.obj]
            psi = float(q[2]) - self._push.face * np.pi / 2
            X = o.X_WO.copy()
            X[:2, :2] = rot_WS(psi)
            X[:2, 3] = q[:2]
            self.scene = self.scene.with_pose(o.id, X)
            self._p_WP = pl.pusher_W
            if pl.failed:
                self.faults.add(f"push of {o.id}: {pl.reason}")
            self._check_collisions(o.id)
        elif self._p_WP is not None:
            p0 = self._p_WP
            p1 = p0 + self.period_s * self._v
            self._p_WP = p1
            self._touch(p0, p1)
        self.t += self.period_s

    def _touch(self, p0: np.ndarray, p1: np.ndarray) -> None:
        """A free pusher that moved into a brick touches the face it crossed (guarded move)."""
        tip = np.array([[p1[0], p1[1], 0.02]])
        for o in self.scene.of_kind("brick"):
            if signed_distance(self._box(o), tip)[0] >= 0.0:
                continue
            x, y, psi = self._planar(o)
            for face in range(4):
                theta = psi + face * np.pi / 2
                a, b = (o.size[0], o.size[1]) if face % 2 == 0 else (o.size[1], o.size[0])
                r0 = rot_WS(theta).T @ (p0 - np.array([x, y]))
                r1 = rot_WS(theta).T @ (p1 - np.array([x, y]))
                if r0[0] <= -a / 2 + 1e-9 and r1[0] > -a / 2 and abs(r1[1]) <= b / 2:
                    s = (-a / 2 - r0[0]) / max(r1[0] - r0[0], 1e-12)
                    contact = p0 + s * (p1 - p0)
                    v = self._v
                    self.place_pusher(contact)
                    self._v = v  # the guarded move goes on pushing
                    return
            self.faults.add(f"pusher ran into {o.id} off its faces")

    def measured_slider(self) -> tuple[float, float, float] | None:
        """The pushed brick's pose as the tracker reports it (noisy), in the object's yaw."""
        if self._push is None:
            return None
        m = self._push.plant.measure()
        return float(m[0]), float(m[1]), float(m[2]) - self._push.face * np.pi / 2

    def release_pusher(self) -> None:
        self._push = None
        self._p_WP = None
        self._v = np.zeros(2)

    # -- collisions (truth) ---------------------------------------------------------------------

    @staticmethod
    def _box(o: SceneObject) -> Obstacle:
        return Obstacle(o.id, "box", np.asarray(o.X_WO), np.asarray(o.size) / 2)

    def _inside(self, o: SceneObject, pts: np.ndarray, margin: float = 0.0) -> bool:
        if o.kind == "apple":
            c = o.X_WO[:3, 3]
            r = 0.5 * float(max(o.size[0], o.size[1]))
            return bool(np.any(np.linalg.norm(pts - c, axis=1) < r + margin))
        return bool(np.any(signed_distance(self._box(o), pts) < margin))

    @staticmethod
    def _surface_W(o: SceneObject) -> np.ndarray:
        """Points on a brick's faces (corners alone miss face-to-face contact)."""
        pts = box_surface_points(np.asarray(o.size) / 2, 0.008)
        return pts @ o.X_WO[:3, :3].T + o.X_WO[:3, 3]

    def _check_collisions(self, moved: str) -> None:
        o = self.scene[moved]
        box = self._box(o)
        for other in self.scene.objects:
            if other.id == moved:
                continue
            if other.kind == "apple":
                hit = bool(np.any(signed_distance(box, other.vertices_W()) < 0.0))
            else:
                hit = bool(
                    np.any(signed_distance(self._box(other), self._surface_W(o)) < -1e-4)
                ) or bool(np.any(signed_distance(box, self._surface_W(other)) < -1e-4))
            if hit:
                self.faults.add(f"{moved} collided with {other.id}")

    def gripper_collisions(
        self, X_WG: np.ndarray, opening: float, pre_distance: float, n_path: int = 7
    ) -> list[str]:
        """Objects (and the table) the gripper hits along the approach to X_WG.

        Checked against the truth.
        """
        from control_worker.grasp.selection import approach_points_W

        pts = approach_points_W(self.gripper, X_WG, opening, pre_distance, n_path)
        hits = []
        if float(pts[:, 2].min()) < 0.0:
            hits.append("table")
        boxes = [(n, c, h) for n, c, h in self.gripper.boxes_G(opening)]
        R, p = X_WG[:3, :3], X_WG[:3, 3]
        offsets = np.linspace(pre_distance, 0.0, max(2, n_path))
        for o in self.scene.objects:
            if o.kind == "apple":
                v = o.vertices_W()
                hit = False
                for s in offsets:
                    for _, c, h in boxes:
                        X = np.eye(4)
                        X[:3, :3] = R
                        X[:3, 3] = p - s * R[:, 2] + R @ c
                        if np.any(signed_distance(Obstacle("g", "box", X, h), v) < 0.0):
                            hit = True
                            break
                    if hit:
                        break
            else:
                hit = bool(np.any(signed_distance(self._box(o), pts) < 0.0))
            if hit:
                hits.append(o.id)
        return hits

    # -- grasping -------------------------------------------------------------------------------

    def begin_grasp(
        self, X_WG: np.ndarray, opening: float, pre_distance: float
    ) -> tuple[bool, str]:
        """Approach and close around the fruit at X_WG: fails on a (true) collision or a miss."""
        hits = self.gripper_collisions(X_WG, opening, pre_distance)
        fruit = [o for o in self.scene.of_kind("apple")]
        if not fruit:
            return False, "no fruit in the world"
        tcp = X_WG[:3, 3]
        o = min(fruit, key=lambda f: float(np.linalg.norm(f.X_WO[:3, 3] - tcp)))
        blocking = [h for h in hits if h != o.id]
        if blocking:
            self.faults.add("gripper collided with " + ", ".join(blocking))
            return False, "gripper collided with " + ", ".join(blocking)
        if o.id in hits:
            self.faults.add(f"an open finger hit {o.id}")
            return (
                False,
                f"an open finger hit {o.id} (pose or size estimate off by more than the margin)",
            )
        # where the fruit centre sits between the pads (G frame)
        d_G = X_WG[:3, :3].T @ (o.X_WO[:3, 3] - tcp)
        width = float(max(o.size[0], o.size[1]))
        if width > opening:
            return False, f"{o.id} ({width * 1e3:.0f} mm) is wider than the opening"
        if (
            abs(d_G[0]) > self.cfg.pad_half_width_m
            or abs(d_G[2]) > self.cfg.pad_half_width_m + 0.01
        ):
            return (
                False,
                f"missed {o.id}: its centre is {np.round(d_G * 1e3, 1).tolist()} mm off the pads",
            )
        com = self.rng.uniform(*self.cfg.com_offset_m)
        ang = self.rng.uniform(0, 2 * np.pi)
        r_off = (float(d_G[0] + com * np.cos(ang)), float(d_G[2] + com * np.sin(ang)))
        f = Fruit(
            mass=float(self.rng.uniform(*self.cfg.fruit_mass)),
            mu=float(self.rng.uniform(*self.cfg.fruit_mu)),
            k_a=float(self.rng.uniform(0.0032, 0.0038)),
            r_off=r_off,
            radius=0.5 * width,
        )
        self._grasp = _Grasp(
            o.id,
            GraspPlant(
                [f], GraspPlantParams(), np.random.default_rng(int(self.rng.integers(1 << 31)))
            ),
            X_WG,
        )
        return True, f"closed on {o.id}"

    def tactile(self) -> tuple[TactileReading, TactileReading]:
        if self._grasp is None:
            z = TactileReading(0.0, (0.0, 0.0), 0.0)
            return z, z
        return self._grasp.plant.readings()[0]

    def command_gripper(self, cmd: GripperCommand, dt: float) -> None:
        """Apply one grasp-controller period: grip force and the gripper's motion."""
        g = self._grasp
        if g is None:
            return
        R = g.X_WG[:3, :3]
        a = np.asarray(cmd.a_WG, float)
        a_pad = np.array([[a @ R[:, 0], a @ R[:, 2]]])
        g_pad = np.array([np.array([0, 0, -9.81]) @ R[:, 0], np.array([0, 0, -9.81]) @ R[:, 2]])
        lift = float(cmd.p_WG[2])
        if cmd.phase == "place":
            lift = max(lift, g.plant.p.liftoff_m)
        g.plant.advance(dt, np.array([cmd.force_n]), a_pad, np.array([lift]), None, g_pad)

    def end_grasp(self) -> tuple[bool, str, dict]:
        g = self._grasp
        if g is None:
            return False, "nothing grasped", {}
        pl = g.plant
        details = {
            "peak_slip_mm": float(pl.peak_slip[0] * 1e3),
            "peak_rot_deg": float(np.rad2deg(pl.peak_rot[0])),
            "peak_force_n": float(pl.peak_force[0]),
            "mass_kg": float(pl.mass[0]),
        }
        self._grasp = None
        if pl.dropped[0]:
            self.faults.add(f"dropped {g.obj}")
            return False, f"dropped {g.obj}", details
        # placed elsewhere: it leaves the scene
        self.removed.append(g.obj)
        self.scene = Scene(
            tuple(o for o in self.scene.objects if o.id != g.obj),
            self.scene.table_extent,
            self.scene.crate,
        )
        return True, f"picked and placed {g.obj}", details

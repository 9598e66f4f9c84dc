"""A pusher–slider in MuJoCo: real contact, a support that is not the model's uniform pressure.

The controller's model (``control_worker.push.pusher_slider``) assumes a uniform pressure
under the brick and an ellipsoidal limit surface. This plant assumes neither: the brick is a
free body resting on the table at a few support points — its four bottom corners by default,
or a patch of points (``support``) — and table, pusher and brick interact through MuJoCo's
elliptic-cone Coulomb contacts, with the brick's mass and inertia. The rotation a push causes
is whatever the support's friction distribution gives (for corners, m_max / f_max ≈ 51 mm
against the model's 27.7 mm; docs/control.md).

It has the interface of ``sim.pusher_plant.PusherSliderPlant`` (``apply``, ``step``,
``measure``, ``true_state``, ``pusher_W``, ``in_contact``, ``failed``, ``reason``, ``t``,
``executed``, ``contact_force_N``, ``halt``) so either plant can sit behind the controller, and
it adds the same imperfections (actuation delay in periods, pose noise, process noise, shoves).

The pusher is a heavy cylinder on two slide joints (world x, y) driven by velocity actuators,
collision enabled — not a mocap body: MuJoCo's contact solver treats a mocap body as having
zero velocity, so friction at its face would oppose the brick's motion instead of the slip
(``/work/shared/reference/physics_mujoco.md``). Friction is set from one parameter set:
table geoms carry μ_g, the pusher μ_p, both with a higher contact priority than the brick's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from control_worker.push.pusher_slider import GRAVITY, rot_WS

Array = NDArray[np.float64]

SUPPORTS = ("corners", "patch")


@dataclass(frozen=True)
class MuJoCoPlantParams:
    """The physical world: the seed's Table 4 brick on its corners, no noise by default.

    The fields shared with ``sim.pusher_plant.PlantParams`` mean the same; the limit-surface
    constant c is not one of them: it follows from the support."""

    a: float = 0.062
    b: float = 0.082
    height: float = 0.035  # m, brick height
    mu_p: float = 0.19
    mu_g: float = 0.32
    # (μ_g for y ≥ 0, μ_g for y < 0): a table whose left and right halves differ (None: μ_g)
    mu_g_split: tuple[float, float] | None = None
    mass: float = 0.287
    Ts: float = 0.050  # control period (s)
    timestep: float = 0.001  # s, MuJoCo step (≤ 1 ms)
    # "corners": four small spheres at the bottom face's corners (inset by support_inset);
    # "patch": a patch_n × patch_n grid over patch_frac of the face, centred at support_offset
    support: str = "corners"
    support_inset: float = 0.0  # m, corners moved inward (0 = at the very corners)
    patch_frac: float = 0.5
    patch_n: int = 3
    support_offset: tuple[float, float] = (0.0, 0.0)  # m, patch centre in the brick frame S
    support_radius: float = 0.001  # m
    com_offset: tuple[float, float] = (0.0, 0.0)  # m, centre of mass in S (uneven loads)
    pusher_radius: float = 0.005  # m
    # m above the table where the pusher meets the face (None: half the brick's height). The
    # couple of push and table friction shifts load to the front supports, and friction at
    # the face then presses the back down: a low contact makes both small.
    pusher_height: float | None = None
    pusher_mass: float = 2.0  # kg
    pusher_kv: float = 40000.0  # N/(m/s): velocity error 1 N / kv = 0.025 mm/s
    d: int = 0  # actuation delay (periods)
    pose_noise_xy: float = 0.0
    pose_noise_theta: float = 0.0
    process_noise_v: float = 0.0
    shoves: tuple[tuple[float, float], ...] = ()  # (t [s], Δy [m]): the brick teleported

    def __post_init__(self) -> None:
        problems = []
        if not 0 < self.timestep <= 0.001 + 1e-12:
            problems.append("timestep must be in (0, 1 ms]")
        if self.Ts <= 0 or self.d < 0:
            problems.append("need Ts > 0 and d >= 0")
        if self.support not in SUPPORTS:
            problems.append(f"support must be one of {', '.join(SUPPORTS)}")
        if not 0 < self.patch_frac <= 1 or self.patch_n < 1:
            problems.append("need patch_frac in (0, 1] and patch_n >= 1")
        if min(self.a, self.b, self.height, self.mass, self.pusher_radius) <= 0:
            problems.append("sizes and masses must be positive")
        if self.mu_g < 0 or self.mu_p < 0:
            problems.append("friction coefficients must be >= 0")
        if problems:
            raise ValueError("; ".join(problems))

    def support_points(self) -> Array:
        """(N, 2) support points in the brick frame S (sphere centres' x, y)."""
        r = self.support_radius
        if self.support == "corners":
            hx = self.a / 2 - r - self.support_inset
            hy = self.b / 2 - r - self.support_inset
            return np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]], dtype=float)
        n = self.patch_n
        hx = self.patch_frac * (self.a / 2 - r)
        hy = self.patch_frac * (self.b / 2 - r)
        xs = np.linspace(-hx, hx, n) if n > 1 else np.zeros(1)
        ys = np.linspace(-hy, hy, n) if n > 1 else np.zeros(1)
        pts = np.array([[x, y] for x in xs for y in ys], dtype=float)
        return pts + np.asarray(self.support_offset, dtype=float)

    def table_mu(self, y_W: float) -> float:
        """μ_g of the table at world y."""
        if self.mu_g_split is None:
            return self.mu_g
        return self.mu_g_split[0] if y_W >= 0.0 else self.mu_g_split[1]


def build_xml(p: MuJoCoPlantParams) -> str:
    """The MJCF of the world: table (one or two halves), brick on its supports, pusher."""
    h = p.height
    r = p.support_radius
    # contype/conaffinity: table ↔ supports, pusher ↔ brick box; nothing else collides
    if p.mu_g_split is None:
        table = (
            f'<geom name="table" type="box" size="2 2 0.01" pos="0 0 -0.01" '
            f'friction="{p.mu_g} 0 0" priority="1" contype="1" conaffinity="0"/>'
        )
    else:
        mu_l, mu_r = p.mu_g_split
        table = (
            f'<geom name="table_left" type="box" size="2 1 0.01" pos="0 1 -0.01" '
            f'friction="{mu_l} 0 0" priority="1" contype="1" conaffinity="0" rgba=".6 .6 .7 1"/>'
            f'<geom name="table_right" type="box" size="2 1 0.01" pos="0 -1 -0.01" '
            f'friction="{mu_r} 0 0" priority="1" contype="1" conaffinity="0" rgba=".7 .6 .6 1"/>'
        )
    feet = "".join(
        f'<geom name="foot{i}" type="sphere" size="{r}" pos="{x} {y} {-h / 2 + r}" '
        f'friction="0 0 0" contype="0" conaffinity="1" mass="0"/>'
        for i, (x, y) in enumerate(p.support_points())
    )
    ixx = p.mass * (p.b**2 + h**2) / 12
    iyy = p.mass * (p.a**2 + h**2) / 12
    izz = p.mass * (p.a**2 + p.b**2) / 12
    cx, cy = p.com_offset
    rp = p.pusher_radius
    zp = h / 2 if p.pusher_height is None else p.pusher_height
    ip = 0.5 * p.pusher_mass * rp**2
    return f"""
<mujoco model="pusher_slider">
  <option timestep="{p.timestep}" gravity="0 0 {-GRAVITY}" cone="elliptic"
          integrator="implicitfast" impratio="10"/>
  <worldbody>
    {table}
    <body name="brick" pos="0 0 {h / 2}">
      <freejoint name="brick"/>
      <inertial pos="{cx} {cy} 0" mass="{p.mass}" diaginertia="{ixx} {iyy} {izz}"/>
      <geom name="brick" type="box" size="{p.a / 2} {p.b / 2} {h / 2}" friction="0 0 0"
            contype="0" conaffinity="4" mass="0" rgba=".8 .4 .2 1"/>
      {feet}
    </body>
    <body name="pusher" pos="0 0 {zp}">
      <joint name="px" type="slide" axis="1 0 0" damping="0"/>
      <joint name="py" type="slide" axis="0 1 0" damping="0"/>
      <inertial pos="0 0 0" mass="{p.pusher_mass}" diaginertia="{ip} {ip} {ip}"/>
      <geom name="pusher" type="cylinder" size="{rp} {h / 4}" friction="{p.mu_p} 0 0"
            priority="1" contype="4" conaffinity="0" mass="0" rgba=".2 .2 .8 1"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="px" kv="{p.pusher_kv}"/>
    <velocity name="vy" joint="py" kv="{p.pusher_kv}"/>
  </actuator>
</mujoco>
"""


def _yaw(quat: Array) -> float:
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _tilt(quat: Array) -> float:
    """Angle between the brick's z axis and the world's (rad)."""
    w, x, y, _ = (float(v) for v in quat)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


class MuJoCoPusherPlant:
    """The brick, the table and the pusher in MuJoCo, behind the model plant's interface."""

    def __init__(self, params: MuJoCoPlantParams, x0=(0.0, 0.0, 0.0, 0.0), seed: int = 0):
        self.params = params
        self.model = mujoco.MjModel.from_xml_string(build_xml(params))
        self.data = mujoco.MjData(self.model)
        self.n_sub = max(1, int(math.ceil(params.Ts / params.timestep - 1e-9)))
        self.h = params.Ts / self.n_sub
        self.model.opt.timestep = self.h
        self._brick_body = self.model.body("brick").id
        self._brick_geom = self.model.geom("brick").id
        self._pusher_geom = self.model.geom("pusher").id
        self._foot_geoms = {
            self.model.geom(f"foot{i}").id for i in range(len(params.support_points()))
        }
        self._jx = self.model.joint("px").qposadr[0]
        self._jy = self.model.joint("py").qposadr[0]
        self.seed = int(seed)
        self.reset(x0)

    # ------------------------------------------------------------------ set-up
    def reset(self, x0=(0.0, 0.0, 0.0, 0.0)) -> None:
        p = self.params
        ss = np.random.SeedSequence(self.seed)
        meas, proc = ss.spawn(2)
        self._rng_meas = np.random.default_rng(meas)
        self._rng_proc = np.random.default_rng(proc)
        mujoco.mj_resetData(self.model, self.data)
        x0 = np.asarray(x0, dtype=float)
        self._place_brick(x0[:3])
        # pusher centre touching the back face at p_y, on the face normal
        p_S = np.array([-p.a / 2 - p.pusher_radius, float(x0[3])])
        c_W = x0[:2] + rot_WS(float(x0[2])) @ p_S
        self.data.qpos[self._jx] = c_W[0]
        self.data.qpos[self._jy] = c_W[1]
        mujoco.mj_forward(self.model, self.data)
        self._settle()
        self._failed = False
        self.reason = ""
        self.t = 0.0
        self._fifo: deque[Array] = deque(np.zeros(2) for _ in range(p.d))
        self._halted = False  # after halt(): stand still (no process noise) until the next apply
        self._pending_shoves = sorted(p.shoves)
        self.executed = np.zeros(2)
        self.contact_force_N = 0.0

    def _place_brick(self, q: Array) -> None:
        d = self.data
        d.qpos[0:3] = [q[0], q[1], self.params.height / 2]
        half = 0.5 * float(q[2])
        d.qpos[3:7] = [math.cos(half), 0.0, 0.0, math.sin(half)]
        d.qvel[0:6] = 0.0

    def _settle(self) -> None:
        """Let the brick come to rest on its supports (0.1 s, pusher held), then restart time."""
        d = self.data
        q_xy = d.qpos[0:2].copy()
        quat = d.qpos[3:7].copy()
        d.ctrl[:] = 0.0
        for _ in range(int(round(0.1 / self.h))):
            mujoco.mj_step(self.model, self.data)
        # keep the settled height (soft contact) but the exact planar pose asked for
        d.qpos[0:2] = q_xy
        d.qpos[3:7] = quat
        d.qvel[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ interface
    def apply(self, v_WP) -> None:
        """Send a world-frame pusher velocity (m/s); it is executed d periods from now."""
        v = np.asarray(v_WP, dtype=float).reshape(2)
        if not np.all(np.isfinite(v)):
            v = np.zeros(2)
        self._fifo.append(v.copy())
        self._halted = self._halted and not np.any(v)  # a zero command keeps a halted pusher still

    def halt(self) -> None:
        """Stop now: drop every command still in the delay line, so the pusher is commanded to
        stand still from the next period on (the line keeps its length: a later command still
        runs d periods on). The velocity actuators stop the pusher within a fraction of a step."""
        self._fifo = deque(np.zeros(2) for _ in range(self.params.d))
        self._halted = True

    def step(self) -> None:
        """Advance one control period with the oldest queued command (zero if none)."""
        cmd = self._fifo.popleft() if self._fifo else np.zeros(2)
        p = self.params
        if p.process_noise_v > 0 and not self._halted:
            cmd = cmd + self._rng_proc.normal(0.0, p.process_noise_v, 2)
        self.executed = cmd
        self._shove_if_due()
        self.data.ctrl[:] = cmd
        mujoco.mj_step(self.model, self.data, nstep=self.n_sub)
        self.t += self.n_sub * self.h
        self.contact_force_N = self._pusher_force()
        self._check_failure()

    def measure(self) -> Array:
        """[x, y, θ, p_y] as a visual tracker + robot kinematics would report it."""
        p = self.params
        noise = np.zeros(3)
        if p.pose_noise_xy > 0:
            noise[:2] = self._rng_meas.normal(0.0, p.pose_noise_xy, 2)
        if p.pose_noise_theta > 0:
            noise[2] = self._rng_meas.normal(0.0, p.pose_noise_theta)
        q = self._pose() + noise
        r = rot_WS(q[2]).T @ (self._pusher_centre() - q[:2])
        return np.array([q[0], q[1], q[2], r[1]])

    @property
    def true_state(self) -> Array:
        """[x, y, θ, p_y]: p_y is the pusher centre's position along the face (in S)."""
        q = self._pose()
        r = rot_WS(q[2]).T @ (self._pusher_centre() - q[:2])
        return np.array([q[0], q[1], q[2], r[1]])

    @property
    def pusher_W(self) -> Array:
        """The pusher's point on the face side: its centre moved by its radius along x_S."""
        theta = self._pose()[2]
        return self._pusher_centre() + self.params.pusher_radius * rot_WS(theta)[:, 0]

    @property
    def pusher_centre_W(self) -> Array:
        return self._pusher_centre()

    @property
    def in_contact(self) -> bool:
        return self.contact_force_N > 1e-6 and not self._failed

    @property
    def failed(self) -> bool:
        return self._failed

    @property
    def brick_velocity(self) -> Array:
        """World twist of the brick [v_x, v_y, ω_z] (m/s, rad/s)."""
        return np.array([self.data.qvel[0], self.data.qvel[1], self.data.qvel[5]])

    def support_forces(self) -> Array:
        """(normal, tangential magnitude) summed over the table contacts (N)."""
        fn = ft = 0.0
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            con = self.data.contact[i]
            if con.geom1 in self._foot_geoms or con.geom2 in self._foot_geoms:
                mujoco.mj_contactForce(self.model, self.data, i, f6)
                fn += f6[0]
                ft += math.hypot(f6[1], f6[2])
        return np.array([fn, ft])

    # ------------------------------------------------------------------ helpers
    def _pose(self) -> Array:
        d = self.data
        return np.array([d.qpos[0], d.qpos[1], _yaw(d.qpos[3:7])])

    def _pusher_centre(self) -> Array:
        return np.array([self.data.qpos[self._jx], self.data.qpos[self._jy]])

    def _pusher_force(self) -> float:
        """|normal force| between pusher and brick, summed over their contacts (N)."""
        f6 = np.zeros(6)
        total = 0.0
        pair = {self._brick_geom, self._pusher_geom}
        for i in range(self.data.ncon):
            con = self.data.contact[i]
            if {con.geom1, con.geom2} == pair:
                mujoco.mj_contactForce(self.model, self.data, i, f6)
                total += f6[0]
        return float(total)

    def _check_failure(self) -> None:
        if self._failed:
            return
        x = self.true_state
        if _tilt(self.data.qpos[3:7]) > math.radians(10.0):
            self._fail(f"brick tipped over at t={self.t:.2f} s")
        elif abs(x[3]) > self.params.b / 2.0:
            self._fail(f"contact left the face at t={self.t:.2f} s (p_y={x[3]:+.4f} m)")

    def _shove_if_due(self) -> None:
        while self._pending_shoves and self.t >= self._pending_shoves[0][0] - 1e-9:
            _, dy = self._pending_shoves.pop(0)
            self.data.qpos[1] += dy
            self.data.qvel[0:6] = 0.0
            mujoco.mj_forward(self.model, self.data)
            if not self._failed and abs(self.true_state[3]) > self.params.b / 2:
                self._fail(f"shove at t={self.t:.2f} s moved the face off the pusher")

    def _fail(self, reason: str) -> None:
        self._failed = True
        self.reason = reason


# ---------------------------------------------------------------------- exact reference
@dataclass(frozen=True)
class PointSupportTwist:
    """Quasi-static motion of a brick on point supports under a sticking point push."""

    v_S: Array  # [v_x, v_y] of the brick's centre in S (m/s)
    omega: float  # rad/s
    f_S: Array  # pusher force on the brick in S (N)
    sticking: bool  # |f_t| ≤ μ_p f_n: the sticking assumption holds


def support_loads(points_S: Array, weight_N: float, f_S: Array, z_push: float) -> Array:
    """Normal loads of point supports on a rigid plane: N_i = α + β x_i + γ y_i (the
    distribution of equally stiff supports), balancing the weight and the pitch and roll
    moments of a horizontal force f_S applied at height z_push above the table."""
    pts = np.asarray(points_S, dtype=float)
    M = np.column_stack([np.ones(len(pts)), pts[:, 0], pts[:, 1]])
    rhs = np.array([weight_N, z_push * float(f_S[0]), z_push * float(f_S[1])])
    # Σ N_i = W, Σ x_i N_i = z f_x, Σ y_i N_i = z f_y
    coef = np.linalg.lstsq(M.T @ M, rhs, rcond=None)[0]
    return M @ coef


def point_support_twist(
    points_S: Array,
    weight_N: float,
    mu_g: float,
    p_C: tuple[float, float],
    u: tuple[float, float],
    mu_p: float,
    z_push: float = 0.0,
) -> PointSupportTwist:
    """Exact quasi-static Coulomb solution for a brick on point supports, pushed at p_C.

    Each support i carries the normal load N_i and, moving with velocity w_i, the friction
    −μ_g N_i w_i/|w_i|. A sticking contact fixes the contact point's velocity to the pusher's
    ``u`` (slider frame), which leaves one unknown, ω: v = u + ω [p_Cy, −p_Cx]. The brick is
    in equilibrium when the support forces have no moment about the contact point (the pusher
    force passes through it); that scalar equation is solved by bracketing and Brent's method.
    With ``z_push`` > 0 the loads follow the push's pitch and roll moments
    (``support_loads``), iterated to a fixed point.
    """
    from scipy.optimize import brentq

    pts = np.asarray(points_S, dtype=float)
    px, py = float(p_C[0]), float(p_C[1])
    ux, uy = float(u[0]), float(u[1])
    N = np.full(len(pts), weight_N / len(pts))

    def forces(om: float) -> Array:
        vx, vy = ux + om * py, uy - om * px
        wx = vx - om * pts[:, 1]
        wy = vy + om * pts[:, 0]
        s = np.hypot(wx, wy)
        s = np.where(s > 1e-15, s, 1e-15)
        return -mu_g * N[:, None] * np.stack([wx / s, wy / s], axis=1)

    def moment(om: float) -> float:
        f = forces(om)
        rx, ry = pts[:, 0] - px, pts[:, 1] - py
        return float(np.sum(rx * f[:, 1] - ry * f[:, 0]))

    speed = math.hypot(ux, uy)
    grid = np.concatenate([-np.geomspace(1e3, 1e-6, 200), [0.0], np.geomspace(1e-6, 1e3, 200)])
    grid = grid * speed / 0.01
    om = 0.0
    for _ in range(50 if z_push > 0 else 1):
        vals = np.array([moment(g) for g in grid])
        if abs(vals[200]) < 1e-14:
            om = 0.0
        else:
            idx = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
            if idx.size == 0:
                raise ValueError("no quasi-static equilibrium in the bracket")
            i = int(idx[np.argmin(np.abs(grid[idx]))])
            om = float(brentq(moment, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-12))
        N_new = support_loads(pts, weight_N, -forces(om).sum(axis=0), z_push)
        if np.max(np.abs(N_new - N)) < 1e-12:
            break
        N = N_new
    f_push = -forces(om).sum(axis=0)
    v = np.array([ux + om * py, uy - om * px])
    # the pushed face's normal is +x_S: normal force f_x, tangential f_y
    return PointSupportTwist(v, om, f_push, bool(abs(f_push[1]) <= mu_p * f_push[0] + 1e-12))

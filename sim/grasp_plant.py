"""A fruit held between two soft tactile fingertips: the grasp plant (seed 001, Section 4.1).

The fruit's unknown mass (0.1–0.3 kg) and skin friction are drawn per run; the grasp is
off-centre (the centre of mass sits ``r_off`` from the grasp axis in the pad plane), so lifting
and transporting it load the pads with a torsional moment as well as a tangential force.

Slip coordinates, relative to the fingers, in the pad plane (x_G, z_G) and about the closing
axis y_G: translation s (2,) and rotation φ. Friction is the LS-bounded bristle (LuGre) model
that the controller's observer also assumes (control_worker.grasp.force), but with the
fruit's *true* μ and contact-radius coefficient:

    ż_j = ξ_j − σ0_j z_j ‖ξ‖_C / C_j²,  w_j = σ0_j z_j + σ1_j ż_j,
    m s̈ = F_load − w_t,   I φ̈ = τ_load − w_r,
    F_load = (1 − support) m (g_G − a_G) + F_bump,   τ_load = r(φ) × F_load + τ_bump

with C = (2μ f, 2μ f, 2 τ_max(f)) for the two fingers and f the gripper's *actual* force (a
first-order, rate-limited actuator behind the command). ``support`` is the share of the weight
the table still carries (it falls to 0 over the first millimetres of lift).

Tactile readings: each finger sees half the friction wrench and the actual grip force, plus
Gaussian noise. The plant runs batched (N fruits at once) with a fixed internal step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_worker.grasp.force import TORSION_FACTOR, TactileReading

G = 9.81


@dataclass(frozen=True)
class GraspPlantParams:
    dt: float = 2.0e-4  # s, internal integration step
    sigma0_t: float = 2.0e4  # N/m pad tangential stiffness
    sigma0_r: float = 2.0  # N·m/rad pad torsional stiffness
    zeta: float = 0.7  # bristle damping ratio (sets σ1)
    gamma: float = 1.0 / 3.0
    actuator_tau_s: float = 0.015  # gripper force loop time constant
    actuator_rate_n_s: float = 400.0  # N/s slew limit
    noise_force_n: float = 0.03  # tactile force noise (std)
    noise_torque_nm: float = 2.0e-4  # tactile torque noise (std)
    drop_slip_m: float = 0.015  # the fruit leaves the pads beyond this translation
    drop_rot_rad: float = 0.6  # or beyond this rotation
    liftoff_m: float = 0.003  # lift over which the table's support falls to zero


@dataclass(frozen=True)
class Fruit:
    """One fruit as the world knows it (the controller never sees these)."""

    mass: float
    mu: float
    k_a: float
    r_off: tuple[float, float]  # centre of mass from the grasp axis, pad plane (x_G, z_G), m
    radius: float = 0.045

    @property
    def inertia(self) -> float:
        return 0.4 * self.mass * self.radius**2 + self.mass * float(np.hypot(*self.r_off)) ** 2


def draw_fruit(
    rng: np.random.Generator,
    mass=(0.1, 0.3),
    mu=(0.6, 0.75),
    k_a=(0.0032, 0.0038),
    offset=(0.005, 0.025),
) -> Fruit:
    """Unknown mass and friction, off-centre grasp in a random direction of the pad plane."""
    r = rng.uniform(*offset)
    ang = rng.uniform(0, 2 * np.pi)
    return Fruit(
        mass=float(rng.uniform(*mass)),
        mu=float(rng.uniform(*mu)),
        k_a=float(rng.uniform(*k_a)),
        r_off=(float(r * np.cos(ang)), float(r * np.sin(ang))),
        radius=float(rng.uniform(0.035, 0.05)),
    )


def cross2(r: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The z component of planar cross products ``r × f``, over leading axes."""
    return r[..., 0] * f[..., 1] - r[..., 1] * f[..., 0]


class GraspPlant:
    """N grasped fruits advanced together; arrays have a leading run axis."""

    def __init__(
        self,
        fruits: list[Fruit],
        params: GraspPlantParams | None = None,
        rng: np.random.Generator | None = None,
    ):
        self.p = params or GraspPlantParams()
        self.rng = rng or np.random.default_rng(0)
        n = len(fruits)
        self.n = n
        self.mass = np.array([f.mass for f in fruits])
        self.mu = np.array([f.mu for f in fruits])
        self.k_a = np.array([f.k_a for f in fruits])
        self.r0 = np.array([f.r_off for f in fruits], dtype=float).reshape(n, 2)
        self.I = np.array([f.inertia for f in fruits])
        p = self.p
        self.s0 = np.array([p.sigma0_t, p.sigma0_t, p.sigma0_r])
        eff = np.stack([self.mass, self.mass, self.I], axis=1)
        self.s1 = 2 * p.zeta * np.sqrt(self.s0 * eff)  # N s/m, N m s/rad
        self.eff = eff
        self.q = np.zeros((n, 3))  # s_x, s_z, φ
        self.v = np.zeros((n, 3))
        self.z = np.zeros((n, 3))
        self.w = np.zeros((n, 3))  # friction wrench on the fruit (sum of both fingers)
        self.f = np.zeros(n)  # actual grip force
        self.load = np.zeros((n, 3))
        self.dropped = np.zeros(n, dtype=bool)
        self.peak_slip = np.zeros(n)
        self.peak_rot = np.zeros(n)
        self.peak_force = np.zeros(n)
        self.t = 0.0

    def capacity(self, f: np.ndarray, mu: np.ndarray, k_a: np.ndarray) -> np.ndarray:
        tau_max = TORSION_FACTOR * mu * f * k_a * np.maximum(f, 0.0) ** self.p.gamma
        return np.stack([2 * mu * f, 2 * mu * f, 2 * tau_max], axis=1) + 1e-9

    def advance(
        self,
        duration: float,
        f_cmd: np.ndarray,
        a_pad: np.ndarray,
        lift_m: np.ndarray,
        bump: np.ndarray | None = None,
        g_pad: np.ndarray | None = None,
    ) -> None:
        """Advance by `duration` with grip force commands (N,), gripper acceleration in the pad
        plane (N, 2), the gripper's height above the grasp (N,), an external wrench on the fruit
        (N, 3: F_x, F_z, τ) and gravity in the pad plane (default: vertical grasp, +z_G = down)."""
        p = self.p
        steps = max(1, int(round(duration / p.dt)))
        dt = duration / steps
        g = np.array([0.0, G]) if g_pad is None else g_pad
        support = np.clip(1.0 - lift_m / p.liftoff_m, 0.0, 1.0)
        held = ~self.dropped
        bump = np.zeros((self.n, 3)) if bump is None else bump
        for _ in range(steps):
            # actuator: first-order lag with a slew limit
            df = np.clip(
                (f_cmd - self.f) / p.actuator_tau_s, -p.actuator_rate_n_s, p.actuator_rate_n_s
            )
            self.f = np.maximum(self.f + dt * df, 0.0)
            F = ((1.0 - support) * self.mass)[:, None] * (g - a_pad) + bump[:, :2]
            c, s = np.cos(self.q[:, 2]), np.sin(self.q[:, 2])
            r = np.stack(
                [c * self.r0[:, 0] - s * self.r0[:, 1], s * self.r0[:, 0] + c * self.r0[:, 1]],
                axis=1,
            )
            tau = cross2(r, F) + bump[:, 2]
            self.load = np.concatenate([F, tau[:, None]], axis=1)
            C = self.capacity(self.f, self.mu, self.k_a)
            nrm = np.sqrt(np.sum((C * self.v) ** 2, axis=1, keepdims=True))
            decay = self.s0 * nrm / C**2
            # implicit in the (stiff at low grip force) bristle decay
            z_new = (self.z + dt * self.v) / (1.0 + dt * decay)
            zdot = (z_new - self.z) / dt
            self.w = self.s0 * z_new + self.s1 * zdot
            acc = (self.load - self.w) / self.eff
            self.v = np.where(held[:, None], self.v + dt * acc, 0.0)
            self.z = z_new
            # a fruit released or never gripped simply falls: stop integrating it
            self.q = self.q + dt * self.v
        self.t += duration
        slip = np.hypot(self.q[:, 0], self.q[:, 1])
        self.peak_slip = np.maximum(self.peak_slip, np.where(held, slip, 0.0))
        self.peak_rot = np.maximum(self.peak_rot, np.where(held, np.abs(self.q[:, 2]), 0.0))
        self.peak_force = np.maximum(self.peak_force, self.f)
        self.dropped |= (slip > p.drop_slip_m) | (np.abs(self.q[:, 2]) > p.drop_rot_rad)

    def readings(self) -> list[tuple[TactileReading, TactileReading]]:
        """Per run: (left, right) tactile readings, each finger half the wrench, with noise."""
        p, rng = self.p, self.rng
        out = []
        for i in range(self.n):
            pair = []
            for _ in range(2):
                nf = rng.normal(0.0, p.noise_force_n, 3)
                nt = rng.normal(0.0, p.noise_torque_nm)
                pair.append(
                    TactileReading(
                        f_n=float(self.f[i] + nf[0]),
                        f_t=(float(0.5 * self.w[i, 0] + nf[1]), float(0.5 * self.w[i, 1] + nf[2])),
                        tau_n=float(0.5 * self.w[i, 2] + nt),
                    )
                )
            out.append((pair[0], pair[1]))
        return out

    def holding_force_needed(self) -> np.ndarray:
        """Per run: the smallest grip force whose true LS contains the present load (σ = 1)."""
        from control_worker.grasp.force import SoftContact

        out = np.zeros(self.n)
        for i in range(self.n):
            c = SoftContact(mu=float(self.mu[i]), k_a=float(self.k_a[i]), gamma=self.p.gamma)
            ft = 0.5 * float(np.hypot(self.load[i, 0], self.load[i, 1]))
            out[i] = c.min_normal_force(ft, 0.5 * float(self.load[i, 2]))
        return out

"""A simulated pusher–slider: the world the pushing controller is tested against.

Not the controller's model in disguise: it integrates the nonlinear hybrid dynamics of
``control_worker.push.pusher_slider`` in fine sub-steps (≤ 2 ms) with the world-frame pusher
velocity held over each control period (as a robot executes a Cartesian velocity), and it
adds what the controller's model leaves out:

* **separation**: a pusher that moves away from the face (v_n < 0) leaves it; the slider
  stays put (quasi-static) and contact resumes only if the pusher comes back to the face;
* **failure** when the contact point leaves the face (|p_y| > b/2);
* **mismatch**: its own a, b, μ_p, c (and μ_g, mass, which scale the contact force only —
  the quasi-static kinematics do not depend on them);
* **pose measurement noise** (σ on x, y and θ) — p_y is measured as a tracker + robot
  kinematics would: the true pusher position seen from the noisy slider pose;
* **actuation delay** of d control periods (FIFO: the command applied now runs d periods later);
  ``halt()`` flushes it (a robot's stop discards the trajectory it had queued);
* **process noise**: a random pusher velocity error per period;
* **scripted shoves**: the slider displaced by Δy (world) at time t, the pusher staying put.

Seeded and deterministic: the same seed and command sequence give the same run.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control_worker.push.pusher_slider import GRAVITY, PusherSlider, rot_WS

Array = NDArray[np.float64]


def uniform_pressure_c(a: float, b: float) -> float:
    """The limit-surface constant c of an a × b slider under uniform pressure (μ_p does not
    enter it): what ``PlantParams(c=None)`` integrates, and what a c-scale multiplies."""
    return PusherSlider(a, b, 0.0).c


@dataclass(frozen=True)
class PlantParams:
    """The world's truth and imperfections. Defaults: the seed's Table 4 slider, no noise."""

    a: float = 0.062
    b: float = 0.082
    mu_p: float = 0.19
    c: float | None = None  # None → exact uniform-pressure value for a × b
    mu_g: float = 0.32
    mass: float = 0.287
    Ts: float = 0.050  # control period (s)
    substep: float = 0.002  # s, ≤ 2 ms
    d: int = 0  # actuation delay (periods)
    pose_noise_xy: float = 0.0  # m (σ)
    pose_noise_theta: float = 0.0  # rad (σ)
    process_noise_v: float = 0.0  # m/s (σ of a per-period pusher velocity error, world)
    shoves: tuple[tuple[float, float], ...] = ()  # (t [s], Δy [m]) in the world

    def __post_init__(self) -> None:
        if not 0 < self.substep <= 0.002 + 1e-12:
            raise ValueError("substep must be in (0, 2 ms]")
        if self.Ts <= 0 or self.d < 0:
            raise ValueError("need Ts > 0 and d >= 0")

    def model(self) -> PusherSlider:
        return PusherSlider(self.a, self.b, self.mu_p, c=self.c)


class PusherSliderPlant:
    def __init__(self, params: PlantParams, x0=(0.0, 0.0, 0.0, 0.0), seed: int = 0):
        self.params = params
        self.model = params.model()
        self.n_sub = max(1, int(math.ceil(params.Ts / params.substep - 1e-9)))
        self.h = params.Ts / self.n_sub
        self.seed = int(seed)
        self.reset(x0)

    def reset(self, x0=(0.0, 0.0, 0.0, 0.0)) -> None:
        ss = np.random.SeedSequence(self.seed)
        meas, proc = ss.spawn(2)  # independent streams: noise knobs do not shift each other
        self._rng_meas = np.random.default_rng(meas)
        self._rng_proc = np.random.default_rng(proc)
        x0 = np.asarray(x0, dtype=float)
        self._q = x0[:3].copy()  # slider pose in W
        self._p_y = float(x0[3])
        self._pusher_W = self.model.contact_point_W(x0)
        self._in_contact = True
        self._failed = False
        self.reason = ""
        self.t = 0.0
        self._fifo: deque[Array] = deque(np.zeros(2) for _ in range(self.params.d))
        self._halted = False  # after halt(): stand still (no process noise) until the next apply
        self._pending_shoves = sorted(self.params.shoves)
        self.executed = np.zeros(2)  # world command executed during the last period
        self.contact_force_N = 0.0

    # ------------------------------------------------------------------ interface
    def apply(self, v_WP) -> None:
        """Send a world-frame pusher velocity (m/s); it is executed d periods from now."""
        v = np.asarray(v_WP, dtype=float).reshape(2)
        if not np.all(np.isfinite(v)):
            v = np.zeros(2)  # a robot driver refuses non-finite commands: stand still
        self._fifo.append(v.copy())
        self._halted = self._halted and not np.any(v)  # a zero command keeps a halted pusher still

    def halt(self) -> None:
        """Stop now: drop every command still in the delay line, so the pusher stands still from
        the next period on (the line keeps its length: a later command still runs d periods on)."""
        self._fifo = deque(np.zeros(2) for _ in range(self.params.d))
        self._halted = True

    def step(self) -> None:
        """Advance one control period with the oldest queued command (zero if none)."""
        cmd = self._fifo.popleft() if self._fifo else np.zeros(2)
        p = self.params
        if p.process_noise_v > 0 and not self._halted:
            cmd = cmd + self._rng_proc.normal(0.0, p.process_noise_v, 2)
        self.executed = cmd
        for _ in range(self.n_sub):
            self._shove_if_due()
            self._substep(cmd)
            self.t += self.h

    def measure(self) -> Array:
        """[x, y, θ, p_y] as a visual tracker + robot kinematics would report it."""
        p = self.params
        noise = np.zeros(3)
        if p.pose_noise_xy > 0:
            noise[:2] = self._rng_meas.normal(0.0, p.pose_noise_xy, 2)
        if p.pose_noise_theta > 0:
            noise[2] = self._rng_meas.normal(0.0, p.pose_noise_theta)
        q = self._q + noise
        r = rot_WS(q[2]).T @ (self._pusher_W - q[:2])
        return np.array([q[0], q[1], q[2], r[1]])

    @property
    def true_state(self) -> Array:
        """[x, y, θ, p_y]: p_y is the pusher's position along the face (even when apart)."""
        r = rot_WS(self._q[2]).T @ (self._pusher_W - self._q[:2])
        return np.array([self._q[0], self._q[1], self._q[2], r[1]])

    @property
    def pusher_W(self) -> Array:
        return self._pusher_W.copy()

    @property
    def in_contact(self) -> bool:
        return self._in_contact and not self._failed

    @property
    def failed(self) -> bool:
        return self._failed

    # ------------------------------------------------------------------ physics
    def _substep(self, v: Array) -> None:
        m, h = self.model, self.h
        if self._failed or not self._in_contact:
            self._pusher_W = self._pusher_W + h * v
            self.contact_force_N = 0.0
            if not self._failed:
                self._maybe_touch()
            return
        u = rot_WS(self._q[2]).T @ v
        if u[0] < 0.0:  # pulling away: separation, no forced re-projection
            self._in_contact = False
            self._pusher_W = self._pusher_W + h * v
            self.contact_force_N = 0.0
            return
        x = np.array([*self._q, self._p_y])
        x_new = m.integrate(x, v, h, substeps=1, world=True)
        self.contact_force_N = self._force(x, x_new)
        self._q, self._p_y = x_new[:3], float(x_new[3])
        self._pusher_W = m.contact_point_W(x_new)
        if abs(self._p_y) > self.params.b / 2.0:
            self._fail(f"contact left the face at t={self.t:.2f} s (p_y={self._p_y:+.4f} m)")

    def _maybe_touch(self) -> None:
        """Resume contact if the free pusher reached the back face from behind."""
        r = rot_WS(self._q[2]).T @ (self._pusher_W - self._q[:2])
        if (
            r[0] >= self.model.p_x
            and r[0] <= self.model.p_x + 0.005
            and abs(r[1]) <= self.params.b / 2
        ):
            self._in_contact = True
            self._p_y = float(r[1])
            self._pusher_W = self.model.contact_point_W(np.array([*self._q, self._p_y]))

    def _shove_if_due(self) -> None:
        while self._pending_shoves and self.t >= self._pending_shoves[0][0] - 1e-12:
            _, dy = self._pending_shoves.pop(0)
            self._q = self._q + np.array([0.0, dy, 0.0])
            if self._failed:
                continue
            r = rot_WS(self._q[2]).T @ (self._pusher_W - self._q[:2])
            if r[0] < self.model.p_x - 1e-6:
                self._in_contact = False  # the shove opened a gap
            elif abs(r[1]) > self.params.b / 2:
                self._fail(f"shove at t={self.t:.2f} s moved the face off the pusher")
            else:
                # The slider is pushed against the rigid pusher and slides along it.
                self._in_contact = True
                self._p_y = float(r[1])
                self._pusher_W = self.model.contact_point_W(np.array([*self._q, self._p_y]))

    def _fail(self, reason: str) -> None:
        self._failed = True
        self._in_contact = False
        self.reason = reason

    def _force(self, x: Array, x_new: Array) -> float:
        """|f| on the ellipsoidal limit surface for the slider twist of this sub-step (N)."""
        p = self.params
        dq = (x_new[:3] - x[:3]) / self.h
        speed = float(np.hypot(dq[0], dq[1]))
        if speed == 0.0 and dq[2] == 0.0:
            return 0.0
        f_max = p.mu_g * p.mass * GRAVITY
        return f_max * speed / math.sqrt(speed**2 + (self.model.c * dq[2]) ** 2)

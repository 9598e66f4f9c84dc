"""Online identification of the pushing model from the tracked slider and the pusher's motion.

Three parameters of the quasi-static model (``pusher_slider``) are estimated during a push:

* the limit-surface ratio **c** (m; the support's effective moment arm),
* the **centre-of-friction offset** o_y (m, along the face): an uneven support or a patchy
  table moves the centre of friction off the geometric centre, and a push through the centre
  then still turns the slider. The controller takes p_y − o_y as its contact coordinate, so
  the model it linearises is centred on the centre of friction (the bias term);
* the pusher–slider friction **μ_p**.

c and o_y — every window without a commanded slide. With p_x = −a/2 and p'_y = p_y − o_y, the
sticking map gives θ̇ (c² + p_x² + p'_y²) = p_x v_t − p'_y v_n for the pusher velocity
(v_n, v_t) in S. With θ₁ = c² + o_y² and θ₂ = o_y it is linear in the parameters,

    θ̇ θ₁ − (2 θ̇ p_y + v_n) θ₂ = p_x v_t − p_y v_n − θ̇ (p_x² + p_y²),

and integrated over a window of ``ident_window`` periods (Δθ from the tracked heading,
the brick's contact-point displacement in S from the pusher's executed commands less the
measured slip along the face, p_y its window mean) it is one
scalar measurement of (θ₁, θ₂). A Kalman filter (recursive least squares with a prior and
a small random walk) accumulates them; its measurement noise is the tracker's heading noise
times the window's "denominator" c² + p_x² + p'_y².

μ_p — windows in which the contact slid. The pusher's slip along the face over a window is
predicted from the executed commands by the motion cone, which depends on μ_p (at the
current c, o_y); a grid of candidate μ_p (``ident_mu_grid``) keeps the accumulated squared
error of each (a grid Bayes filter), and the estimate is the posterior mean.

A window is one unbroken push: it restarts when the contact opens, the pusher stops or the
slider jumps between two periods by more than ``filter_jump`` (a shove: a window across it
read a 24 mm "slip" as centre-of-friction offset). Updates happen only with enough
excitation: for c, |Δθ| over a window beyond ``ident_min_dtheta`` and beyond 3σ of its own
noise (two headings of ``ident_theta_sigma``), else c is held and only o_y (excited by any
forward push) learns; for μ_p, a spread of the slip predictions across the μ grid beyond
``ident_min_slip_spread``. Estimates are kept within physical bounds (``ident_c_bounds`` ×
the uniform-pressure value, |o_y| ≤ b/4, the μ grid's range). Nothing here knows the plant:
only what a tracker and the robot report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider

Array = NDArray[np.float64]


@dataclass(frozen=True)
class IdentEstimate:
    """The current estimate with its excitation counts (JSON-ready via ``as_dict``)."""

    c: float  # m
    mu_p: float
    offset_y: float  # m, centre of friction along the face, in S
    c_sigma: float  # m, 1σ of c from the filter's covariance
    updates_c: int  # sticking windows that moved the c estimate (excited)
    updates_offset: int  # sticking windows without a commanded turn, used for o_y
    updates_mu: int  # sliding windows used for μ_p

    def as_dict(self) -> dict[str, float | int]:
        """The fields as plain numbers."""
        return {k: (float(v) if isinstance(v, float) else int(v)) for k, v in vars(self).items()}


class PushIdentifier:
    """Recursive estimator of c, o_y and μ_p; call ``observe`` once per control period."""

    def __init__(self, params: PushControlParams, model: PusherSlider | None = None):
        self.p = params
        self.model0 = model if model is not None else params.model()
        m = self.model0
        self.c_lo = params.ident_c_bounds[0] * m.c
        self.c_hi = params.ident_c_bounds[1] * m.c
        self.oy_max = params.b / 4.0
        lo, hi, n = params.ident_mu_grid
        self.mu_grid = np.linspace(lo, hi, int(n))
        self.reset()

    def reset(self) -> None:
        """Back to the prior (the controller's model, no offset)."""
        m = self.model0
        self.theta = np.array([m.c**2, 0.0])
        # prior: c within ±50 % (1σ on c² ≈ c² · 2 · 0.5), o_y within ±1 cm
        self.P = np.diag([(m.c**2) ** 2, 0.01**2])
        self.mu_cost = np.zeros(self.mu_grid.size)
        self._mu = m.mu_p
        self._n_c = self._n_o = self._n_mu = 0
        self._win: list[tuple[Array, Array, bool]] = []

    # ------------------------------------------------------------------ estimates
    @property
    def c(self) -> float:
        """Current c (m), within bounds."""
        c2 = self.theta[0] - self.theta[1] ** 2
        return float(np.clip(math.sqrt(max(c2, self.c_lo**2)), self.c_lo, self.c_hi))

    @property
    def offset_y(self) -> float:
        """Current centre-of-friction offset along the face (m), within bounds."""
        return float(np.clip(self.theta[1], -self.oy_max, self.oy_max))

    @property
    def mu_p(self) -> float:
        """Current μ_p (posterior mean on the grid once a sliding window was seen)."""
        return self._mu

    def estimate(self) -> IdentEstimate:
        """The current estimate."""
        c2_sigma = math.sqrt(max(float(self.P[0, 0]), 0.0))
        return IdentEstimate(
            c=self.c,
            mu_p=self.mu_p,
            offset_y=self.offset_y,
            c_sigma=c2_sigma / (2.0 * self.c),
            updates_c=self._n_c,
            updates_offset=self._n_o,
            updates_mu=self._n_mu,
        )

    def model(self) -> PusherSlider:
        """The pushing model with the current c and μ_p (the offset is applied separately)."""
        return PusherSlider(self.model0.a, self.model0.b, self.mu_p, c=self.c)

    # ------------------------------------------------------------------ data
    def observe(self, z: Array, u_S: Array, commanded_slide: bool, in_contact: bool) -> bool:
        """One period: ``z`` the measured [x, y, θ, p_y] at its end, ``u_S`` the pusher
        velocity executed during it in the slider frame [v_n, v_t], whether that command was
        a commanded slide and whether the contact is believed closed. Returns True when the
        estimate changed."""
        z = np.asarray(z, dtype=float)
        if not np.all(np.isfinite(z)) or not in_contact or float(u_S[0]) <= 0.0:
            self._win = []  # a window must be one unbroken push
            return False
        if self._win and self._jumped(self._win[-1][0], z):
            self._win = []  # a shove: the window's start no longer belongs to this push
        self._win.append((z.copy(), np.asarray(u_S, dtype=float).copy(), bool(commanded_slide)))
        if len(self._win) <= self.p.ident_window:
            return False
        win, self._win = self._win, self._win[-1:]
        z0, z1 = win[0][0], win[-1][0]
        us = np.array([w[1] for w in win[1:]])  # executed between z0 and z1
        slid = any(w[2] for w in win[1:])
        dpy_meas = float(z1[3] - z0[3])
        if slid:
            # c and o_y hold: the brick's contact-point motion in a slide is the pusher's
            # less a slip of 5–20 mm measured from two noisy, delayed p_y readings, whose
            # error reads as a turn the model does not explain (on MuJoCo the initial slides
            # of a straight push took c to its lower bound on 4 of 5 seeds)
            return self._update_mu(z0, us, dpy_meas)
        return self._update_c(z0, z1, us, dpy_meas, float(np.mean([w[0][3] for w in win])))

    def _jumped(self, z_prev: Array, z: Array) -> bool:
        """Whether the slider moved between two periods by more than any command can move it
        (``filter_jump`` in x, y or p_y: a shove, or a tracker's jump)."""
        d = np.abs(z - z_prev)
        return bool(max(d[0], d[1], d[3]) > self.p.filter_jump)

    def _update_c(self, z0: Array, z1: Array, us: Array, slip: float, py: float) -> bool:
        p, Ts = self.p, self.p.Ts
        px = self.model0.p_x
        dth = math.atan2(math.sin(z1[2] - z0[2]), math.cos(z1[2] - z0[2]))
        # the brick's contact point moved with the pusher less the measured slip along the face
        sx, sy = float(us[:, 0].sum() * Ts), float(us[:, 1].sum() * Ts) - slip
        phi = np.array([dth, -(2.0 * dth * py + sx)])
        y = px * sy - py * sx - dth * (px * px + py * py)
        den = self.theta[0] + px * px + (py - self.theta[1]) ** 2 - self.theta[1] ** 2
        # measurement noise: the tracker's heading noise on both ends (plus a floor for
        # model error), scaled by the denominator; the p_y noise enters through sx
        r = (den * (math.sqrt(2.0) * p.ident_theta_sigma + 0.0005)) ** 2
        r += (sx * p.ident_py_sigma / math.sqrt(len(us))) ** 2
        r += 2.0 * (px * p.ident_py_sigma) ** 2  # the slip, from two p_y measurements
        # excited: the turn the commands ask for (the sticking map at the current estimate)
        # is beyond ident_min_dtheta and 3σ of the tracked turn's noise (two headings). Judged
        # on the measured turn, the windows whose heading noise happened to be large were
        # the ones kept: a turn without a cause reads as c → 0, and a straight MuJoCo push
        # took c to its lower bound through them (the noise test)
        c2_now, oy_now = float(self.theta[0] - self.theta[1] ** 2), float(self.theta[1])
        pyc = py - oy_now
        dth_cmd = float((px * us[:, 1] - pyc * us[:, 0]).sum() * Ts) / (
            c2_now + px * px + pyc * pyc
        )
        excited = abs(dth_cmd) >= max(
            p.ident_min_dtheta, 3.0 * math.sqrt(2.0) * p.ident_theta_sigma
        )
        c2_held = float(self.theta[0] - self.theta[1] ** 2)
        self.P = self.P + np.diag([p.ident_random_walk * self.model0.c**2, 1e-8]) ** 2
        # one parameter per window: a commanded turn measures c (θ₁ with o_y held), a
        # straight push o_y (θ₂ with c held). Updated jointly from one scalar, a turn at
        # |p_y| ≈ 25 mm put most of its innovation into o_y (its regressor 2 Δθ p_y + s_x
        # against a ±1 cm prior): −1.6 mm on a symmetric brick, a steady 3° heading error
        j = 0 if excited else 1
        S = phi[j] ** 2 * self.P[j, j] + r
        k = self.P[j, j] * phi[j] / S
        self.theta[j] += k * (y - float(phi @ self.theta))
        self.P[j, j] -= k * phi[j] * self.P[j, j]
        self.P = 0.5 * (self.P + self.P.T)
        # physical bounds: c within its range, |o_y| ≤ b/4 (projection keeps θ₁ consistent)
        oy = float(np.clip(self.theta[1], -self.oy_max, self.oy_max))
        c2 = self.theta[0] - self.theta[1] ** 2 if excited else c2_held
        c2 = float(np.clip(c2, self.c_lo**2, self.c_hi**2))
        self.theta = np.array([c2 + oy * oy, oy])
        self._n_o += int(not excited)
        self._n_c += int(excited)
        return True

    def _update_mu(self, z0: Array, us: Array, dpy_meas: float) -> bool:
        p, Ts = self.p, self.p.Ts
        c2, px, oy = self.c**2, self.model0.p_x, self.offset_y
        mu = self.mu_grid
        py = np.full(mu.size, float(z0[3]) - oy)
        for vn, vt in us:
            g_l = (mu * c2 - px * py + mu * px * px) / (c2 + py * py - mu * px * py)
            g_r = (-mu * c2 - px * py - mu * px * px) / (c2 + py * py + mu * px * py)
            slip = np.where(vt > g_l * vn, vt - g_l * vn, np.where(vt < g_r * vn, vt - g_r * vn, 0))
            py = py + Ts * slip
        pred = py - (float(z0[3]) - oy)
        if float(pred.max() - pred.min()) < p.ident_min_slip_spread:
            return False  # every candidate μ_p predicts the same slip: no information
        sigma2 = 2.0 * p.ident_py_sigma**2 + (0.1 * float(np.abs(pred).max())) ** 2
        self.mu_cost += (pred - dpy_meas) ** 2 / sigma2
        w = np.exp(-0.5 * (self.mu_cost - self.mu_cost.min()))
        self._mu = float(np.sum(w * mu) / np.sum(w))
        self._n_mu += 1
        return True

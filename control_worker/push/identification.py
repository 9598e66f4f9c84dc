"""Online identification of the pushing model from the tracked slider and the pusher's motion.

Three parameters of the quasi-static model (``pusher_slider``) are estimated during a push:

* the limit-surface ratio **c** (m; the support's effective moment arm),
* the **centre-of-friction offset** o_y (m, along the face): an uneven support or a patchy
  table moves the centre of friction off the geometric centre, and a push through the centre
  then still turns the slider. The controller takes p_y − o_y as its contact coordinate, so
  the model it linearises is centred on the centre of friction (the bias term);
* the pusher–slider friction **μ_p**.

c and o_y — every tracked heading of each unbroken sticking push (a *heading track*). While
the contact sticks, the turn rate is θ̇ = (p_x v_t − p'_y v_n) / (c² + p_x² + p'_y²) with
p_x = −a/2, p'_y = p_y − o_y and (v_n, v_t) the pusher's velocity in S. For every candidate
(c, o_y) on a grid (log-spaced c within ``ident_c_bounds`` × the uniform-pressure value,
|o_y| ≤ b/4) the heading that map predicts from the track's first one is accumulated from the
executed commands and the measured p_y, and each candidate's residual against the tracked
heading is run through one Kalman filter whose state is the track's unknown start heading
and the tracker's slow heading error (its covariance does not depend on the data, so it is
the same for all candidates); the candidate's cost is the sum of its normalised innovations,
its −2 log likelihood. The posterior (a log-normal prior on c around the model's, ±50 %, and
±1 cm on o_y) gives the estimates (each parameter's marginal maximum) and their spread.

Why every frame and not a difference of two headings: the offset shows only as a slow turn
(1 mm of it turns the brick about 0.1° over a 2.5 mm push, a fifth of the tracker's heading
noise), and the tracker's heading error is coloured — 0.8° frame to frame, but a slow part of
about 0.35° that does not average out over seconds — so a fit that assumed white noise (or
differenced windows) followed the slow error. Why c and o_y jointly: a turn's rate depends on
both, and with c held at a wrong value the turns that steer against an offset read as more
offset (on the MuJoCo brick, whose c is 1.5 × the model's, the offset read 1.5 × too large
early on). Older tracks fade with the time constant ``ident_offset_memory``.

μ_p — windows in which the contact slid. The pusher's slip along the face over a window is
predicted from the executed commands by the motion cone, which depends on μ_p and on c; the
windows are kept (the last 100), and each new one rescores them all at the current c and o_y
over a log-spaced grid of candidate μ_p (``ident_mu_grid``) with a log-normal prior on the
model's μ_p (±50 %): the estimate is the posterior's peak, with its spread (``mu_sigma``).

A window, and a heading track, is one unbroken push: it restarts when the contact opens, the
pusher stops or the slider jumps between two periods by more than ``filter_jump`` (a shove: a
window across it read a 24 mm "slip" as centre-of-friction offset); a track also restarts at
a commanded slide (the contact moves in a way the sticking map does not predict: c and o_y
hold through slides). Updates need excitation by construction — a candidate's cost only
separates from another's where their predicted headings differ — and μ_p's only where the
slip predictions across the μ grid spread beyond ``ident_min_slip_spread``. Estimates stay
within their grids' physical bounds. Nothing here knows the plant: only what a tracker and
the robot report.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider, cone_edges

Array = NDArray[np.float64]

_C_STEP = math.log(1.1)  # the c grid's spacing in log c (10 %; the peak is refined)
_OY_STEP = 0.001  # m, the o_y grid's spacing (refined likewise)
_C_PRIOR = 0.5  # 1σ of log c around the model's
_OY_PRIOR = 0.01  # m, 1σ of o_y
_START_SIGMA = math.radians(5.0)  # a track's start heading, before its first frames
_MU_WINDOWS = 100  # sliding windows kept for μ_p
_MU_PRIOR = 0.5  # 1σ of log μ_p around the model's (as for c)


@dataclass(frozen=True)
class IdentEstimate:
    """The current estimate with its excitation counts (JSON-ready via ``as_dict``)."""

    c: float  # m
    mu_p: float
    offset_y: float  # m, centre of friction along the face, in S
    c_sigma: float  # m, 1σ of c (its posterior spread)
    offset_sigma: float  # m, 1σ of o_y (its posterior spread)
    mu_sigma: float  # 1σ of μ_p (its posterior spread; the prior's until slides inform it)
    updates_c: int  # track periods with a commanded turn (the turns that excite c)
    updates_offset: int  # track periods (sticking, unbroken), used for c and o_y
    updates_mu: int  # sliding windows used for μ_p

    def as_dict(self) -> dict[str, float | int]:
        """The fields as plain numbers."""
        return {k: (float(v) if isinstance(v, float) else int(v)) for k, v in vars(self).items()}


def _peak(grid: Array, logp: Array) -> float:
    """The maximum of a log density on a uniform grid, refined by a parabola through the
    best point and its neighbours (a noise-free push must not snap to a grid point)."""
    i = int(np.argmax(logp))
    if i == 0 or i == grid.size - 1:
        return float(grid[i])
    a, b, c = float(logp[i - 1]), float(logp[i]), float(logp[i + 1])
    den = a - 2.0 * b + c
    step = 0.0 if den >= 0.0 else 0.5 * (a - c) / den
    return float(grid[i] + step * (grid[1] - grid[0]))


class PushIdentifier:
    """Recursive estimator of c, o_y and μ_p; call ``observe`` once per control period."""

    def __init__(self, params: PushControlParams, model: PusherSlider | None = None):
        self.p = params
        self.model0 = model if model is not None else params.model()
        m = self.model0
        lo, hi = params.ident_c_bounds
        # log c on a grid through the model's c (the prior's peak is the model itself)
        k = np.arange(math.ceil(math.log(lo) / _C_STEP), math.floor(math.log(hi) / _C_STEP) + 1)
        self.logc_grid: Array = math.log(m.c) + _C_STEP * k.astype(float)
        n_o = int(params.b / 4.0 / _OY_STEP)  # |o_y| ≤ b/4
        self.oy_grid: Array = _OY_STEP * np.arange(-n_o, n_o + 1, dtype=float)
        # candidates as flat arrays (c outer, o_y inner)
        self._cand_c2 = np.repeat(np.exp(2.0 * self.logc_grid), self.oy_grid.size)
        self._cand_d0 = self._cand_c2 + m.p_x**2  # the sticking map's c² + p_x²
        self._cand_oy = np.tile(self.oy_grid, self.logc_grid.size)
        self._log_prior = (
            -0.5 * ((self.logc_grid[:, None] - math.log(m.c)) / _C_PRIOR) ** 2
            - 0.5 * (self.oy_grid[None, :] / _OY_PRIOR) ** 2
        ).ravel()
        self._forget = math.exp(-params.Ts / params.ident_offset_memory)
        self._slow_phi = math.exp(-params.Ts / params.ident_heading_slow_tau)
        self._slow_q = params.ident_heading_slow**2 * (1.0 - self._slow_phi**2)
        lo_mu, hi_mu, n_mu = params.ident_mu_grid
        # log-spaced, with a log-normal prior on the model's μ_p: on a straight push the
        # slides hardly tell one μ_p from another (the plant's and the model's predicted slips
        # differ by 0.26 mm a window against 1.0–1.2 mm of tracker noise), and the mean of a
        # flat prior over [0.05, 0.8] then read +30 to +104 % on the model plant with μ_p × 0.8
        self.logmu_grid: Array = np.linspace(math.log(lo_mu), math.log(hi_mu), int(n_mu))
        self.mu_grid: Array = np.exp(self.logmu_grid)
        self._mu_log_prior = -0.5 * ((self.logmu_grid - math.log(m.mu_p)) / _MU_PRIOR) ** 2
        self.reset()

    def reset(self) -> None:
        """Back to the prior (the controller's model, no offset)."""
        m = self.model0
        n = self._cand_oy.size
        self._cost = np.zeros(n)  # each candidate's −2 log likelihood over the tracks seen
        self._turn = np.zeros(n)  # the open track's predicted turn since its start
        self._buf = np.zeros((6, n))  # scratch rows for the per-period arithmetic
        self._x = np.zeros((2, n))  # its filter's state (start heading, slow error)
        self._P = (0.0, 0.0, 0.0)  # the filter's covariance (p00, p01, p11)
        self._track_z: Array | None = None  # the last point of the open track
        self._track_theta0 = 0.0
        self._track_n = 0
        self._c, self._oy = m.c, 0.0
        self._c_sigma, self._oy_sigma = _C_PRIOR * m.c, _OY_PRIOR
        self._mu, self._mu_sigma = m.mu_p, _MU_PRIOR * m.mu_p
        self._n_c = self._n_o = self._n_mu = 0
        self._win: list[tuple[Array, Array, bool]] = []
        # the sliding windows kept for μ_p: (p_y at start, commands, Δp_y), oldest dropped
        self._mu_win: deque[tuple[float, Array, float]] = deque(maxlen=_MU_WINDOWS)

    # ------------------------------------------------------------------ estimates
    @property
    def c(self) -> float:
        """Current c (m), within bounds."""
        return self._c

    @property
    def offset_y(self) -> float:
        """Current centre-of-friction offset along the face (m), within bounds."""
        return self._oy

    @property
    def offset_sigma(self) -> float:
        """1σ of the centre-of-friction offset (m), from its posterior."""
        return self._oy_sigma

    @property
    def mu_p(self) -> float:
        """Current μ_p (its posterior's peak once a sliding window was seen)."""
        return self._mu

    def estimate(self) -> IdentEstimate:
        """The current estimate."""
        return IdentEstimate(
            c=self.c,
            mu_p=self.mu_p,
            offset_y=self.offset_y,
            c_sigma=self._c_sigma,
            offset_sigma=self._oy_sigma,
            mu_sigma=self._mu_sigma,
            updates_c=self._n_c,
            updates_offset=self._n_o,
            updates_mu=self._n_mu,
        )

    # ------------------------------------------------------------------ data
    def observe(self, z: Array, u_S: Array, commanded_slide: bool, in_contact: bool) -> bool:
        """One period: ``z`` the measured [x, y, θ, p_y] at its end, ``u_S`` the pusher
        velocity executed during it in the slider frame [v_n, v_t], whether that command was
        a commanded slide and whether the contact is believed closed. Returns True when the
        estimate changed."""
        z = np.asarray(z, dtype=float)
        u_S = np.asarray(u_S, dtype=float)
        if not np.all(np.isfinite(z)) or not in_contact or float(u_S[0]) <= 0.0:
            self._win = []  # a window (and a track) must be one unbroken push
            self._track_z = None
            return False
        if self._win and self._jumped(self._win[-1][0], z):
            self._win = []  # a shove: the window's start no longer belongs to this push
            self._track_z = None
        moved = self._track(z, u_S, bool(commanded_slide))
        self._win.append((z.copy(), u_S.copy(), bool(commanded_slide)))
        if len(self._win) <= self.p.ident_window:
            return moved
        win, self._win = self._win, self._win[-1:]
        if not any(w[2] for w in win[1:]):
            return moved  # no slide in the window: nothing for μ_p
        us = np.array([w[1] for w in win[1:]])  # executed between the window's ends
        return self._update_mu(win[0][0], us, float(win[-1][0][3] - win[0][0][3])) or moved

    def _jumped(self, z_prev: Array, z: Array) -> bool:
        """Whether the slider moved between two periods by more than any command can move it
        (``filter_jump`` in x, y or p_y: a shove, or a tracker's jump)."""
        d = np.abs(z - z_prev)
        return bool(max(d[0], d[1], d[3]) > self.p.filter_jump)

    def _track(self, z: Array, u_S: Array, commanded_slide: bool) -> bool:
        """One period of the heading track (``z`` at its end, ``u_S`` executed during it);
        returns True when the estimate of c or o_y moved."""
        p, px = self.p, self.model0.p_x
        prev = self._track_z
        if prev is None or commanded_slide:
            # a new track: its start heading is unknown (the tracked one is off by the noise)
            # and its slow heading error at its stationary spread
            self._track_z, self._track_theta0 = z.copy(), float(z[2])
            self._turn[:] = 0.0
            self._x[:] = 0.0
            self._P = (_START_SIGMA**2, 0.0, p.ident_heading_slow**2)
            self._track_n = 0
            return False
        vn, vt = float(u_S[0]), float(u_S[1])
        # per candidate, into preallocated rows: this runs every period, and the same sums as
        # plain array expressions (``cone_edges``) cost a third more (147 against 108 µs an
        # observe, measured side by side); tests/test_identification.py pins the two equal
        pyc, pyc2, den, mpp, hi, lo = self._buf
        np.subtract(float(prev[3]), self._cand_oy, out=pyc)  # p'_y
        np.multiply(pyc, pyc, out=pyc2)
        np.multiply(pyc, self._mu * px, out=mpp)  # μ p_x p'_y
        # a command outside a candidate's motion cone slides: that slider sees the cone's edge,
        # v_n (±μ (c² + p_x²) − p_x p'_y) / (c² + p'_y² ∓ μ p_x p'_y)
        np.multiply(self._cand_d0, self._mu * vn, out=hi)  # v_n μ (c² + p_x²)
        np.multiply(pyc, px * vn, out=lo)  # v_n p_x p'_y
        np.add(hi, lo, out=den)  # den is free until the denominators below
        np.subtract(hi, lo, out=hi)  # the left edge's numerator
        np.negative(den, out=lo)  # the right edge's: −v_n μ (c² + p_x²) − v_n p_x p'_y
        np.add(self._cand_c2, pyc2, out=den)  # c² + p'_y²
        np.divide(hi, np.subtract(den, mpp, out=den), out=hi)
        np.add(den, mpp, out=den)
        np.divide(lo, np.add(den, mpp, out=den), out=lo)
        np.minimum(np.maximum(vt, lo, out=lo), hi, out=hi)  # the v_t each candidate sees
        # the turn in this period, Ts (p_x v_t − p'_y v_n) / (c² + p_x² + p'_y²)
        np.multiply(hi, p.Ts * px, out=hi)
        np.multiply(pyc, p.Ts * vn, out=lo)
        np.subtract(hi, lo, out=hi)
        np.add(self._cand_d0, pyc2, out=den)
        np.divide(hi, den, out=hi)
        self._turn += hi
        pyc_now = float(prev[3]) - self._oy
        turn_now = p.Ts * (px * vt - pyc_now * vn) / (self._c**2 + px * px + pyc_now**2)
        self._n_c += int(abs(turn_now) > p.ident_min_dtheta / p.ident_window)
        dth = float(z[2]) - self._track_theta0
        nu, tmp = pyc, pyc2  # reused: each candidate's residual, then its innovation
        np.subtract(math.atan2(math.sin(dth), math.cos(dth)), self._turn, out=nu)
        # the filter: start heading constant, slow error first-order (φ, q), white on top;
        # its covariance (p00, p01, p11) is the same for every candidate
        phi = self._slow_phi
        p00, p01, p11 = self._P
        p01, p11 = phi * p01, phi * phi * p11 + self._slow_q
        S = p00 + 2.0 * p01 + p11 + p.ident_heading_white**2
        k0, k1 = (p00 + p01) / S, (p01 + p11) / S
        x0, x1 = self._x
        x1 *= phi
        nu -= x0
        nu -= x1
        self._track_n += 1
        self._cost *= self._forget  # older tracks fade
        if self._track_n > p.ident_settle:
            np.multiply(nu, nu, out=tmp)
            tmp *= 1.0 / S
            self._cost += tmp
        x0 += np.multiply(nu, k0, out=tmp)
        x1 += np.multiply(nu, k1, out=tmp)
        h0, h1 = p00 + p01, p01 + p11
        self._P = (p00 - k0 * h0, p01 - k0 * h1, p11 - k1 * h1)
        self._track_z = z.copy()
        self._n_o += 1
        if self._track_n % p.ident_window:
            return False
        self._posterior()  # once per window: the grid's posterior is most of the cost
        return True

    def _posterior(self) -> None:
        """The estimates from the grid posterior: its peak (refined along each axis) and each
        parameter's marginal spread. The peak, not the marginals': a straight push through the
        centre fits o_y = 0 at any c, but the offsets beside it turn a slider less the larger
        its c, so the marginal of c drifted up without any turn to measure it."""
        logp = (self._log_prior - 0.5 * self._cost).reshape(self.logc_grid.size, -1)
        i, j = np.unravel_index(int(np.argmax(logp)), logp.shape)
        logc = _peak(self.logc_grid, logp[:, j])
        self._c = float(np.exp(logc))
        self._oy = _peak(self.oy_grid, logp[i, :])
        w = np.exp(logp - logp[i, j])
        w_c, w_o = w.sum(axis=1), w.sum(axis=0)
        w_c, w_o = w_c / w_c.sum(), w_o / w_o.sum()
        self._c_sigma = self._c * math.sqrt(float(w_c @ (self.logc_grid - logc) ** 2))
        self._oy_sigma = math.sqrt(float(w_o @ (self.oy_grid - self._oy) ** 2))

    def _update_mu(self, z0: Array, us: Array, dpy_meas: float) -> bool:
        """A sliding window joins the stored ones, and μ_p's posterior is recomputed over all
        of them at the current c and o_y: the motion cone depends on c as much as on μ_p, and
        windows scored once at the c held before any turn had measured it (the model's, 23 %
        below the plant's with c × 1.3) left μ_p 22–37 % low for the rest of the push."""
        self._mu_win.append((float(z0[3]), us.copy(), dpy_meas))
        p, Ts = self.p, self.p.Ts
        c2, px, oy = self.c**2, self.model0.p_x, self.offset_y
        mu = self.mu_grid[None, :]
        py0 = np.array([w[0] for w in self._mu_win])[:, None] - oy
        u = np.stack([w[1] for w in self._mu_win])  # (windows, periods, [v_n, v_t])
        py = np.repeat(py0, mu.size, axis=1)
        carried = np.zeros_like(py)  # the pusher's motion the slider took along (in the cone)
        for k in range(u.shape[1]):
            vn, vt = u[:, k, 0:1], u[:, k, 1:2]
            g_l, g_r = cone_edges(c2, px, mu, py)
            inside = Ts * np.clip(vt, g_r * vn, g_l * vn)
            carried += inside
            py += Ts * vt - inside  # the slip beyond the cone
        pred = py - py0
        informative = pred.max(axis=1) - pred.min(axis=1) >= p.ident_min_slip_spread
        if not informative[-1]:
            return False  # every candidate μ_p predicts the same slip: no information
        meas = np.array([w[2] for w in self._mu_win])[:, None]
        # the tracker's noise at both ends, and the cone's own error (10 % of what it carries,
        # each candidate its own: a plant's cone is not exactly the quasi-static one)
        sigma2 = 2.0 * p.ident_py_sigma**2 + (0.1 * carried) ** 2
        nll = (pred - meas) ** 2 / sigma2 + np.log(sigma2)
        logp = self._mu_log_prior - 0.5 * np.sum(nll[informative], axis=0)
        logmu = _peak(self.logmu_grid, logp)
        w = np.exp(logp - logp.max())
        self._mu = math.exp(logmu)
        self._mu_sigma = self._mu * math.sqrt(float(w @ (self.logmu_grid - logmu) ** 2 / w.sum()))
        self._n_mu += 1
        return True

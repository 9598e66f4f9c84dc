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

μ_p — every tracked p_y of each unbroken push (a *contact track*). Each period the pusher
slips along the face by what the motion cone does not carry of its tangential motion, and the
cone depends on μ_p and on c; for every candidate (c, μ_p) on the c rows around the current c
× a log-spaced μ grid (``ident_mu_grid``) a Kalman filter on p_y predicts the slip from the
executed commands and corrects it with the measured p_y, and the candidate's cost is the sum
of its normalised innovations (``_ContactTracks``). With a log-normal prior on the model's
μ_p (±50 %), the posterior at the heading tracks' c (between the two rows around it) gives
μ_p as its peak; its spread (``mu_sigma``) adds c's along the ridge of (c, μ_p) that a cone
fixes, so a push that has not measured c does not claim to know μ_p either. Why c from the
turns and not from the slides too: on MuJoCo the slides alone fit c 25 % below the turns' and
μ_p 20 % low with it. Why a filter over every frame and not the slip between two frames: p_y
does not move while the contact sticks, so the frames before and after a slide pin its ends
to a fraction of the tracker's 1 mm; two-frame windows read μ_p −30 to +23 % on the model
plant with c × 1.3 and μ_p × 0.8 (`disturbance`, seeds 0–4), the filter +1.5 to +7.8 %.

A contact track, and a heading track, is one unbroken push: it restarts when the contact
opens, the pusher stops or the slider jumps between two periods by more than ``filter_jump`` (a
shove: a window across it read a 24 mm "slip" as centre-of-friction offset); a heading track
also restarts at a commanded slide (the contact moves in a way the sticking map does not
predict: c and o_y hold through slides). Updates need excitation by construction — a
candidate's cost only separates from another's where their predictions differ; μ_p's
posterior is recomputed at most once per ``ident_window`` periods, when a period's slips at
the μ grid's ends spread beyond ``ident_min_slip_spread``, and when c has moved. Estimates
stay within their grids' physical bounds. Nothing here knows the plant: only what a tracker
and the robot report.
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
_MU_PRIOR = 0.5  # 1σ of log μ_p around the model's (as for c)
_MU_PERIODS = 1200  # periods of contact tracks kept for μ_p (a minute)
_MU_RESCORE_OY = 0.001  # m: the kept periods are filtered again when o_y moved by this
_MU_C_STEP = 0.01  # μ_p's posterior is taken again at c when c moved by this (in log c)
_MU_C_ROWS = 4  # c rows scored for μ_p, around c (others are scored when c gets there)
_MU_BATCH = 40  # periods scored at once at most
# the cone's own error, per period, as a fraction of what it carries: a plant's cone is not
# exactly the quasi-static one (MuJoCo's drive lags, its support is not uniform)
_CONE_ERROR = 0.1
_PY_DRIFT = 5e-5  # m, 1σ a period: p_y's own wander while sticking (compliance, drive)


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
    updates_mu: int  # μ_p's posteriors with new slips that tell its candidates apart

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
        self._last_z: Array | None = None  # the last measurement of the unbroken push
        self._contact = _ContactTracks(
            self.p, m.p_x, np.exp(2.0 * self.logc_grid), self.mu_grid, self._c_rows()[0]
        )
        self._mu_pending = False  # an informative period since μ_p's last posterior
        self._mu_since = 0  # periods since μ_p's last posterior
        self._mu_c = m.c  # the c it was computed at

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
        """Current μ_p (its posterior's peak once a slide has informed it)."""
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
        z = np.array(z, dtype=float)  # a copy: the last one is kept
        u_S = np.asarray(u_S, dtype=float)
        vn, vt, py = float(u_S[0]), float(u_S[1]), float(z[3])
        if not math.isfinite(float(z.sum())) or not in_contact or vn <= 0.0:
            self.restart()  # a track must be one unbroken push
            return False
        if self._last_z is not None and self._jumped(self._last_z, z):
            self.restart()  # a shove: the track's start no longer belongs to this push
        first = self._last_z is None
        self._last_z = z
        moved = self._track(z, u_S, bool(commanded_slide))
        if first:
            self._contact.start(py)
            return moved
        # (one informative period is enough to know that μ_p's posterior has news)
        self._mu_pending |= self._contact.step(
            py, vn, vt, self.c, self.mu_p, self.offset_y, check=not self._mu_pending
        )
        self._mu_since += 1
        # μ_p's posterior follows new slips, and c (a new c moves it along the ridge)
        news = self._mu_pending and self._mu_since >= self.p.ident_window
        if news or (self._n_mu and abs(math.log(self.c / self._mu_c)) > _MU_C_STEP):
            self._n_mu += int(self._mu_pending)
            self._mu_pending, self._mu_since = False, 0
            self._update_mu()
            return True
        return moved

    def restart(self) -> None:
        """Break the open tracks (a gap in the measurements): the next period starts new ones."""
        self._last_z = None
        self._track_z = None

    def _jumped(self, z_prev: Array, z: Array) -> bool:
        """Whether the slider moved between two periods by more than any command can move it
        (``filter_jump`` in x, y or p_y: a shove, or a tracker's jump)."""
        a, b = z.tolist(), z_prev.tolist()
        jump = max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[3] - b[3]))
        return jump > self.p.filter_jump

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

    # ------------------------------------------------------------------ μ_p
    def _c_rows(self) -> tuple[int, float]:
        """The c grid's row i at or below the current c (at most the last but one) and where
        c lies between rows i and i + 1 (0–1, in log c)."""
        g = self.logc_grid
        f = float(np.clip((math.log(self.c) - g[0]) / (g[1] - g[0]), 0.0, g.size - 1.0))
        i = min(int(f), g.size - 2)
        return i, f - i

    def _update_mu(self) -> None:
        """μ_p's posterior from the contact tracks at the heading tracks' c, its spread widened
        by c's along the ridge of (c, μ_p) that slides fix."""
        # at ĉ, between the two c rows around it: c comes from the turns, not from the slides
        # (on MuJoCo the slides alone fit c 25 % below the turns' and μ_p 20 % low with it)
        i, t = self._c_rows()
        cost, r0 = self._contact.cost(self.offset_y, i)
        lo, hi = (
            self._mu_log_prior - 0.5 * cost[i - r0],
            self._mu_log_prior - 0.5 * cost[i - r0 + 1],
        )
        row = (1.0 - t) * lo + t * hi
        logmu = _peak(self.logmu_grid, row)
        w = np.exp(row - row.max())
        var = float(w @ (self.logmu_grid - logmu) ** 2 / w.sum())
        # the ridge: how far μ_p's peak moves per unit log c, times c's own spread
        slope = (_peak(self.logmu_grid, hi) - _peak(self.logmu_grid, lo)) / _C_STEP
        var += (slope * self._c_sigma / self.c) ** 2
        self._mu = math.exp(logmu)
        self._mu_sigma = self._mu * math.sqrt(var)
        self._mu_c = self.c


class _ContactTracks:
    """μ_p's evidence: per (c, μ_p) candidate, a Kalman filter on p_y over every period of each
    unbroken push, and its cost (the sum of its normalised innovations).

    Each period's cone is taken at the p_y measured at its start, for every candidate, and all
    of them share one variance and gain (its cone error taken at the estimate). The filters
    are then linear in their inputs, so a batch of periods is scored in closed form, whole
    arrays at a time, and a period costs a few floats (the same filter per candidate, each at
    its own p_y, every period, took the controller's step to 1.25 × its time without
    identification; ``bench mpc``). At the plant's c and o_y the two read μ_p alike (model
    plant with c × 1.3: −0.3 to +3.5 % against +1.6 to +5.4 % on `trajectory`, seeds 0–4).
    The periods are kept (the last ``_MU_PERIODS``), and scored again when the offset has
    moved by ``_MU_RESCORE_OY`` (each cone is taken at p_y − o_y)."""

    def __init__(self, p: PushControlParams, p_x: float, c2: Array, mu: Array, row: int):
        self.p, self.p_x = p, p_x
        self.c2_grid = c2
        self.mu: Array = mu[None, None, :]  # (period, c, μ_p) broadcasting
        self.rows = min(_MU_C_ROWS, c2.size)
        self.mu_ends = (float(mu[0]), float(mu[-1]))
        self._place(row)
        self.r = p.ident_py_sigma**2  # the tracker's p_y variance
        # kept periods: p_y measured, v_n, v_t, the p_y measured at the start (its cone's), the
        # innovation variance and the gain; v_n = 0 starts a track
        self.kept: deque[tuple[float, float, float, float, float, float]] = deque(
            maxlen=_MU_PERIODS
        )
        self.last, self.var = 0.0, self.r  # the last p_y measured, the filters' variance
        self._reset(0.0)

    def _place(self, row: int) -> None:
        """Score the c rows around ``row`` (the window's first row r0)."""
        self.r0 = int(np.clip(row - 1, 0, self.c2_grid.size - self.rows))
        self.c2: Array = self.c2_grid[self.r0 : self.r0 + self.rows][None, :, None]

    def _reset(self, oy: float) -> None:
        shape = (self.c2.shape[1], self.mu.shape[2])
        self._cost = np.zeros(shape)
        self._x = np.zeros(shape)  # each candidate's filtered p_y − o_y
        self._oy = oy  # the offset the costs were scored at
        self._batch: list[tuple[float, float, float, float, float, float]] = []

    def start(self, py: float) -> None:
        """A new track from the measured p_y (the tracker's variance)."""
        self.last, self.var = py, self.r
        row = (py, 0.0, 0.0, py, 0.0, 0.0)
        self.kept.append(row)
        self._add(row)

    def step(
        self, py: float, vn: float, vt: float, c: float, mu: float, oy: float, check: bool
    ) -> bool:
        """One period (``vn`` > 0, ``vt`` executed during it, ``py`` measured at its end) with
        the estimate (c, μ_p, o_y); with ``check``, returns whether it informs μ_p: the slips
        that the μ grid's ends predict at c (slip falls with μ_p) spread beyond
        ``ident_min_slip_spread``."""
        Ts, at = self.p.Ts, self.last

        def carried(m: float) -> float:  # the tangential motion a cone at μ_p = m carries
            g_l, g_r = cone_edges(c * c, self.p_x, m, at - oy)
            return Ts * min(max(vt, g_r * vn), g_l * vn)

        # slip falls with μ_p: the grid's ends bound the candidates' spread
        spread = carried(self.mu_ends[1]) - carried(self.mu_ends[0]) if check else 0.0
        self.var += (_CONE_ERROR * carried(mu)) ** 2 + _PY_DRIFT**2
        S = self.var + self.r
        K = self.var / S
        self.last = py
        self.var *= 1.0 - K
        row = (py, vn, vt, at, S, K)
        self.kept.append(row)
        self._add(row)
        return spread > self.p.ident_min_slip_spread

    def _add(self, row: tuple[float, float, float, float, float, float]) -> None:
        if row[1] == 0.0:  # a track starts: score the last one's open batch first
            self._score()
            self._x.fill(row[0] - self._oy)
            return
        self._batch.append(row)
        if len(self._batch) >= _MU_BATCH:
            self._score()

    def _score(self) -> None:
        """Every candidate's filter through the open batch, in closed form: with a gain k_j
        shared by all, x_j = a_j (x_{j−1} + s_j) + k_j y_j (a_j = 1 − k_j), so each state is
        x_0 times a product of the a's plus a weighted sum of the inputs a_j s_j + k_j y_j.
        The batch waits until the costs are asked for (a posterior) or it is full."""
        if not self._batch:
            return
        b = np.array(self._batch)
        self._batch = []
        y, vn, vt, at, S, K = (b[:, i] for i in range(6))
        y = y - self._oy
        g_l, g_r = cone_edges(self.c2, self.p_x, self.mu, (at - self._oy)[:, None, None])
        v_n, v_t = vn[:, None, None], vt[:, None, None]
        slip = self.p.Ts * (v_t - np.minimum(np.maximum(v_t, g_r * v_n), g_l * v_n))
        slip = slip.reshape(len(b), -1)
        a = 1.0 - K  # > 0, since the tracker's variance is
        # x_j = (a_0 ⋯ a_j) x0 + Σ_{i ≤ j} (a_{i+1} ⋯ a_j) u_i, the products from log sums (the
        # upper triangle zeroed before exp, where its sums would overflow, and after it)
        la = np.cumsum(np.log(a))
        L = np.tril(np.exp(np.tril(np.subtract.outer(la, la))))
        u = a[:, None] * slip + (K * y)[:, None]
        x0 = self._x.reshape(-1)
        X = np.exp(la)[:, None] * x0[None, :] + L @ u  # the filtered states after each period
        prev = np.vstack([x0[None, :], X[:-1]])
        nu = y[:, None] - prev - slip  # the innovations
        self._cost += ((nu * nu) / S[:, None]).sum(axis=0).reshape(self._cost.shape)
        self._x = X[-1].reshape(self._x.shape)

    def cost(self, oy: float, row: int) -> tuple[Array, int]:
        """The candidates' costs (c rows, μ_p columns) with every period scored, at ``oy``, on
        rows that hold c rows ``row`` and ``row`` + 1, and the grid row of their first. The
        kept periods are scored again when the offset has moved by ``_MU_RESCORE_OY``, or
        on other rows when c has left these."""
        moved = not self.r0 <= row <= self.r0 + self.rows - 2
        if moved or abs(oy - self._oy) > _MU_RESCORE_OY:
            if moved:
                self._place(row)
            self._reset(oy)
            for kept in self.kept:
                self._add(kept)
        self._score()
        return self._cost, self.r0

"""Tactile grasp force control (seed 001, Section 4.1, after Costanzo et al. [30, 31]).

    f_n = f_ns + f_nd                                                         (15)

Contact model. Each fingertip is a soft contact whose friction is bounded by an ellipsoidal
limit surface (LS) in the tangential force f_t (2-D, in the pad plane) and the torsional moment
τ_n about the contact normal:

    (|f_t| / (μ f_n))² + (τ_n / τ_max(f_n))² ≤ 1,   τ_max = (3π/16) μ f_n a(f_n),   a = k_a f_n^γ

(Hertz-like pad: contact radius grows as f_n^γ, γ = 1/3; 3π/16 is the Hertzian pressure's
torsion factor). The torsional capacity grows faster than linearly in f_n, which is why a
torsional load (an off-centre grasp) asks for much more grip force than the same weight held
at its centre of mass.

Static part f_ns: the smallest f_n that keeps the *measured* per-finger (f_t, τ_n), inflated by
the safety margin σ, inside the LS: the root of (σ|f_t|/(μ f))² + (σ τ_n/τ_max(f))² = 1 (the
left side decreases monotonically in f, so a bracketing solver finds it).

Dynamic part f_nd. Slip is observed with a planar-slider slippage model: the pad's bristle
(LuGre) deflection z per slip coordinate (translation in the pad plane, rotation about the
normal), with the LS as the friction bound:

    ż_j = ξ_j − σ0_j z_j ‖ξ‖_C / C_j²,   ‖ξ‖_C = sqrt(Σ C_j² ξ_j²),   w_j = σ0_j z_j

(so that in steady sliding the wrench w lies on the LS with the maximum-dissipation direction).
A nonlinear observer (``SlipObserver``) of this model, driven by the measured wrench,
estimates the gross sliding velocity (the dissipative part of the relative motion, not the
pad's elastic deflection). f_nd = k_v |v̂| + k_ω |ω̂| is the linear action that drives the
estimated slip to zero; it jumps with the slip and relaxes slowly once the slip has stopped.

How the two parts combine, and the gripper's lag (ours, measured by ``pushpick sim grasp``;
docs/pick.md). A load transient (a bump, an acceleration) raises the measured wrench — with
the pad's damping and the fruit's deceleration while it is caught — and so f_ns, and it makes
the fruit slip, and so f_nd: the plain sum (15) counts the same transient twice and the peak
grip overshoots. Here f_nd rides on the slow static level f̄_ns (f_ns low-passed, 0.3 s):

    f = max(f_ns, f̄_ns + f_nd),   f_cmd = f + τ_a ḟ⁺

and a lead τ_a ḟ⁺ (rising commands only) compensates the nominal lag τ_a of the gripper's
force loop, so the force arrives while the transient still acts rather than after it.

What the tactile wrench cannot tell. The observer infers slip from how the wrench changes near
the *nominal* LS: a fruit whose true friction is below μ̂/σ slides with the wrench saturated at
its true LS, which reads as a load inside the nominal LS, so the slip is not seen. μ̂ must be a
calibrated lower bound of the fruits' friction.

Units SI; the controller sees only tactile readings and its own nominal parameters (μ̂, k̂_a,
σ0), never the plant's truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

TORSION_FACTOR = 3.0 * np.pi / 16.0  # Hertzian pressure: τ_max = (3π/16) μ f_n a


@dataclass(frozen=True)
class SoftContact:
    """Limit-surface parameters of one soft fingertip on fruit skin."""

    # Calibrated lower bounds for the pad on apple skin: the static part is then safe in
    # quasi-static conditions (as in the seed) for any fruit at or above them.
    mu: float = 0.6
    k_a: float = 0.0032  # m/N^γ: contact radius a = k_a f_n^γ (≈ 7 mm at 10 N)
    gamma: float = 1.0 / 3.0

    def f_max(self, f_n: float) -> float:
        return self.mu * f_n

    def tau_max(self, f_n: float) -> float:
        f = max(f_n, 0.0)
        return TORSION_FACTOR * self.mu * f * self.k_a * f**self.gamma

    def ls_ratio(self, f_t: float, tau: float, f_n: float) -> float:
        """sqrt of the LS function: < 1 inside (sticks), 1 on the boundary."""
        if f_n <= 0:
            return np.inf if (f_t or tau) else 0.0
        return float(np.hypot(f_t / self.f_max(f_n), tau / self.tau_max(f_n)))

    def min_normal_force(
        self, f_t: float, tau: float, margin: float = 1.0, f_hi: float = 1e4
    ) -> float:
        """Smallest f_n with (margin·f_t, margin·τ) inside the LS (∞ if above f_hi)."""
        ft, tq = abs(f_t) * margin, abs(tau) * margin
        if ft == 0.0 and tq == 0.0:
            return 0.0

        def g(f: float) -> float:
            return (ft / self.f_max(f)) ** 2 + (tq / self.tau_max(f)) ** 2 - 1.0

        lo = max(ft / self.mu, 1e-9)  # the translational bound alone
        if lo > f_hi:
            return float("inf")
        if g(lo) <= 0.0:
            return lo
        if g(f_hi) > 0.0:
            return float("inf")
        return float(brentq(g, lo, f_hi, xtol=1e-6))


@dataclass(frozen=True)
class GraspForceParams:
    contact: SoftContact = SoftContact()
    margin: float = 1.1  # σ: static part keeps the measured load this far inside the LS
    sigma0_t: float = 2.0e4  # N/m, pad tangential stiffness (bristle model)
    sigma0_r: float = 2.0  # N·m/rad, pad torsional stiffness
    observer_hz: float = 20.0  # bandwidth of the slip observer
    k_v: float = 50.0  # N per m/s of estimated translational slip
    k_w: float = 2.0  # N per rad/s of estimated rotational slip (gains: docs/pick.md, the trade-off
    # between peak slip and peak force measured by `pushpick sim grasp`)
    f_min: float = 2.0  # N, never grip below (keeps contact and sensing)
    f_max: float = 45.0  # N, gripper limit
    f_hold_decay_s: float = 0.5  # the dynamic part decays with this time constant once slip stops
    static_level_s: float = (
        0.3  # f_nd rides on f_ns low-passed with this time constant (no stacking)
    )
    actuator_tau_s: float = 0.015  # nominal lag of the gripper's force loop, compensated by a lead
    rate_filter_s: float = 0.005  # filter of the command's rate used by the lead


@dataclass(frozen=True)
class TactileReading:
    """One finger's force/torque sensor: normal force, tangential force (2-D), torsional moment."""

    f_n: float
    f_t: tuple[float, float]
    tau_n: float


@dataclass(frozen=True)
class GraspForceCommand:
    f_n: float  # commanded grip force, N
    f_ns: float
    f_nd: float
    v_slip_hat: float  # m/s
    w_slip_hat: float  # rad/s
    ls_ratio: float  # measured load against the nominal LS at the measured force


class SlipObserver:
    """Slip velocity of the grasped object from the tactile wrench (see the module docstring).

    A nonlinear Luenberger observer of the bristle model, states ẑ (pad deflection) and ξ̂
    (relative velocity, modelled as a random walk), corrected by the measured deflection w/σ0:

        ẑ' = ξ̂ − σ0 ẑ ‖ξ̂‖_C / C² + L1 e,   ξ̂' = L2 e,   e = w/σ0 − ẑ

    with L1 = 2ζω_o, L2 = ω_o². The gross sliding velocity is the dissipative part
    σ0 ẑ ‖ξ̂‖_C / C² (the rest of ξ̂ is elastic pad motion), which vanishes while the load
    stays well inside the LS and equals ξ̂ on its boundary.
    """

    def __init__(self, params: GraspForceParams, dt: float) -> None:
        self.p, self.dt = params, dt
        self.reset()

    def reset(self) -> None:
        self._z: np.ndarray | None = None
        self._xi = np.zeros(3)

    def update(self, f_t: np.ndarray, tau: float, f_n: float) -> tuple[float, float, float]:
        """(|v̂|, |ω̂|, ρ) from the summed tangential force (2,), torque and the grip force."""
        p, c, dt = self.p, self.p.contact, self.dt
        # both fingers act in parallel: twice one finger's capacity
        C = np.array([2 * c.f_max(f_n), 2 * c.f_max(f_n), 2 * c.tau_max(f_n)]) + 1e-12
        s0 = np.array([p.sigma0_t, p.sigma0_t, p.sigma0_r])
        w = np.array([f_t[0], f_t[1], tau])
        rho = float(np.linalg.norm(w / C))
        if self._z is None:
            self._z = w / s0
        w_o = 2 * np.pi * p.observer_hz
        L1, L2 = 2 * 0.8 * w_o, w_o**2
        n = float(np.linalg.norm(C * self._xi))
        decay = s0 * n / C**2
        slide = decay * self._z
        e = w / s0 - self._z
        # the bristle decay is stiff at low grip force: integrate it implicitly
        self._z = (self._z + dt * (self._xi + L1 * e)) / (1.0 + dt * decay)
        self._xi = self._xi + dt * L2 * e
        return float(np.hypot(slide[0], slide[1])), float(abs(slide[2])), rho


class GraspForceController:
    """f_n = f_ns + f_nd from two fingers' tactile readings, one call per control period."""

    def __init__(self, params: GraspForceParams | None = None, dt: float = 0.002) -> None:
        self.p = params or GraspForceParams()
        self.dt = dt
        self.observer = SlipObserver(self.p, dt)
        self.reset()

    def reset(self) -> None:
        self.observer.reset()
        self._f_nd = 0.0
        self._f_level: float | None = None  # slow static level f̄_ns
        self._f_prev: float | None = None
        self._rate = 0.0  # filtered rate of the command before the lead, N/s

    def step(self, left: TactileReading, right: TactileReading) -> GraspForceCommand:
        p, dt = self.p, self.dt
        f_meas = 0.5 * (left.f_n + right.f_n)
        # per-finger static requirement from the measured load; the worse finger decides
        f_ns = max(
            p.contact.min_normal_force(float(np.hypot(*r.f_t)), r.tau_n, p.margin, f_hi=p.f_max)
            for r in (left, right)
        )
        f_t = np.asarray(left.f_t) + np.asarray(right.f_t)
        tau = left.tau_n + right.tau_n
        v_hat, w_hat, rho = self.observer.update(f_t, tau, max(f_meas, 1e-3))
        drive = p.k_v * v_hat + p.k_w * w_hat
        # the dynamic part follows the slip up at once and relaxes slowly once slip has stopped
        self._f_nd = max(drive, self._f_nd * np.exp(-dt / p.f_hold_decay_s))
        # f_nd answers the same load transient that inflates f_ns (the measured wrench carries the
        # pad's damping and the fruit's deceleration while it is caught): adding both counts the
        # transient twice. So f_nd rides on the slow static level and the command is the larger
        # of that and the present static requirement.
        f_ns_c = min(f_ns, p.f_max)
        if self._f_level is None:
            self._f_level = f_ns_c
        self._f_level += (1.0 - np.exp(-dt / p.static_level_s)) * (f_ns_c - self._f_level)
        f = min(max(f_ns_c, self._f_level + self._f_nd), p.f_max)
        # lead for the gripper's lag (f_cmd = f + τ ḟ, rising only): a load that builds up faster
        # than the force loop follows (a bump, a slip) gets the force in time; falling commands
        # are left alone so the lead never pulls the grip below what the laws ask for
        if self._f_prev is None:
            self._f_prev = f
        self._rate += (1.0 - np.exp(-dt / p.rate_filter_s)) * ((f - self._f_prev) / dt - self._rate)
        self._f_prev = f
        f_cmd = float(np.clip(f + p.actuator_tau_s * max(self._rate, 0.0), p.f_min, p.f_max))
        return GraspForceCommand(f_cmd, f_ns_c, self._f_nd, v_hat, w_hat, rho)

"""Quasi-static pusher–slider with point contact, velocity-input form (Hogan & Rodriguez).

Conventions (seed 001 §3.1, reference note §2):

* state ``x = [x, y, θ, p_y]``: slider pose in the world (or in a segment frame) and the
  contact position along the pushed face in the slider frame S;
* input ``u = [v_n, v_t]``: pusher velocity expressed in S (normal = +x_S, tangential = +y_S);
* the pushed face is the back face, **p_x = −a/2**, spanning ``p_y ∈ [−b/2, b/2]``;
* ``C(θ) = [[cos θ, sin θ], [−sin θ, cos θ]]`` maps world to slider, so a slider-frame
  pusher velocity is ``v_WP = C(θ)ᵀ u`` in the world.

Dynamics, for mode j ∈ {ST, SL, SR}: ``ẋ = G_j(x) u`` with
``G_j = [Cᵀ(θ) Q P_j ; b_j ; c_j]`` (the system is driftless: zero input, zero motion).
The ellipsoidal limit surface enters only through ``c = m_max / f_max``; for a uniform
pressure over the a × b rectangle it is the mean distance of the support area from its
centroid, computed here in closed form (the reference code's 2-point quadrature is wrong,
see the reference note §8.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Mode = Literal["ST", "SL", "SR"]
MODES: tuple[Mode, ...] = ("ST", "SL", "SR")
Array = NDArray[np.float64]

GRAVITY = 9.81  # m/s², as in the references (f_max = μ_g m g)


def rectangle_mean_distance(a: float, b: float) -> float:
    """Mean distance ∫∫‖r‖dA / A of an a × b rectangle from its centroid (closed form).

    With half sides A = a/2, B = b/2 and d = √(A²+B²), one quadrant gives
    ∫₀ᴬ∫₀ᴮ ‖r‖ = [2ABd + A³ ln((B+d)/A) + B³ ln((A+d)/B)] / 6.
    """
    if a <= 0 or b <= 0:
        raise ValueError(f"slider sides must be positive, got a={a}, b={b}")
    A, B = a / 2.0, b / 2.0
    d = float(np.hypot(A, B))
    quadrant = (2 * A * B * d + A**3 * np.log((B + d) / A) + B**3 * np.log((A + d) / B)) / 6.0
    return float(quadrant / (A * B))


def c_from_max_torque(tau_max: float, mu_g: float, mass: float) -> float:
    """c = m_max / f_max from a measured maximum friction torque (N·m)."""
    return float(tau_max / (mu_g * mass * GRAVITY))


def cone_edges(c2, p_x, mu, p_y):
    """Motion-cone edges (γ_l, γ_r): the ratios v_t / v_n beyond which a contact at p_y
    slides left / right, for the limit-surface c², the face coordinate p_x and the pusher's
    friction μ. Plain arithmetic, so it takes floats, complex numbers and broadcasting arrays
    alike (the identifier scores whole grids of candidate c, o_y or μ with it)."""
    g_l = (mu * c2 - p_x * p_y + mu * p_x * p_x) / (c2 + p_y * p_y - mu * p_x * p_y)
    g_r = (-mu * c2 - p_x * p_y - mu * p_x * p_x) / (c2 + p_y * p_y + mu * p_x * p_y)
    return g_l, g_r


def rot_WS(theta: float) -> Array:
    """Rotation of S in W, i.e. C(θ)ᵀ: maps slider-frame vectors to world vectors."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, init=False)
class PusherSlider:
    """The model: geometry a × b (m), pusher–slider friction μ_p, limit-surface constant c (m).

    ``c=None`` computes c exactly for a uniform pressure over the rectangle; pass a measured
    or fitted value to override it.
    """

    a: float
    b: float
    mu_p: float
    c: float

    def __init__(self, a: float, b: float, mu_p: float, c: float | None = None) -> None:
        if a <= 0 or b <= 0:
            raise ValueError(f"slider sides must be positive, got a={a}, b={b}")
        if mu_p < 0:
            raise ValueError(f"mu_p must be >= 0, got {mu_p}")
        if c is not None and c <= 0:
            raise ValueError(f"c must be positive, got {c}")
        object.__setattr__(self, "a", float(a))
        object.__setattr__(self, "b", float(b))
        object.__setattr__(self, "mu_p", float(mu_p))
        object.__setattr__(self, "c", float(c) if c is not None else rectangle_mean_distance(a, b))

    # ---------------------------------------------------------------- geometry, cone
    @property
    def p_x(self) -> float:
        """Contact face coordinate in S: the back face, −a/2 (explicit on purpose)."""
        return -self.a / 2.0

    def gamma(self, p_y):
        """Motion-cone edges (γ_l, γ_r) at contact position p_y (scalar, array or complex)."""
        return cone_edges(self.c**2, self.p_x, self.mu_p, p_y)

    def gamma_slope(self, p_y: float) -> tuple[float, float]:
        """(∂γ_l/∂p_y, ∂γ_r/∂p_y), by complex step (exact to rounding; γ is rational)."""
        h = 1e-30
        g_l, g_r = self.gamma(complex(p_y, h))
        return float(g_l.imag / h), float(g_r.imag / h)

    def mode(self, x, u) -> Mode:
        """Contact mode chosen by the motion cone for input u at state x.

        ``v_n ≤ 0`` transmits no force (quasi-static): the pusher slides freely along the
        face, classified as SL/SR by the sign of v_t (ST when u = 0).
        """
        v_n, v_t = float(u[0]), float(u[1])
        if v_n <= 0.0:
            return "ST" if v_t == 0.0 else ("SL" if v_t > 0 else "SR")
        g_l, g_r = self.gamma(float(x[3]))
        if v_t > g_l * v_n:
            return "SL"
        if v_t < g_r * v_n:
            return "SR"
        return "ST"

    # ---------------------------------------------------------------- dynamics
    def input_matrix(self, x, mode: Mode) -> Array:
        """G_j(x) (4×2) with ẋ = G_j(x) u in mode j. Works on complex x (complex step)."""
        theta, p_y = x[2], x[3]
        c2, px = self.c**2, self.p_x
        den = c2 + px**2 + p_y**2
        Q = np.array([[c2 + px**2, px * p_y], [px * p_y, c2 + p_y**2]]) / den
        if mode == "ST":
            P = np.eye(2)
            b_row = np.array([-p_y, px]) / den
            c_row = np.array([0.0, 0.0])
        else:
            g_l, g_r = self.gamma(p_y)
            g = g_l if mode == "SL" else g_r
            P = np.array([[1.0, 0.0], [g, 0.0]])
            b_row = np.array([(-p_y + g * px) / den, 0.0])
            c_row = np.array([-g, 1.0])
        ct, st = np.cos(theta), np.sin(theta)
        R = np.array([[ct, -st], [st, ct]])
        top = R @ Q @ P
        G = np.empty((4, 2), dtype=np.result_type(top, b_row, float))
        G[:2] = top
        G[2] = b_row
        G[3] = c_row
        return G

    def xdot_mode(self, x, u, mode: Mode) -> Array:
        """f_j(x, u) for a given mode j (no cone check)."""
        return self.input_matrix(x, mode) @ np.asarray(u)

    def xdot(self, x, u) -> Array:
        """ẋ = f(x, u) in the mode chosen by the motion cone; zero motion for v_n ≤ 0.

        Scalar arithmetic on purpose: this is the inner loop of the plant, the delay
        predictor and the data replay (``input_matrix`` is the same maths, vectorised,
        and the tests check that both agree).
        """
        return np.array(self._xdot(float(x[2]), float(x[3]), float(u[0]), float(u[1])))

    def _xdot(self, theta: float, p_y: float, v_n: float, v_t: float) -> tuple[float, ...]:
        """``xdot`` on floats (slider-frame input), as a tuple."""
        if v_n <= 0.0:
            # No normal force: the slider stays, the pusher slides along the face.
            return 0.0, 0.0, 0.0, v_t
        c2, px, mu = self.c * self.c, -self.a / 2.0, self.mu_p
        den = c2 + px * px + p_y * p_y
        g_l, g_r = cone_edges(c2, px, mu, p_y)
        if v_t > g_l * v_n:
            vx, vy, dpy = v_n, g_l * v_n, v_t - g_l * v_n  # slider sees the cone edge
        elif v_t < g_r * v_n:
            vx, vy, dpy = v_n, g_r * v_n, v_t - g_r * v_n
        else:
            vx, vy, dpy = v_n, v_t, 0.0
        # Q [vx, vy] is the slider's velocity in S; θ̇ = (p_x v_y − p_y v_x) / den
        bx = ((c2 + px * px) * vx + px * p_y * vy) / den
        by = (px * p_y * vx + (c2 + p_y * p_y) * vy) / den
        w = (px * vy - p_y * vx) / den
        ct, st = math.cos(theta), math.sin(theta)
        return ct * bx - st * by, st * bx + ct * by, w, dpy

    def _xdot_world(self, theta: float, p_y: float, vx: float, vy: float) -> tuple[float, ...]:
        ct, st = math.cos(theta), math.sin(theta)
        return self._xdot(theta, p_y, ct * vx + st * vy, -st * vx + ct * vy)

    def xdot_world(self, x, v_WP) -> Array:
        """ẋ for a world-frame pusher velocity (what a robot is commanded): u = C(θ) v_WP."""
        return np.array(self._xdot_world(float(x[2]), float(x[3]), float(v_WP[0]), float(v_WP[1])))

    # ---------------------------------------------------------------- integration
    def integrate(self, x, u, dt: float, substeps: int = 25, world: bool = False) -> Array:
        """State after holding input u for dt, RK4 over `substeps` steps.

        ``world=False``: u is the slider-frame [v_n, v_t] held constant; ``world=True``: u
        is a world-frame pusher velocity held constant (as a robot executes it), re-expressed
        in S at every stage. The mode is re-evaluated at every stage (f is continuous across
        the cone edges, so RK4 stays accurate). On floats, not arrays: this is the inner loop
        of the plant, the predictor and the Monte-Carlo band (the same operations in the same
        order as the vector form, so the same results, at a third of the time).
        """
        f = self._xdot_world if world else self._xdot
        x0, x1, x2, x3 = (float(v) for v in np.asarray(x, dtype=float).reshape(4))
        u0, u1 = float(u[0]), float(u[1])
        n = max(int(substeps), 1)
        h = dt / n
        hh, s = 0.5 * h, h / 6.0
        for _ in range(n):
            k1 = f(x2, x3, u0, u1)
            k2 = f(x2 + hh * k1[2], x3 + hh * k1[3], u0, u1)
            k3 = f(x2 + hh * k2[2], x3 + hh * k2[3], u0, u1)
            k4 = f(x2 + h * k3[2], x3 + h * k3[3], u0, u1)
            x0 = x0 + s * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            x1 = x1 + s * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            x2 = x2 + s * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            x3 = x3 + s * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        return np.array([x0, x1, x2, x3])

    # ---------------------------------------------------------------- linearisation
    def linearize(self, x_nom, u_nom, mode: Mode) -> tuple[Array, Array]:
        """Continuous Jacobians (A_j, B_j) of f_j at (x_nom, u_nom), by complex step."""
        x0 = np.asarray(x_nom, dtype=float)
        u0 = np.asarray(u_nom, dtype=float)
        h = 1e-30
        A = np.empty((4, 4))
        for i in range(4):
            xc = x0.astype(complex)
            xc[i] += 1j * h
            A[:, i] = (self.input_matrix(xc, mode) @ u0).imag / h
        B = self.input_matrix(x0, mode).real.astype(float)
        return A, B

    @staticmethod
    def discretize(A: Array, B: Array, dt: float) -> tuple[Array, Array]:
        """Forward Euler, as the seed's (6): Ā = I + T_s A, B̄ = T_s B."""
        return np.eye(A.shape[0]) + dt * A, dt * B

    def cone_constraints(
        self, x_nom, u_nom, mode: Mode, margin: float = 0.0
    ) -> tuple[Array, Array, Array]:
        """Motion-cone rows in deviation form, E δx + D δu ≤ g (reference note §3).

        Linearises γ(p_y)·v_n ≈ γ* v_n* + γ* δv_n + v_n* γ'(p_y*) δp_y (bilinear term dropped).
        ST: two rows (v_t ≤ γ_l v_n, v_t ≥ γ_r v_n); SL: v_t ≥ γ_l v_n + margin;
        SR: v_t ≤ γ_r v_n − margin. `margin` (m/s) keeps sliding strictly outside the cone.
        """
        p_y = float(np.asarray(x_nom)[3])
        v_n, v_t = float(u_nom[0]), float(u_nom[1])
        g_l, g_r = self.gamma(p_y)
        s_l, s_r = self.gamma_slope(p_y)
        C_l = np.array([0.0, 0.0, 0.0, s_l])
        C_r = np.array([0.0, 0.0, 0.0, s_r])
        if mode == "ST":
            E = np.vstack([-v_n * C_l, v_n * C_r])
            D = np.array([[-g_l, 1.0], [g_r, -1.0]])
            g = np.array([-v_t + g_l * v_n, v_t - g_r * v_n])
        elif mode == "SL":
            E = (v_n * C_l)[None, :]
            D = np.array([[g_l, -1.0]])
            g = np.array([v_t - g_l * v_n - margin])
        else:
            E = (-v_n * C_r)[None, :]
            D = np.array([[-g_r, 1.0]])
            g = np.array([-v_t + g_r * v_n - margin])
        return E, D, g

    def contact_point_W(self, x) -> Array:
        """World position of the contact point p_WC = p_WS + R_WS [p_x, p_y]."""
        return np.asarray(x[:2], dtype=float) + rot_WS(float(x[2])) @ np.array(
            [self.p_x, float(x[3])]
        )

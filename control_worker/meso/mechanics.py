"""Quasi-static mechanics of a rectangular part on a viscous (oil-coated) support.

Force balance E v = Σ (w_n λ_n + w_t λ_t) with Coulomb friction at every probe/wall contact
(sticking, sliding, separation as complementarity). One time step freezes the geometry and
solves the velocity LCP of the reference note §2.2 (Stewart–Trinkle / Trinkle–Berard–Pang):
unknowns (λ_n, β⁺, β⁻, σ), gap rows ψ + h v_n ≥ 0, friction-cone rows, slip rows.
Units inside: µm, s, µN (see ``params``). The LCP is solved in scaled form (lengths ÷ the part
half-length, forces ÷ e_x·L/h) so that Lemke's pivot tolerances see O(1) numbers.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from control_worker.meso.lcp import LcpResult, lemke, solve_with_basis
from control_worker.meso.params import MesoParams, PartGeometry

STICK, SLIDE_POS, SLIDE_NEG, SEPARATE = "stick", "slide+", "slide-", "separate"
# local error bound of the adaptive time step (µm per step). 0.4 µm keeps the final pose of a
# plan's pushes within a few µm of fixed 1 µm steps (tests/test_meso_mechanics.py; the slot
# tolerance is 76 µm) at ~40 % fewer steps than 0.1 µm.
ADAPT_TOL_UM = 0.4


def rot(th: float) -> np.ndarray:
    """The 2×2 rotation matrix of angle ``th`` (rad)."""
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def cross2(a: np.ndarray, b: np.ndarray) -> float:
    """The z component of the cross product of two planar vectors."""
    return float(a[0] * b[1] - a[1] * b[0])


@dataclass(frozen=True)
class Contact:
    """One candidate contact, frozen at the start of a step (world frame, µm)."""

    point: np.ndarray  # contact point on the part
    normal: np.ndarray  # unit normal INTO the part (the direction the probe/wall can push)
    gap: float  # ψ, signed distance (negative = penetration)
    u: np.ndarray  # velocity of the probe/wall point
    mu: float
    kind: str  # "tip" or "wall"
    label: str  # e.g. "dtp0:face+x", "wall1:v2"

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0]])


@dataclass(frozen=True)
class Wall:
    """A fixed straight wall segment from ``a`` to ``b``.

    ``n`` is its unit normal toward free space.
    """

    a: tuple[float, float]
    b: tuple[float, float]
    n: tuple[float, float]


@dataclass(frozen=True)
class StepResult:
    success: bool
    reason: str
    v: np.ndarray  # twist (vx, vy, ω) in µm/s, rad/s
    contacts: tuple[Contact, ...]
    modes: tuple[str, ...]
    lam_n: np.ndarray  # normal forces, µN
    lam_t: np.ndarray  # tangential forces, µN
    lcp: LcpResult | None = None


def part_vertices(q: np.ndarray, part: PartGeometry) -> np.ndarray:
    """The part's four corners in the world (µm) at configuration ``q = (x, y, θ)``."""
    R = rot(q[2])
    corners = np.array(
        [[part.hx, part.hy], [-part.hx, part.hy], [-part.hx, -part.hy], [part.hx, -part.hy]]
    )
    return corners @ R.T + q[:2]


_FACES = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
_FACE_NAMES = ("+x", "-x", "+y", "-y")


def tip_contacts(
    q: np.ndarray,
    p: np.ndarray | tuple[float, float],
    u: np.ndarray,
    mu: float,
    part: PartGeometry,
    reach: float,
    label: str,
) -> list[Contact]:
    """Candidate contacts of a point tip at ``p`` (moving at ``u``) with the part's faces.

    Near a corner both adjacent faces are emitted (each with its own gap) and the LCP picks.
    Scalar arithmetic: this runs for every tip at every time step, where 2-vector numpy calls
    cost more than the arithmetic.
    """
    qx, qy, qt = float(q[0]), float(q[1]), float(q[2])
    dx, dy = float(p[0]) - qx, float(p[1]) - qy
    if dx * dx + dy * dy > (part.hx + part.hy + reach) ** 2:  # far from the part: no candidate
        return []
    c, s = math.cos(qt), math.sin(qt)
    px, py = c * dx + s * dy, -s * dx + c * dy  # tip in the part frame: Rᵀ (p − q)
    ext = (part.hx, part.hx, part.hy, part.hy)
    text = (part.hy, part.hy, part.hx, part.hx)
    d = (px - part.hx, -px - part.hx, py - part.hy, -py - part.hy)
    dmax = max(d)
    inside = dmax < 0.0
    out: list[Contact] = []
    u_arr: np.ndarray | None = None
    for k in range(4):
        dk = d[k]
        if inside and dk < dmax:
            continue
        if not inside and not (0.0 <= dk <= reach):
            continue
        nbx, nby = _FACES[k]
        tbx, tby = -nby, nbx
        tau = px * tbx + py * tby
        if abs(tau) > text[k] + reach:
            continue
        tau_c = min(max(tau, -text[k]), text[k])
        cbx, cby = nbx * ext[k] + tbx * tau_c, nby * ext[k] + tby * tau_c
        gap = dk if abs(tau) <= text[k] else float(math.hypot(dk, abs(tau) - text[k]))
        if u_arr is None:
            u_arr = np.array(u, dtype=float)
        out.append(
            Contact(
                np.array([c * cbx - s * cby + qx, s * cbx + c * cby + qy]),
                np.array([-(c * nbx - s * nby), -(s * nbx + c * nby)]),
                gap,
                u_arr,
                mu,
                "tip",
                f"{label}:face{_FACE_NAMES[k]}",
            )
        )
    return out


def _wall_arrays(walls: tuple[Wall, ...]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """Per wall: start a, normal n, unit direction t, length (computed once per simulation)."""
    out = []
    for w in walls:
        a, b, n = np.array(w.a, float), np.array(w.b, float), np.array(w.n, float)
        t = b - a
        ln = float(np.hypot(*t))
        out.append((a, n, t / ln, ln))
    return out


def wall_contacts(
    q: np.ndarray,
    walls: tuple[Wall, ...],
    mu: float,
    part: PartGeometry,
    reach: float,
    _arrays: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] | None = None,
) -> list[Contact]:
    """Part vertices against fixed wall segments (u = 0)."""
    out: list[Contact] = []
    if not walls:
        return out
    arrays = _arrays if _arrays is not None else _wall_arrays(walls)
    # every vertex is within the circumradius of the centre: a wall whose line is farther than
    # that plus the reach from the centre cannot have a vertex within reach (the usual case)
    r_circ = math.hypot(part.hx, part.hy)
    qx, qy = float(q[0]), float(q[1])
    verts: np.ndarray | None = None
    for j, (a, n, t, ln) in enumerate(arrays):
        if (qx - a[0]) * n[0] + (qy - a[1]) * n[1] - r_circ > reach:
            continue
        if verts is None:
            verts = part_vertices(q, part)
        s_all = (verts - a) @ n
        if s_all.min() > reach:
            continue
        along_all = (verts - a) @ t
        for i in range(4):
            s, along = float(s_all[i]), float(along_all[i])
            if -reach <= s <= reach and -1e-9 <= along <= ln + 1e-9:
                out.append(Contact(verts[i].copy(), n, s, np.zeros(2), mu, "wall", f"wall{j}:v{i}"))
    return out


def _wrench_rows(
    contacts: list[Contact] | tuple[Contact, ...], c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rows (n, r × n) and (t, r × t) of every contact, r from ``c`` (vectorised over contacts)."""
    P = np.array([ct.point for ct in contacts]) - c
    Nn = np.array([ct.normal for ct in contacts])
    m = len(Nn)
    N = np.empty((m, 3))
    T = np.empty((m, 3))
    N[:, :2] = Nn
    T[:, 0] = -Nn[:, 1]
    T[:, 1] = Nn[:, 0]
    N[:, 2] = P[:, 0] * Nn[:, 1] - P[:, 1] * Nn[:, 0]
    T[:, 2] = P[:, 0] * T[:, 1] - P[:, 1] * T[:, 0]
    return N, T


def admittance(q: np.ndarray, params: MesoParams) -> np.ndarray:
    """A = E_W(θ)⁻¹ with E given in the part frame (world form when e_x ≠ e_y)."""
    c, s = math.cos(q[2]), math.sin(q[2])
    ix, iy = 1.0 / params.e_x, 1.0 / params.e_y
    off = c * s * (ix - iy)
    # R diag(1/e_x, 1/e_y) Rᵀ written out: a 3×3 numpy product per step costs more than the step
    return np.array(
        [
            [c * c * ix + s * s * iy, off, 0.0],
            [off, s * s * ix + c * c * iy, 0.0],
            [0.0, 0.0, 1.0 / params.e_theta],
        ]
    )


@functools.lru_cache(maxsize=16)
def _lcp_template(m: int) -> np.ndarray:
    """The constant part of the 4m × 4m LCP matrix: S and −Sᵀ (read-only; copy before filling)."""
    M = np.zeros((4 * m, 4 * m))
    for k in range(m):
        M[m + 2 * k, 3 * m + k] = M[m + 2 * k + 1, 3 * m + k] = 1.0
        M[3 * m + k, m + 2 * k] = M[3 * m + k, m + 2 * k + 1] = -1.0
    M.flags.writeable = False
    return M


def build_lcp(
    contacts: list[Contact] | tuple[Contact, ...],
    q: np.ndarray,
    params: MesoParams,
    h: float,
    L: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scaled LCP (M, q) of note §2.2 for one step; also returns N, T and the scaled admittance.

    Unknowns (λ_n, β⁺₁, β⁻₁, …, σ): M = [[N Ã Nᵀ, N Ã Dᵀ, 0], [D Ã Nᵀ, D Ã Dᵀ, S], [U, −Sᵀ, 0]] with
    D the rows (+t, −t) of every contact; the four Ã blocks are one product J Ã Jᵀ, J = [N; D].
    """
    m = len(contacts)
    N, T = _wrench_rows(contacts, q[:2])
    As = admittance(q, params) * params.e_x  # Ã = e_x A (dimensionless in x, 1/µm² in θ)
    J = np.empty((3 * m, 3))  # [N; D], D = rows (+t, −t) per contact
    J[:m] = N
    J[m::2] = T
    J[m + 1 :: 2] = -T
    M = _lcp_template(m).copy()
    M[: 3 * m, : 3 * m] = (J @ As) @ J.T
    k = np.arange(m)
    M[3 * m + k, k] = [ct.mu for ct in contacts]  # U
    Uu = np.array([ct.u for ct in contacts])
    bn = N[:, 0] * Uu[:, 0] + N[:, 1] * Uu[:, 1]  # normal and tangential probe/wall speeds
    bt = -h * (T[:, 0] * Uu[:, 0] + T[:, 1] * Uu[:, 1]) / L
    qv = np.zeros(4 * m)
    qv[:m] = (np.array([ct.gap for ct in contacts]) - h * bn) / L
    qv[m : 3 * m : 2] = bt
    qv[m + 1 : 3 * m : 2] = -bt
    return M, qv, N, T, As


def solve_step(
    contacts: list[Contact] | tuple[Contact, ...],
    q: np.ndarray,
    params: MesoParams,
    h: float,
    warm: tuple[bool, ...] | None = None,
) -> StepResult:
    """Velocity of the part over one step of length ``h`` given the frozen contacts."""
    contacts = tuple(contacts)
    m = len(contacts)
    if m == 0:
        return StepResult(True, "free", np.zeros(3), (), (), np.zeros(0), np.zeros(0))
    L = params.part.hy
    M, qv, N, T, As = build_lcp(contacts, q, params, h, L)
    res = solve_with_basis(M, qv, warm) if warm is not None else None
    if res is None:
        res = lemke(M, qv)
    if not res.success:
        return StepResult(
            False,
            f"LCP: {res.reason} (jammed?)",
            np.zeros(3),
            contacts,
            (),
            np.zeros(m),
            np.zeros(m),
            res,
        )
    z = res.z
    lam_n_s, beta_s, sigma_s = z[:m], z[m : 3 * m], z[3 * m :]
    lam_t_s = beta_s[0::2] - beta_s[1::2]
    v = (L / h) * (As @ (N.T @ lam_n_s + T.T @ lam_t_s))
    fscale = params.e_x * L / h
    lam_n, lam_t = lam_n_s * fscale, lam_t_s * fscale
    sigma = sigma_s * L / h
    # contact point velocity: v + ω × r; r measured from the part centre
    modes = []
    umax = max(max(abs(float(c.u[0])), abs(float(c.u[1]))) for c in contacts)
    vscale = 1e-9 * max(1.0, abs(float(v[0])), abs(float(v[1])), umax)
    for k, ct in enumerate(contacts):
        if lam_n_s[k] <= 1e-12:
            modes.append(SEPARATE)
        elif sigma[k] <= vscale * 1e3:
            modes.append(STICK)
        else:
            vt = float(T[k] @ v - ct.tangent @ ct.u)
            modes.append(SLIDE_POS if vt > 0 else SLIDE_NEG)
    return StepResult(True, res.reason, v, contacts, tuple(modes), lam_n, lam_t, res)


def enumerate_modes(
    contacts: list[Contact] | tuple[Contact, ...], q: np.ndarray, params: MesoParams, h: float
) -> StepResult:
    """Exact contact-mode enumeration (note §2.4): a cross-check of Lemke for ≤ 4 contacts."""
    contacts = tuple(contacts)
    m = len(contacts)
    if m > 4:
        raise ValueError("mode enumeration is meant for at most 4 contacts")
    N, T = _wrench_rows(contacts, q[:2])
    A = admittance(q, params)
    bn = np.array([ct.normal @ ct.u for ct in contacts])
    bt = np.array([ct.tangent @ ct.u for ct in contacts])
    psi = np.array([ct.gap for ct in contacts])
    # try the mode combinations with the most separations first: the trivial answer wins if valid
    combos = sorted(
        itertools.product((SEPARATE, STICK, SLIDE_POS, SLIDE_NEG), repeat=m),
        key=lambda c: -c.count(SEPARATE),
    )
    fs = params.e_x * 10.0  # force scale for tolerances (10 µm/s against e_x)
    for combo in combos:
        cols, rows, rhs, owners = [], [], [], []
        for k, mode in enumerate(combo):
            mu = contacts[k].mu
            if mode == STICK:
                cols += [N[k], T[k]]
                owners += [(k, "n"), (k, "t")]
                rows += [N[k], T[k]]
                rhs += [bn[k] - psi[k] / h, bt[k]]
            elif mode in (SLIDE_POS, SLIDE_NEG):
                sgn = 1.0 if mode == SLIDE_POS else -1.0
                cols.append(N[k] - sgn * mu * T[k])
                owners.append((k, "s"))
                rows.append(N[k])
                rhs.append(bn[k] - psi[k] / h)
        if cols:
            W = np.array(cols).T
            G = np.array(rows)
            f, *_ = np.linalg.lstsq(G @ A @ W, np.array(rhs), rcond=None)
            v = A @ W @ f
            if np.abs(G @ v - np.array(rhs)).max() > 1e-8 * max(1.0, float(np.abs(rhs).max())):
                continue
        else:
            f, v = np.zeros(0), np.zeros(3)
        lam_n, lam_t = np.zeros(m), np.zeros(m)
        for (k, kind), fk in zip(owners, f, strict=True):
            if kind == "n":
                lam_n[k] = fk
            elif kind == "t":
                lam_t[k] = fk
            else:
                sgn = 1.0 if combo[k] == SLIDE_POS else -1.0
                lam_n[k], lam_t[k] = fk, -sgn * contacts[k].mu * fk
        ok = True
        for k, mode in enumerate(combo):
            vn = float(N[k] @ v - bn[k])
            vt = float(T[k] @ v - bt[k])
            if mode == SEPARATE:
                ok = psi[k] + h * vn >= -1e-9
            elif mode == STICK:
                ok = (
                    lam_n[k] >= -1e-9 * fs
                    and abs(lam_t[k]) <= contacts[k].mu * lam_n[k] + 1e-9 * fs
                )
            else:
                sgn = 1.0 if mode == SLIDE_POS else -1.0
                ok = lam_n[k] >= -1e-9 * fs and sgn * vt >= -1e-9
            if not ok:
                break
        if ok:
            return StepResult(True, "enumerated", v, contacts, combo, lam_n, lam_t)
    return StepResult(
        False, "no consistent contact mode", np.zeros(3), contacts, (), np.zeros(m), np.zeros(m)
    )


@dataclass(frozen=True)
class Probe:
    """A point tip: start position (µm, world), constant velocity (µm/s), friction with the part."""

    p0: tuple[float, float]
    u: tuple[float, float]
    mu: float
    label: str


@dataclass(frozen=True)
class Trajectory:
    """Result of one open-loop push: poses at each step, contact modes, wall loads."""

    success: bool
    reason: str
    t: np.ndarray
    q: np.ndarray  # (n, 3) poses (µm, µm, rad)
    modes: tuple[tuple[tuple[str, str], ...], ...]  # per step: (label, mode) of touching contacts
    wall_force: float  # largest normal force any wall carried (µN); > 0 means a collision
    min_wall_gap: float = field(default=math.inf)  # closest any part vertex came to a wall (µm)

    @property
    def q_final(self) -> np.ndarray:
        return self.q[-1]


def simulate(
    q0: np.ndarray,
    probes: tuple[Probe, ...],
    duration: float,
    params: MesoParams,
    walls: tuple[Wall, ...] = (),
    corners: tuple[tuple[float, float], ...] = (),
    step_um: float = 4.0,
    tol_um: float = ADAPT_TOL_UM,
) -> Trajectory:
    """Time-step the part while the probes move at constant velocity for ``duration`` seconds.

    ``corners`` are fixed convex points (slot entrance edges) that act like held tips.
    The scheme is first order; the step is adaptive: it starts at ``step_um`` of probe travel
    (and returns there whenever the touching contacts or their modes change, or a wall or slot
    corner comes within reach of a longer step) and grows up to 10× while the part's velocity
    barely changes from step to step (local error estimate ½·h·|Δv| ≤ ``tol_um``),
    e.g. during a two-point sticking translation, and shrinks down to step_um/8 when it changes
    fast.
    Set ``tol_um=0`` for fixed steps (convergence checks).
    """
    q = np.array(q0, dtype=float)
    vmax = max([math.hypot(*p.u) for p in probes] + [0.0])
    if duration <= 0.0 or vmax == 0.0:
        return Trajectory(True, "no motion", np.zeros(1), q[None, :].copy(), ((),), 0.0)
    h0 = step_um / vmax
    h = h0
    ts = [0.0]
    qs = [q.copy()]
    modes_log: list[tuple[tuple[str, str], ...]] = [()]
    warm_key: tuple[str, ...] | None = None
    warm: tuple[bool, ...] | None = None
    wall_force = 0.0
    min_gap = math.inf
    U = [np.array(p.u, float) for p in probes]
    corner_pts = [np.array(corner, float) for corner in corners]
    corner_labels = [f"corner{j}" for j in range(len(corners))]
    zero2 = np.zeros(2)
    wall_arrays = _wall_arrays(walls)
    # bounding box of all fixed obstacles: farther than hx + hy + reach from it, the part can have
    # no corner or wall candidate (both candidate tests reject at that distance), so skip them
    obst = np.array([c for c in corners] + [pt for w in walls for pt in (w.a, w.b)], float).reshape(
        -1, 2
    )
    has_obst = obst.size > 0
    obst_lo = obst.min(axis=0) if has_obst else np.zeros(2)
    obst_hi = obst.max(axis=0) if has_obst else np.zeros(2)
    part_span = params.part.hx + params.part.hy
    R_arm = params.part.hy
    v_prev: np.ndarray | None = None
    t = 0.0
    while t < duration - 1e-12:
        h = min(h, duration - t)
        while True:
            reach = 3.0 * h * vmax + 2.0
            cts: list[Contact] = []
            for p, u in zip(probes, U, strict=True):
                tip = (p.p0[0] + p.u[0] * t, p.p0[1] + p.u[1] * t)
                cts += tip_contacts(q, tip, u, p.mu, params.part, reach, p.label)
            n_probe = len(cts)
            if has_obst:
                ox = max(obst_lo[0] - q[0], 0.0, q[0] - obst_hi[0])
                oy = max(obst_lo[1] - q[1], 0.0, q[1] - obst_hi[1])
                if ox * ox + oy * oy <= (part_span + reach) ** 2:
                    for corner, lab in zip(corner_pts, corner_labels, strict=True):
                        cts += tip_contacts(
                            q, corner, zero2, params.wall_mu, params.part, reach, lab
                        )
                    cts += wall_contacts(q, walls, params.wall_mu, params.part, reach, wall_arrays)
            if n_probe == len(cts) or h <= h0:
                break
            # a wall or slot corner came within reach of a long step: take the initial step
            # instead, so no step travels more than ~1/3 of the way to a fixed obstacle
            h = min(h0, duration - t)
        for ct in cts[n_probe:]:  # walls and slot corners
            min_gap = min(min_gap, ct.gap)
        key = tuple(ct.label for ct in cts)
        res = solve_step(cts, q, params, h, warm if key == warm_key else None)
        if not res.success:
            return Trajectory(
                False, res.reason, np.array(ts), np.array(qs), tuple(modes_log), wall_force, min_gap
            )
        for k in range(n_probe, len(cts)):
            ln = float(res.lam_n[k])
            if ln > 0:
                wall_force = max(wall_force, ln)
        q = q + h * res.v
        t += h
        ts.append(t)
        qs.append(q)
        touching = tuple(
            (ct.label, md) for ct, md in zip(res.contacts, res.modes, strict=True) if md != SEPARATE
        )
        modes_log.append(touching)
        # adapt the next step
        if tol_um > 0.0:
            # restart from the initial step when a contact starts/stops carrying force or changes
            # mode; candidates merely entering the (step-dependent) reach do not count, or the
            # growing step would keep resetting itself
            if touching != modes_log[-2] or v_prev is None:
                h = h0
            else:
                vx, vy, w = res.v
                px, py, pw = v_prev
                dv = math.hypot(vx - px, vy - py) + R_arm * abs(w - pw)
                err = 0.5 * h * dv
                if err > tol_um:
                    h = max(h * 0.5, h0 / 8.0)
                elif err < 0.25 * tol_um:
                    h = min(h * 1.5, 10.0 * h0)
        warm_key, warm = key, (res.lcp.basis if res.lcp is not None else None)
        v_prev = res.v
    return Trajectory(
        True, "done", np.array(ts), np.array(qs), tuple(modes_log), wall_force, min_gap
    )

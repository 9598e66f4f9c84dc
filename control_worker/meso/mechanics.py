"""Quasi-static mechanics of a rectangular part on a viscous (oil-coated) support.

Force balance E v = Σ (w_n λ_n + w_t λ_t) with Coulomb friction at every probe/wall contact
(sticking, sliding, separation as complementarity). One time step freezes the geometry and
solves the velocity LCP of the reference note §2.2 (Stewart–Trinkle / Trinkle–Berard–Pang):
unknowns (λ_n, β⁺, β⁻, σ), gap rows ψ + h v_n ≥ 0, friction-cone rows, slip rows.
Units inside: µm, s, µN (see ``params``). The LCP is solved in scaled form (lengths ÷ the part
half-length, forces ÷ e_x·L/h) so that Lemke's pivot tolerances see O(1) numbers.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from control_worker.meso.lcp import LcpResult, lemke, solve_with_basis
from control_worker.meso.params import MesoParams, PartGeometry

STICK, SLIDE_POS, SLIDE_NEG, SEPARATE = "stick", "slide+", "slide-", "separate"


def rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def cross2(a: np.ndarray, b: np.ndarray) -> float:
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
    """A fixed straight wall segment from ``a`` to ``b``; ``n`` is its unit normal toward free space."""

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
    R = rot(q[2])
    corners = np.array([[part.hx, part.hy], [-part.hx, part.hy], [-part.hx, -part.hy], [part.hx, -part.hy]])
    return corners @ R.T + q[:2]


_FACES = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
_FACE_NAMES = ("+x", "-x", "+y", "-y")


def tip_contacts(
    q: np.ndarray, p: np.ndarray, u: np.ndarray, mu: float, part: PartGeometry, reach: float, label: str
) -> list[Contact]:
    """Candidate contacts of a point tip at ``p`` (moving at ``u``) with the part's faces.

    Near a corner both adjacent faces are emitted (each with its own gap) and the LCP picks.
    """
    dx, dy = float(p[0] - q[0]), float(p[1] - q[1])
    if dx * dx + dy * dy > (part.hx + part.hy + reach) ** 2:  # far from the part: no candidate
        return []
    R = rot(q[2])
    pb = R.T @ (p - q[:2])
    ext = (part.hx, part.hx, part.hy, part.hy)
    text = (part.hy, part.hy, part.hx, part.hx)
    d = [pb[0] - part.hx, -pb[0] - part.hx, pb[1] - part.hy, -pb[1] - part.hy]
    inside = max(d) < 0.0
    out: list[Contact] = []
    for k, (nb, dk) in enumerate(zip(_FACES, d)):
        if inside and dk < max(d):
            continue
        if not inside and not (0.0 <= dk <= reach):
            continue
        tb = (-nb[1], nb[0])
        tau = pb[0] * tb[0] + pb[1] * tb[1]
        if abs(tau) > text[k] + reach:
            continue
        tau_c = min(max(tau, -text[k]), text[k])
        cb = np.array([nb[0] * ext[k] + tb[0] * tau_c, nb[1] * ext[k] + tb[1] * tau_c])
        gap = dk if abs(tau) <= text[k] else float(math.hypot(dk, abs(tau) - text[k]))
        n_w = -(R @ np.array(nb))
        out.append(Contact(R @ cb + q[:2], n_w, gap, np.asarray(u, float), mu, "tip", f"{label}:face{_FACE_NAMES[k]}"))
    return out


def wall_contacts(q: np.ndarray, walls: tuple[Wall, ...], mu: float, part: PartGeometry, reach: float) -> list[Contact]:
    """Part vertices against fixed wall segments (u = 0)."""
    out: list[Contact] = []
    if not walls:
        return out
    verts = part_vertices(q, part)
    for j, w in enumerate(walls):
        a, b, n = np.array(w.a), np.array(w.b), np.array(w.n)
        s_all = (verts - a) @ n
        if s_all.min() > reach:  # the usual case: the part is far from this wall
            continue
        t = b - a
        ln = float(np.hypot(*t))
        t = t / ln
        along_all = (verts - a) @ t
        for i in range(4):
            s, along = float(s_all[i]), float(along_all[i])
            if -reach <= s <= reach and -1e-9 <= along <= ln + 1e-9:
                out.append(Contact(verts[i].copy(), n, s, np.zeros(2), mu, "wall", f"wall{j}:v{i}"))
    return out


def _wrench_rows(contacts: list[Contact] | tuple[Contact, ...], c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = len(contacts)
    N = np.empty((m, 3))
    T = np.empty((m, 3))
    for k, ct in enumerate(contacts):
        r = ct.point - c
        n, t = ct.normal, ct.tangent
        N[k] = (n[0], n[1], r[0] * n[1] - r[1] * n[0])
        T[k] = (t[0], t[1], r[0] * t[1] - r[1] * t[0])
    return N, T


def admittance(q: np.ndarray, params: MesoParams) -> np.ndarray:
    """A = E_W(θ)⁻¹ with E given in the part frame (world form when e_x ≠ e_y)."""
    R = rot(q[2])
    Ainv_lin = R @ np.diag([1.0 / params.e_x, 1.0 / params.e_y]) @ R.T
    A = np.zeros((3, 3))
    A[:2, :2] = Ainv_lin
    A[2, 2] = 1.0 / params.e_theta
    return A


def build_lcp(
    contacts: list[Contact] | tuple[Contact, ...], q: np.ndarray, params: MesoParams, h: float, L: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scaled LCP (M, q) of note §2.2 for one step; also returns N, T and the scaled admittance."""
    m = len(contacts)
    N, T = _wrench_rows(contacts, q[:2])
    As = admittance(q, params) * params.e_x  # Ã = e_x A (dimensionless in x, 1/µm² in θ)
    D = np.empty((2 * m, 3))
    D[0::2] = T
    D[1::2] = -T
    S = np.zeros((2 * m, m))
    for k in range(m):
        S[2 * k, k] = S[2 * k + 1, k] = 1.0
    U = np.diag([ct.mu for ct in contacts])
    bn = np.array([ct.normal @ ct.u for ct in contacts])
    bt1 = np.array([ct.tangent @ ct.u for ct in contacts])
    bt = np.empty(2 * m)
    bt[0::2] = bt1
    bt[1::2] = -bt1
    psi = np.array([ct.gap for ct in contacts])
    NA, DA = N @ As, D @ As
    M = np.zeros((4 * m, 4 * m))
    M[:m, :m] = NA @ N.T
    M[:m, m : 3 * m] = NA @ D.T
    M[m : 3 * m, :m] = DA @ N.T
    M[m : 3 * m, m : 3 * m] = DA @ D.T
    M[m : 3 * m, 3 * m :] = S
    M[3 * m :, :m] = U
    M[3 * m :, m : 3 * m] = -S.T
    qv = np.concatenate([(psi - h * bn) / L, -h * bt / L, np.zeros(m)])
    return M, qv, N, T, As


def _modes(contacts, v, lam_n, sigma, tol_f: float, tol_v: float) -> tuple[str, ...]:
    out = []
    for k, ct in enumerate(contacts):
        if lam_n[k] <= tol_f:
            out.append(SEPARATE)
            continue
        vt = float(ct.tangent @ (v[:2] + v[2] * np.array([-(ct.point[1]), ct.point[0]])) - ct.tangent @ ct.u)
        out.append(STICK if sigma[k] <= tol_v else (SLIDE_POS if vt > 0 else SLIDE_NEG))
    return tuple(out)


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
        return StepResult(False, f"LCP: {res.reason} (jammed?)", np.zeros(3), contacts, (), np.zeros(m), np.zeros(m), res)
    z = res.z
    lam_n_s, beta_s, sigma_s = z[:m], z[m : 3 * m], z[3 * m :]
    lam_t_s = beta_s[0::2] - beta_s[1::2]
    v = (L / h) * (As @ (N.T @ lam_n_s + T.T @ lam_t_s))
    fscale = params.e_x * L / h
    lam_n, lam_t = lam_n_s * fscale, lam_t_s * fscale
    sigma = sigma_s * L / h
    # contact point velocity: v + ω × r; r measured from the part centre
    modes = []
    vscale = 1e-9 * max(1.0, float(np.abs(v[:2]).max()), max(float(np.abs(c.u).max()) for c in contacts))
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
    combos = sorted(itertools.product((SEPARATE, STICK, SLIDE_POS, SLIDE_NEG), repeat=m), key=lambda c: -c.count(SEPARATE))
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
        for (k, kind), fk in zip(owners, f):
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
                ok = lam_n[k] >= -1e-9 * fs and abs(lam_t[k]) <= contacts[k].mu * lam_n[k] + 1e-9 * fs
            else:
                sgn = 1.0 if mode == SLIDE_POS else -1.0
                ok = lam_n[k] >= -1e-9 * fs and sgn * vt >= -1e-9
            if not ok:
                break
        if ok:
            return StepResult(True, "enumerated", v, contacts, combo, lam_n, lam_t)
    return StepResult(False, "no consistent contact mode", np.zeros(3), contacts, (), np.zeros(m), np.zeros(m))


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
    tol_um: float = 0.1,
) -> Trajectory:
    """Time-step the part while the probes move at constant velocity for ``duration`` seconds.

    ``corners`` are fixed convex points (slot entrance edges) that act like held tips.
    The scheme is first order; the step is adaptive: it starts at ``step_um`` of probe travel
    (and returns there whenever the contact set changes) and grows up to 10× while the part's
    velocity barely changes from step to step (local error estimate ½·h·|Δv| ≤ ``tol_um``),
    e.g. during a two-point sticking translation, and shrinks down to step_um/8 when it changes fast.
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
    P0 = [np.array(p.p0, float) for p in probes]
    U = [np.array(p.u, float) for p in probes]
    R_arm = params.part.hy
    v_prev: np.ndarray | None = None
    t = 0.0
    while t < duration - 1e-12:
        h = min(h, duration - t)
        reach = 3.0 * h * vmax + 2.0
        cts: list[Contact] = []
        for p, p0, u in zip(probes, P0, U):
            cts += tip_contacts(q, p0 + u * t, u, p.mu, params.part, reach, p.label)
        for j, corner in enumerate(corners):
            cts += tip_contacts(q, np.array(corner, float), np.zeros(2), params.wall_mu, params.part, reach, f"corner{j}")
        cts += wall_contacts(q, walls, params.wall_mu, params.part, reach)
        for ct in cts:
            if ct.kind == "wall" or ct.label.startswith("corner"):
                min_gap = min(min_gap, ct.gap)
        key = tuple(ct.label for ct in cts)
        res = solve_step(cts, q, params, h, warm if key == warm_key else None)
        if not res.success:
            return Trajectory(False, res.reason, np.array(ts), np.array(qs), tuple(modes_log), wall_force, min_gap)
        for ct, ln in zip(res.contacts, res.lam_n):
            if (ct.kind == "wall" or ct.label.startswith("corner")) and ln > 0:
                wall_force = max(wall_force, float(ln))
        q = q + h * res.v
        t += h
        ts.append(t)
        qs.append(q.copy())
        modes_log.append(tuple((ct.label, md) for ct, md in zip(res.contacts, res.modes) if md != SEPARATE))
        # adapt the next step
        if tol_um > 0.0:
            if key != warm_key or v_prev is None:
                h = h0
            else:
                dv = float(np.hypot(*(res.v[:2] - v_prev[:2])) + R_arm * abs(res.v[2] - v_prev[2]))
                err = 0.5 * h * dv
                if err > tol_um:
                    h = max(h * 0.5, h0 / 8.0)
                elif err < 0.25 * tol_um:
                    h = min(h * 1.5, 10.0 * h0)
        warm_key, warm = key, (res.lcp.basis if res.lcp is not None else None)
        v_prev = res.v
    return Trajectory(True, "done", np.array(ts), np.array(qs), tuple(modes_log), wall_force, min_gap)

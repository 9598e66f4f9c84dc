"""Family-of-modes MPC for the pusher–slider (seed 001 §3.2, problem (8) and family (9)).

Three QPs per control period, one per mode schedule of family (9):

* ``ST``: sticking over the whole horizon;
* ``SL``: sliding left for the first H_m steps, then sticking;
* ``SR``: sliding right for the first H_m steps, then sticking.

Each QP is problem (8) over δu_0 … δu_{H-1} and δx_1 … δx_H::

    min  δx_Hᵀ W_H δx_H + Σ_{n=1}^{H-1} δx_nᵀ W δx_n + Σ_{n=0}^{H-1} δu_nᵀ R δu_n
    s.t. δx_1     = δx_0 + T_s (G_j(x_0)(ū + δu_0) − ẋ*_0)     first step: nonlinear model at x_0
         δx_{n+1} = Ā_j δx_n + B̄_j δu_n + T_s (f_j(x*, ū) − ẋ*_n)   n ≥ 1, forward Euler (6)
         cone rows of mode σ_n (exact γ(p_y0) at n = 0, linearised (7) for n ≥ 1)
         u_min ≤ ū + δu_n ≤ u_max,   |p_y,n| ≤ λ b/2

The nominal is the straight line of the seed (x* = 0 in the reference frame, ū); ẋ*_n is
the velocity of the reference in its own frame (it changes along the horizon when a segment
ends or during a rotation). The affine term ``f_j(x*, ū) − ẋ*_n`` is zero for sticking on a
straight line; for the sliding schedules it is the nominal sliding motion, kept so that the
sliding predictions are first-order exact.

Condensed: the dynamics are eliminated. For n ≥ 1 the step matrices are constant per model,
so δx_n = Φ_n δx_1 + Σ_k Γ_{n,k} δu_k + Ψ_n a (a: the affine terms). The variables are
δu_0 … δu_{H-1} and δx_1 (2H + 4), tied by the four first-step equalities
δx_1 − T_s G_j(x_0) δu_0 = c_1: the Hessian and every constraint row but the first step's
are then constant per model, computed in ``__init__`` and ``set_model``; per period only the
δu_0 columns of the first-step rows (G_j(x_0), the exact cone rows) and the vectors change.
The cost J reported per family is the full (8), constant included: the solver's objective
plus the free response's cost X_aᵀ Q X_a (X_a: δx with every δu and δx_1 zero).
Solver: DAQP, a dense dual active-set solver for small MPC QPs: exact active-set solutions,
warm-started from the previous period's active set, no iteration tolerance to tune; on these
QPs its update + solve took half of proxsuite 0.8.0's dense solver's (184–198 against
389–420 µs, median of 200 closed-loop periods, same machine and run).
Internally lengths are in mm (variables scaled by 1000), so that the solver's absolute
feasibility tolerance is 1e-6 mm (mm/s) against millimetre-sized deviations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray

from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import MODES, Mode, PusherSlider

Array = NDArray[np.float64]

_SCALE = 1000.0  # variables in mm/s inside the solver
_COST_SCALE = 1.0e4  # solver objective = _COST_SCALE · J (+ a constant); Hessian entries O(0.1–10)
_H_SCALE = 2.0 * _COST_SCALE / _SCALE**2  # J = Uᵀ H U + 2 qᵀ U + κ, U = v / _SCALE
_F_SCALE = 2.0 * _COST_SCALE / _SCALE
_INF = 1e30  # DAQP's infinity
# DAQP's exit flags (daqp/include/constants.h)
_EXIT = {
    2: "solved (soft)",
    1: "solved",
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}


@dataclass(frozen=True)
class MPCSolution:
    """One period's decision. ``u`` is the slider-frame command [v_n, v_t] (m/s)."""

    u: Array
    du: Array
    mode: Mode | None  # first-step mode of the winning family; None if all infeasible
    costs: tuple[float | None, float | None, float | None]  # J per family (ST, SL, SR)
    statuses: tuple[str, str, str]
    solve_ms: float
    predicted_dx: Array | None  # (H, 4) winner's δx_1..δx_H
    status: str  # "ok" | "infeasible"
    reason: str

    @property
    def feasible(self) -> bool:
        return self.mode is not None


@dataclass(frozen=True)
class ModeData:
    """A mode's model-dependent numbers at the nominal (x* = 0, ū): the forward-Euler matrices
    (6), the linearised cone rows E δx + D δu ≤ g of (7) and the nominal velocity f_j(x*, ū)."""

    Ad: Array
    Bd: Array
    E: Array
    D: Array
    g: Array
    f: Array


def model_data(model: PusherSlider, p: PushControlParams) -> dict[Mode, ModeData]:
    """Every model-dependent number of the QPs, per mode (computed once for the three QPs)."""
    x_nom = np.zeros(4)
    u_nom = np.asarray(p.u_nom, dtype=float)
    out: dict[Mode, ModeData] = {}
    for mode in MODES:
        Ad, Bd = model.discretize(*model.linearize(x_nom, u_nom, mode), p.Ts)
        E, D, g = model.cone_constraints(x_nom, u_nom, mode, p.cone_margin)
        out[mode] = ModeData(Ad, Bd, E, D, g, model.xdot_mode(x_nom, u_nom, mode))
    return out


class _FamilyQP:
    """One schedule's condensed QP over v = [δu_0 … δu_{H-1}, δx_1] (mm/s, mm).

    The Hessian and every row but the first step's are constant per model; per period the
    δu_0 columns of the first-step rows (δx_1 − T_s G_j(x_0) δu_0 = c_1 and the exact cone
    rows) and the vectors change. One DAQP workspace, warm-started from the previous
    period's active set."""

    def __init__(
        self,
        model: PusherSlider,
        p: PushControlParams,
        schedule: tuple[Mode, ...],
        data: dict[Mode, ModeData] | None = None,
        W_H: Array | None = None,
    ):
        self.p, self.schedule, self.H = p, schedule, p.H
        H = p.H
        nu = self.nu = 2 * H  # δu_0 … δu_{H-1}, then δx_1 (4)
        n_first = 2 if schedule[0] == "ST" else 1
        n_cone_r = sum(2 if m == "ST" else 1 for m in schedule[1:])
        # |p_y,n| ≤ bound rows: while sticking p_y does not move (δp_y,n+1 = δp_y,n + a_n,3
        # exactly), so the rows of a sticking run have one coefficient row; they are kept as
        # one row whose bounds are the tightest of the run's (the same feasible set)
        # (row n−1 is δp_y,n; row n repeats it when σ_n is sticking)
        self.py_starts = np.array(
            [0] + [n for n in range(1, H) if schedule[n] != "ST"], dtype=np.intp
        )
        # rows of A (after DAQP's simple bounds on δu, the first nu entries of b): 4
        # first-step equalities, the first step's cone rows, the cone rows of n ≥ 1, p_y rows
        self.i_c0 = nu + 4
        self.i_cr = self.i_c0 + n_first
        self.i_py = self.i_cr + n_cone_r
        m_A = self.i_py - nu + len(self.py_starts)
        self.A = np.zeros((m_A, nu + 4))
        # A's entries that change per period, row-major: the δu_0 columns of the first rows
        self._idx_first = np.array(
            [r * (nu + 4) + c for r in range(self.i_cr - nu) for c in range(2)], dtype=np.intp
        )
        self.A[:4, nu:] = np.eye(4)
        self.Hd = np.zeros((nu + 4, nu + 4))
        u_nom = np.asarray(p.u_nom, dtype=float)
        lo = np.array([p.u_n_min, p.u_t_min]) - u_nom
        hi = np.array([p.u_n_max, p.u_t_max]) - u_nom
        self.bupper = np.empty(nu + m_A)
        self.blower = np.empty(nu + m_A)
        self.bupper[:nu] = np.tile(hi, H) * _SCALE
        self.blower[:nu] = np.tile(lo, H) * _SCALE
        self.blower[self.i_c0 : self.i_py] = -_INF
        self._cold = np.zeros(nu + m_A, dtype=np.int32)
        self._cold[nu : nu + 4] = 5  # DAQP's sense: equality
        self.set_model(model, data, W_H)
        self.solver = daqp.Model()
        # a first data set (the nominal state); every solve hands over its own
        self.u_nom_f = (float(u_nom[0]), float(u_nom[1]))
        k: Array = self.k_const
        self.bupper[self.i_cr : self.i_py] = k[self.s_cone]
        self.bupper[nu : self.i_cr] = 0.0
        self.blower[nu : nu + 4] = 0.0
        self.bupper[self.i_py :] = _INF
        self.blower[self.i_py :] = -_INF
        flag, _ = self.solver.setup(
            self.Hd, k[: nu + 4], self.A, self.bupper, self.blower, self._cold.copy()
        )
        if flag < 0:
            raise RuntimeError(f"DAQP set-up failed ({flag})")
        self._new_H = False

    def set_model(
        self,
        model: PusherSlider,
        data: dict[Mode, ModeData] | None = None,
        W_H: Array | None = None,
    ) -> None:
        """Take a new model (identified c, μ_p): recompute the condensed matrices, the Hessian,
        the constant rows and the affine terms in this QP's arrays (the solver workspace is
        kept; the next solve hands them over). ``data`` (``model_data``) and ``W_H`` may be
        passed in, computed once for the three QPs."""
        p, H, h, sched, nu = self.p, self.H, self.p.Ts, self.schedule, self.nu
        data = model_data(model, p) if data is None else data
        W_H = terminal_weight(model, p) if W_H is None else W_H
        self.model = model
        # δx_n, n = 1..H, as T [δx_1, δu_1 … δu_{H-1}, a_1 … a_{H-1}] with
        # δx_{n+1} = Ā δx_n + B̄ δu_n + a_n
        nr, na = 2 * (H - 1), 4 * (H - 1)
        T3 = np.zeros((H, 4, 4 + nr + na))
        T3[0, :, :4] = np.eye(4)
        for n in range(1, H):
            md = data[sched[n]]
            T3[n] = md.Ad @ T3[n - 1]
            T3[n, :, 4 + 2 * (n - 1) : 4 + 2 * n] += md.Bd
            T3[n, :, 4 + nr + 4 * (n - 1) : 4 + nr + 4 * n] += np.eye(4)
        T = T3.reshape(4 * H, -1)
        Z = np.hstack([T[:, 4 : 4 + nr], T[:, :4]])  # X = Z [δu_1 …, δx_1] + Ψ a
        Psi = T[:, 4 + nr :]
        Q = np.zeros((4 * H, 4 * H))
        for n in range(H - 1):
            Q[4 * n : 4 * n + 4, 4 * n : 4 * n + 4] = np.diag(p.W)
        Q[-4:, -4:] = W_H
        self.Q, self.Z = Q, Z
        self.R_diag = np.tile(np.asarray(p.R, dtype=float), H)
        Hs = np.zeros_like(self.Hd)
        Hs[2:, 2:] = Z.T @ Q @ Z
        Hs[:nu, :nu] += np.diag(self.R_diag)
        self.Hd[:] = _H_SCALE * Hs
        self._new_H = True  # the next solve hands the Hessian to the solver
        self.f_aff = np.array([h * data[sched[n]].f for n in range(1, H)])  # a_n's constant part
        # cone rows n ≥ 1: E_n δx_n + D_n δu_n ≤ g_n
        E_rows, D_rows, g = [], [], []
        for n in range(1, H):
            md = data[sched[n]]
            for i in range(md.E.shape[0]):
                e = np.zeros(4 * H)
                e[4 * (n - 1) : 4 * n] = md.E[i]
                d = np.zeros(nu)
                d[2 * n : 2 * n + 2] = md.D[i]
                E_rows.append(e)
                D_rows.append(d)
                g.append(md.g[i])
        Ecat = np.array(E_rows).reshape(-1, 4 * H)
        rc, rp = self.i_cr - nu, self.i_py - nu
        self.A[rc:rp, 2:] = Ecat @ Z
        self.A[rc:rp, 2:nu] += np.array(D_rows).reshape(-1, nu)[:, 2:]
        Zpy = Z[3::4]
        ends = list(self.py_starts[1:]) + [H]
        for s, e in zip(self.py_starts, ends, strict=True):
            if not np.array_equal(Zpy[s:e], np.broadcast_to(Zpy[s], (e - s, Zpy.shape[1]))):
                raise RuntimeError("p_y rows of a sticking run differ")  # the model's ṗ_y ≠ 0
        self.A[rp:, 2:] = Zpy[self.py_starts]
        # everything the affine terms a = T_s (f_j(x*, ū) − ẋ*_n), n ≥ 1, give, as one affine
        # map of the reference's velocities ẋ*_1 … ẋ*_{H-1} (scaled for the solver):
        # the linear cost term f, the cone rows' bounds, Q X_a and S·X_a (X_a = Ψ a)
        n_v, n_ce = nu + 4, Ecat.shape[0]
        K = np.vstack(
            [
                np.zeros((2, Psi.shape[1])),
                _F_SCALE * (Z.T @ Q @ Psi),
                -_SCALE * (Ecat @ Psi),
                Q @ Psi,
                _SCALE * Psi,
            ]
        )
        self.K_ref = -h * K
        self.k_const: Array = K @ self.f_aff.ravel()
        self.k_const[n_v : n_v + n_ce] += np.array(g) * _SCALE
        self.s_cone: slice = slice(n_v, n_v + n_ce)
        self.s_QXa = slice(n_v + n_ce, n_v + n_ce + 4 * H)
        self.s_Xa = slice(n_v + n_ce + 4 * H, n_v + n_ce + 8 * H)
        self._ref_key = b""  # the reference the cached k, bounds were computed for: none

    def solve(
        self,
        dx0: list[float],
        g_lr: tuple[float, float],
        xdot_ref: Array,
        py_lo: float,
        py_hi: float,
    ) -> tuple[float | None, str]:
        """Solve this period's QP from δx_0 (floats), the cone edges γ(p_y0) and the reference's
        velocities (H × 4). Returns (J, status), J None when the family is infeasible; the
        solution stays here for ``prediction``."""
        p, h, nu = self.p, self.p.Ts, self.nu
        m0 = self.schedule[0]
        g_l, g_r = g_lr
        G0 = _input_matrix_scalar(self.model, dx0[2], dx0[3], m0, g_l, g_r)
        un, ut = self.u_nom_f
        xr0 = xdot_ref[0].tolist()
        # δx_1 − T_s G_j(x_0) δu_0 = c_1 = δx_0 + T_s (G_j(x_0) ū − ẋ*_0) …
        c1 = [
            _SCALE * (dx0[i] + h * (G0[2 * i] * un + G0[2 * i + 1] * ut - xr0[i])) for i in range(4)
        ]
        rows = [-h * v for v in G0]
        # … and the first step's exact cone row(s) at the measured p_y, on δu_0
        if m0 == "ST":  # v_t ≤ γ_l v_n,  γ_r v_n ≤ v_t
            rows += [-g_l, 1.0, g_r, -1.0]
            g0 = [_SCALE * (-ut + g_l * un), _SCALE * (ut - g_r * un)]
        elif m0 == "SL":
            rows += [g_l, -1.0]
            g0 = [_SCALE * (ut - g_l * un - p.cone_margin)]
        else:
            rows += [-g_r, 1.0]
            g0 = [_SCALE * (-ut + g_r * un - p.cone_margin)]
        b_up, b_lo = self.bupper, self.blower
        self.A.flat[self._idx_first] = rows
        b_up[nu : self.i_cr] = c1 + g0
        b_lo[nu : nu + 4] = c1
        key = xdot_ref.tobytes()
        if key != self._ref_key:  # what the reference gives changes only with it
            self._ref_key = key
            k = self._k = self.k_const + self.K_ref @ xdot_ref[1:].ravel()
            b_up[self.i_cr : self.i_py] = k[self.s_cone]
            py = k[self.s_Xa][3::4]  # S·δp_y,n of the free response
            self._py_max = np.maximum.reduceat(py, self.py_starts)
            self._py_min = np.minimum.reduceat(py, self.py_starts)
        k = self._k
        b_up[self.i_py :] = _SCALE * py_hi - self._py_max
        b_lo[self.i_py :] = _SCALE * py_lo - self._py_min
        if self._new_H:
            self.solver.update(H=self.Hd)
            self._new_H = False
        self.solver.update(f=k[: nu + 4], A=self.A, bupper=b_up, blower=b_lo)
        x, fval, flag, _ = self.solver.solve()
        if flag < 0:  # a stale warm start can fail where a cold start does not
            self.solver.update(sense=self._cold)
            x, fval, flag, _ = self.solver.solve()
        status = _EXIT.get(int(flag), f"daqp exit {flag}")
        if flag < 0 or not math.isfinite(fval):
            self.solver.update(sense=self._cold)  # start the next period from scratch
            return None, status
        self._x, self._k = x, k
        # the full (8): the solver's objective is _COST_SCALE · (J − X_aᵀ Q X_a)
        kappa = float(k[self.s_Xa] @ k[self.s_QXa]) / _SCALE
        return fval / _COST_SCALE + kappa, status

    def prediction(self) -> tuple[Array, Array]:
        """The last solution: δu (H × 2) and δx_1 … δx_H (H × 4), SI units."""
        v = self._x / _SCALE
        X = self.Z @ v[2:] + self._k[self.s_Xa] / _SCALE
        return v[: self.nu].reshape(-1, 2), X.reshape(-1, 4)


def terminal_weight(model: PusherSlider, p: PushControlParams) -> Array:
    """W_H of (8): Table 4's diagonal, or (``riccati_terminal``) the infinite-horizon cost
    to go of the sticking model with W and R, from the discrete algebraic Riccati equation
    on the discretised (x, y, θ) subsystem; p_y is uncontrollable while sticking, so its
    entry is ``riccati_py_weight``."""
    WH = np.diag(np.asarray(p.W_H, dtype=float))
    if not p.riccati_terminal:
        return WH
    from scipy.linalg import solve_discrete_are

    Ad, Bd = model.discretize(*model.linearize(np.zeros(4), p.u_nom, "ST"), p.Ts)
    P3 = solve_discrete_are(Ad[:3, :3], Bd[:3], np.diag(p.W[:3]), np.diag(p.R))
    WH[:3, :3] = 0.5 * (P3 + P3.T)
    WH[3, 3] = p.riccati_py_weight
    return WH


def _input_matrix_scalar(
    model: PusherSlider, theta: float, p_y: float, mode: Mode, g_l: float, g_r: float
) -> list[float]:
    """G_j(x) row-major as 8 floats: the maths of ``PusherSlider.input_matrix`` in scalar
    form (this runs three times per period; ``tests/test_mpc.py`` checks they agree)."""
    c2, px = model.c**2, model.p_x
    den = c2 + px * px + p_y * p_y
    q11, q12, q22 = (c2 + px * px) / den, px * p_y / den, (c2 + p_y * p_y) / den
    ct, st = math.cos(theta), math.sin(theta)
    r11, r12, r21, r22 = (
        ct * q11 - st * q12,
        ct * q12 - st * q22,
        st * q11 + ct * q12,
        st * q12 + ct * q22,
    )
    if mode == "ST":
        return [r11, r12, r21, r22, -p_y / den, px / den, 0.0, 0.0]
    g = g_l if mode == "SL" else g_r
    # Q P with P = [[1, 0], [γ, 0]]: only the first column survives
    return [r11 + r12 * g, 0.0, r21 + r22 * g, 0.0, (-p_y + g * px) / den, 0.0, -g, 1.0]


def family_schedules(H: int, H_m: int) -> tuple[tuple[Mode, ...], ...]:
    """Family (9): all-sticking; H_m sliding-left then sticking; H_m sliding-right then sticking."""

    def run(mode: Mode, n: int) -> tuple[Mode, ...]:
        return tuple(mode for _ in range(n))

    return (run("ST", H), run("SL", H_m) + run("ST", H - H_m), run("SR", H_m) + run("ST", H - H_m))


class FamilyMPC:
    """The controller of (8)–(9) with Algorithm 1 (chattering avoidance)."""

    def __init__(self, params: PushControlParams, model: PusherSlider | None = None):
        self.p = params
        self.model = model if model is not None else params.model()
        data, W_H = model_data(self.model, params), terminal_weight(self.model, params)
        self.qps = [
            _FamilyQP(self.model, params, s, data, W_H)
            for s in family_schedules(params.H, params.H_m)
        ]
        self.prev_mode: Mode | None = None
        self._u_nom = np.asarray(params.u_nom, dtype=float)
        self._u_min = np.array([params.u_n_min, params.u_t_min])
        self._u_max = np.array([params.u_n_max, params.u_t_max])
        self._line_ref = np.tile([params.u_nom[0], 0.0, 0.0, 0.0], (params.H, 1))  # default

    def reset(self) -> None:
        self.prev_mode = None

    def set_model(self, model: PusherSlider) -> None:
        """Use a new model (identified parameters) from the next solve: the three QPs are
        updated in place, not rebuilt."""
        data, W_H = model_data(model, self.p), terminal_weight(model, self.p)
        for qp in self.qps:
            qp.set_model(model, data, W_H)
        self.model = model

    def _bonus(self, p_y: float) -> float:
        """Algorithm 1's ε for the previous mode at the contact coordinate p_y (in the centre-of-
        friction frame). Sticking keeps ``epsilon``. With ``eps_toward_centre`` a slide keeps ε
        only while it carries the contact toward the face centre (SR lowers p_y, SL raises it):
        held beyond, it leaves the contact off-centre on the other side, where going straight
        needs a heading offset and the next correction follows (docs/control.md)."""
        p = self.p
        if self.prev_mode is None:
            return 0.0
        if self.prev_mode == "ST" or not p.eps_toward_centre:
            return p.epsilon
        toward = p_y > 0.0 if self.prev_mode == "SR" else p_y < 0.0
        return p.epsilon if toward else 0.0

    def solve(self, dx0, xdot_ref=None, py_shift: float = 0.0) -> MPCSolution:
        """Decide δu from the deviation δx_0 = [δx, δy, δθ, p_y] in the reference frame.

        ``xdot_ref`` (H × 4): the reference's velocity in its own frame at each step
        (default: the straight line at ū, [ū_n, 0, 0, 0]). ``py_shift``: the contact
        coordinate of δx_0 is p_y − py_shift (the identified centre-of-friction offset);
        the bound |p_y| ≤ λ b/2 stays on the face's own coordinate.
        """
        t0 = time.perf_counter()
        p = self.p
        x0 = np.asarray(dx0, dtype=float).reshape(-1).tolist()
        xdot_ref = self._line_ref if xdot_ref is None else np.asarray(xdot_ref, dtype=float)
        if len(x0) != 4 or not all(math.isfinite(v) for v in x0) or xdot_ref.shape != (p.H, 4):
            return self._stop(t0, ("skipped",) * 3, "bad input: non-finite state or bad reference")
        # the p_y bound cannot be met by a state already beyond it: relax it to the state
        py_face = x0[3] + py_shift
        py_bound = max(p.lam * p.b / 2.0, abs(py_face))
        py_lo, py_hi = -py_bound - py_shift, py_bound - py_shift
        costs: list[float | None] = []
        statuses: list[str] = []
        g_lr = self.model.gamma(x0[3])  # γ(p_y0) of the first step's exact cone rows
        for qp in self.qps:
            cost, status = qp.solve(x0, g_lr, xdot_ref, py_lo, py_hi)
            statuses.append(status)
            costs.append(cost)
        # Algorithm 1: the previous mode's cost lowered by ε
        bonus = self._bonus(x0[3])
        ranked = [
            (c - (bonus if MODES[j] == self.prev_mode else 0.0), j)
            for j, c in enumerate(costs)
            if c is not None
        ]
        if not ranked:
            return self._stop(t0, tuple(statuses), "all families infeasible: safe stop")
        _, best = min(ranked)
        dU, dX = self.qps[best].prediction()
        # never command outside the hard bounds because of solver tolerance
        u = np.clip(self._u_nom + dU[0], self._u_min, self._u_max)
        self.prev_mode = MODES[best]
        return MPCSolution(
            u=u,
            du=u - self._u_nom,
            mode=MODES[best],
            costs=(costs[0], costs[1], costs[2]),
            statuses=(statuses[0], statuses[1], statuses[2]),
            solve_ms=(time.perf_counter() - t0) * 1e3,
            predicted_dx=dX,
            status="ok",
            reason=f"{MODES[best]} family has the lowest cost",
        )

    def _stop(self, t0: float, statuses, reason: str) -> MPCSolution:
        self.prev_mode = None
        return MPCSolution(
            u=np.zeros(2),
            du=-self._u_nom,
            mode=None,
            costs=(None, None, None),
            statuses=tuple(statuses),  # type: ignore[arg-type]
            solve_ms=(time.perf_counter() - t0) * 1e3,
            predicted_dx=None,
            status="infeasible",
            reason=reason,
        )

"""Family-of-modes MPC for the pusher–slider (seed 001 §3.2, problem (8) and family (9)).

Three QPs per control period, one per mode schedule of family (9):

* ``ST``: sticking over the whole horizon;
* ``SL``: sliding left for the first H_m steps, then sticking;
* ``SR``: sliding right for the first H_m steps, then sticking.

Each QP, over ``z = [δu_0 … δu_{H-1}, δx_1 … δx_H]``::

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

Speed: the three OSQP problems are built once. Per period only the first-step entries of A
(G_j(x_0) and the exact cone row), and the vectors l, u change; they are updated in place
and the solve is warm-started. Internally lengths are in mm (variables scaled by 1000) so
that OSQP's absolute tolerances mean something for millimetre-sized deviations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import MODES, Mode, PusherSlider

Array = NDArray[np.float64]

_SCALE = 1000.0  # variables in mm and mm/s inside OSQP
_COST_SCALE = 1.0e4  # OSQP objective = _COST_SCALE · J  (keeps P entries O(0.1–10))
_OK = {"solved", "solved inaccurate"}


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


class _FamilyQP:
    """One schedule's QP, built once; `solve` updates only what changes."""

    def __init__(self, model: PusherSlider, p: PushControlParams, schedule: tuple[Mode, ...]):
        self.model, self.p, self.schedule = model, p, schedule
        H = p.H
        self.u_nom = np.asarray(p.u_nom, dtype=float)
        self.n = 2 * H + 4 * H

        rows, cols, vals, keep, cone_u = self._assemble(model)
        # the sparsity pattern holds every entry that is non-zero for this model or for a
        # different one, so that set_model can update the values in place
        other = PusherSlider(model.a, model.b, 0.7 * model.mu_p + 0.05, c=1.3 * model.c)
        keep = np.logical_or(keep, self._assemble(other)[3])
        self._assemble(model)
        self._keep = keep
        self._rows, self._cols = rows[keep], cols[keep]
        A = sp.csc_matrix((vals[keep], (self._rows, self._cols)), shape=(self.m, self.n))
        A.sort_indices()
        if A.nnz != int(keep.sum()):
            raise RuntimeError("duplicate entries in the constraint pattern")
        # CSC order of the entries (by column, then row): set_model writes A's data directly,
        # gathered from the per-mode model data (``model_data``) through these indices
        self._csc_order = np.lexsort((self._rows, self._cols))
        self._A_src = np.asarray(self._src)[keep][self._csc_order]
        self._cone_src = np.asarray(self._cone_src_list[self.cone_first_rows :])
        lo = np.array([p.u_n_min, p.u_t_min]) - self.u_nom
        hi = np.array([p.u_n_max, p.u_t_max]) - self.u_nom
        self.A_data = A.data.copy()
        self.idx_G = np.array([_csc_pos(A, rr, cc) for rr, cc in self.first_G_pos])
        self.idx_cone = np.array([_csc_pos(A, rr, cc) for rr, cc in self.first_cone_pos])
        self.idx_changing = np.concatenate([self.idx_G, self.idx_cone])

        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.l[self.n_dyn : self.n_dyn + self.n_cone] = -np.inf
        self.u[self.n_dyn : self.n_dyn + self.n_cone] = cone_u
        self.l[self.r_bounds : self.r_py] = np.tile(lo, H) * _SCALE
        self.u[self.r_bounds : self.r_py] = np.tile(hi, H) * _SCALE
        self.py_bound = p.lam * p.b / 2.0
        self.l[self.r_py :] = -self.py_bound * _SCALE
        self.u[self.r_py :] = self.py_bound * _SCALE
        self.P = self._cost(model)
        self.solver = osqp.OSQP()
        self.solver.setup(
            self.P,
            np.zeros(self.n),
            A,
            np.where(np.isfinite(self.l), self.l, -1e30),
            self.u,
            verbose=False,
            # in mm units: 1e-4 mm residuals; without polishing the decision differs from
            # a 1e-9 solve by < 1e-5 m/s and the costs by < 1e-5 (≪ ε), at ~30 % less time
            eps_abs=1e-4,
            eps_rel=1e-4,
            polishing=False,
            warm_starting=True,
            max_iter=4000,
            check_termination=10,
        )
        self.H = H

    def _cost(self, model: PusherSlider, W_H: Array | None = None) -> sp.csc_matrix:
        """P of the QP (scaled): W, R along the horizon and the terminal weight of `model`
        (``W_H`` if given, computed once for the three QPs)."""
        p, H = self.p, self.p.H
        W_H = terminal_weight(model, p) if W_H is None else W_H
        d = np.concatenate([np.tile(p.R, H), np.tile(p.W, H - 1)])
        k = self.n - 4
        ii, jj = np.nonzero(W_H)
        rows = np.concatenate([np.arange(k), k + ii])
        cols = np.concatenate([np.arange(k), k + jj])
        vals = np.concatenate([d, W_H[ii, jj]]) * (2.0 * _COST_SCALE / _SCALE**2)
        return sp.csc_matrix((vals, (rows, cols)), shape=(self.n, self.n))

    def _assemble(self, model: PusherSlider) -> tuple[Array, Array, Array, Array, list[float]]:
        """Every constraint entry for `model` (zeros included, with whether each is
        structurally non-zero), the cone rows' upper bounds and the affine terms; sets the
        row layout and, per entry, its index in ``model_data`` (``_src``), so that
        ``set_model`` gathers new values without this loop. Called at set-up."""
        p, schedule = self.p, self.schedule
        H = p.H
        nu = 2 * H
        iu = lambda n: 2 * n  # noqa: E731 - column of δu_n
        ix = lambda n: nu + 4 * (n - 1)  # noqa: E731 - column of δx_n, n = 1..H
        data, f_nom = model_data(model, p)
        keeps: list[bool] = []
        rows: list[int] = []
        cols: list[int] = []
        src: list[int] = []

        def add(r: int, c: int, k: int, keep: bool = False) -> None:
            rows.append(r)
            cols.append(c)
            src.append(k)
            keeps.append(keep or data[k] != 0.0)

        r = 0
        # dynamics equalities, 4 rows per step
        self.first_G_pos: list[tuple[int, int]] = []
        for n in range(H):
            for i in range(4):
                add(r + i, ix(n + 1) + i, _ONE)
            if n == 0:
                for i in range(4):
                    for k in range(2):
                        add(r + i, iu(0) + k, _ONE, keep=True)  # set per period
                        self.first_G_pos.append((r + i, iu(0) + k))
            else:
                base = _mode_base(schedule[n])
                for i in range(4):
                    for j in range(4):
                        add(r + i, ix(n) + j, base + _AD + 4 * i + j)
                    for k in range(2):
                        add(r + i, iu(n) + k, base + _BD + 2 * i + k)
            r += 4
        self.n_dyn = r
        # motion-cone rows
        self.first_cone_pos: list[tuple[int, int]] = []
        cone_src: list[int] = []
        m0 = schedule[0]
        n_first = 2 if m0 == "ST" else 1
        for i in range(n_first):
            for k in range(2):
                add(r + i, iu(0) + k, _ONE, keep=True)  # set per period
                self.first_cone_pos.append((r + i, iu(0) + k))
            cone_src.append(_ZERO)
        r += n_first
        self.cone_first_rows = n_first
        for n in range(1, H):
            base = _mode_base(schedule[n])
            for i in range(2 if schedule[n] == "ST" else 1):
                for j in range(4):
                    add(r, ix(n) + j, base + _E + 4 * i + j)
                for k in range(2):
                    add(r, iu(n) + k, base + _D + 2 * i + k)
                cone_src.append(base + _G + i)
                r += 1
        self.n_cone = r - self.n_dyn
        # input bounds
        self.r_bounds = r
        for n in range(H):
            for k in range(2):
                add(r, iu(n) + k, _ONE)
                r += 1
        # contact-position bounds
        self.r_py = r
        for n in range(1, H + 1):
            add(r, ix(n) + 3, _ONE)
            r += 1
        self.m = r
        self._src = src
        self._cone_src_list = cone_src
        self._set_affine(f_nom)
        vals = data[np.asarray(src)]
        cone_u = (data[np.asarray(cone_src)] * _SCALE).tolist()
        return np.array(rows), np.array(cols), vals, np.array(keeps), cone_u

    def _set_affine(self, f_nom: dict[Mode, Array]) -> None:
        """The constant affine part of the dynamics for n ≥ 1: T_s f_j(x*, ū)."""
        self.f_nom = f_nom
        self.f_aff = np.zeros((self.p.H, 4))
        for n in range(1, self.p.H):
            self.f_aff[n] = self.p.Ts * f_nom[self.schedule[n]]

    def set_model(
        self,
        model: PusherSlider,
        data: tuple[Array, dict[Mode, Array]] | None = None,
        W_H: Array | None = None,
    ) -> None:
        """Take a new model (identified c, μ_p): the constraint values, the cone rows' bounds,
        the affine terms and the terminal cost are updated in the existing OSQP problem (no
        new set-up). ``data`` (``model_data``) and ``W_H`` may be passed in, computed once
        for the three QPs."""
        vec, f_nom = model_data(model, self.p) if data is None else data
        A_data = vec[self._A_src]
        self.model = model
        self.u[self.n_dyn + self.cone_first_rows : self.n_dyn + self.n_cone] = (
            vec[self._cone_src] * _SCALE
        )
        self._set_affine(f_nom)
        P = self._cost(model, W_H)
        if P.nnz != self.P.nnz:
            raise RuntimeError("the terminal cost changed its sparsity pattern")
        self.P = P
        self.solver.update(Ax=A_data, Px=sp.triu(P, format="csc").data)

    def solve(
        self, dx0: Array, x0_local: Array, xdot_ref: Array, py_lo: float, py_hi: float
    ) -> tuple[tuple[float, Array] | None, str]:
        p, h = self.p, self.p.Ts
        m0 = self.schedule[0]
        g_l, g_r = self.model.gamma(float(x0_local[3]))
        G0 = _input_matrix_scalar(self.model, float(x0_local[2]), float(x0_local[3]), m0, g_l, g_r)
        un, ut = self.u_nom
        # first-step entries of A: −T_s G_j(x_0), then the exact cone row(s) at the measured p_y
        if m0 == "ST":  # v_t ≤ γ_l v_n,  γ_r v_n ≤ v_t
            D0 = [-g_l, 1.0, g_r, -1.0]
            g0 = [-ut + g_l * un, ut - g_r * un]
        elif m0 == "SL":
            D0 = [g_l, -1.0]
            g0 = [ut - g_l * un - p.cone_margin]
        else:
            D0 = [-g_r, 1.0]
            g0 = [-ut + g_r * un - p.cone_margin]
        Ax = np.array([-h * v for v in G0] + D0)
        # right-hand sides
        rhs = self.f_aff - h * xdot_ref
        Gu = np.array([G0[2 * i] * un + G0[2 * i + 1] * ut for i in range(4)])
        rhs[0] = dx0 + h * (Gu - xdot_ref[0])
        rhs_s = rhs.ravel() * _SCALE
        self.l[: self.n_dyn] = rhs_s
        self.u[: self.n_dyn] = rhs_s
        nc = self.cone_first_rows
        self.u[self.n_dyn : self.n_dyn + nc] = np.asarray(g0) * _SCALE
        self.l[self.r_py :] = py_lo * _SCALE
        self.u[self.r_py :] = py_hi * _SCALE
        self.solver.update(Ax=Ax, Ax_idx=self.idx_changing, l=self.l, u=self.u)
        res = self.solver.solve(raise_error=False)  # infeasible families are expected
        status = str(res.info.status)
        if status not in _OK or res.x is None or not np.all(np.isfinite(res.x)):
            return None, status
        z = res.x / _SCALE
        cost = float(z @ (self.P @ z)) * _SCALE**2 / (2.0 * _COST_SCALE)
        return (cost, z), status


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


# layout of ``model_data``: two constants, then per mode (MODES order) −Ā (4×4), −B̄ (4×2),
# the cone rows E (2×4), D (2×2) and g (2) of (7), a sliding mode's second row zero
_ZERO, _ONE = 0, 1
_AD, _BD, _E, _D, _G = 0, 16, 24, 32, 36
_PER_MODE = 38


def _mode_base(mode: Mode) -> int:
    return 2 + _PER_MODE * MODES.index(mode)


def model_data(model: PusherSlider, p: PushControlParams) -> tuple[Array, dict[Mode, Array]]:
    """Every model-dependent number of the QPs, at the nominal (x* = 0, ū): the forward-Euler
    matrices (6) and the linearised cone rows (7) of each mode as one flat vector (layout
    above), and the nominal velocities f_j(x*, ū)."""
    x_nom = np.zeros(4)
    u_nom = np.asarray(p.u_nom, dtype=float)
    vec = np.zeros(2 + _PER_MODE * len(MODES))
    vec[_ONE] = 1.0
    f_nom: dict[Mode, Array] = {}
    for mode in MODES:
        base = _mode_base(mode)
        Ad, Bd = model.discretize(*model.linearize(x_nom, u_nom, mode), p.Ts)
        E, D, g = model.cone_constraints(x_nom, u_nom, mode, p.cone_margin)
        vec[base + _AD : base + _BD] = -Ad.ravel()
        vec[base + _BD : base + _E] = -Bd.ravel()
        vec[base + _E : base + _E + E.size] = E.ravel()
        vec[base + _D : base + _D + D.size] = D.ravel()
        vec[base + _G : base + _G + g.size] = g
        f_nom[mode] = model.xdot_mode(x_nom, u_nom, mode)
    return vec, f_nom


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


def _csc_pos(A: sp.csc_matrix, r: int, c: int) -> int:
    start, end = A.indptr[c], A.indptr[c + 1]
    hit = np.nonzero(A.indices[start:end] == r)[0]
    if hit.size != 1:
        raise RuntimeError(f"entry ({r}, {c}) missing from the sparsity pattern")
    return int(start + hit[0])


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
        self.qps = [
            _FamilyQP(self.model, params, s) for s in family_schedules(params.H, params.H_m)
        ]
        self.prev_mode: Mode | None = None

    def reset(self) -> None:
        self.prev_mode = None

    def set_model(self, model: PusherSlider) -> None:
        """Use a new model (identified parameters) from the next solve: the three QPs are
        updated in place, not rebuilt."""
        data, W_H = model_data(model, self.p), terminal_weight(model, self.p)
        for qp in self.qps:
            qp.set_model(model, data, W_H)
        self.model = model

    def _keeps_bonus(self, p_y: float) -> bool:
        """Whether the previous mode still gets Algorithm 1's ε. With ``eps_toward_centre`` a
        slide keeps it only while it carries the contact toward the face centre (SR lowers p_y,
        SL raises it): held beyond, it leaves the contact off-centre on the other side, where
        going straight needs a heading offset and the next correction follows (docs/control.md)."""
        if not self.p.eps_toward_centre or self.prev_mode in (None, "ST"):
            return True
        return p_y > 0.0 if self.prev_mode == "SR" else p_y < 0.0

    def solve(self, dx0, xdot_ref=None, py_shift: float = 0.0) -> MPCSolution:
        """Decide δu from the deviation δx_0 = [δx, δy, δθ, p_y] in the reference frame.

        ``xdot_ref`` (H × 4): the reference's velocity in its own frame at each step
        (default: the straight line at ū, [ū_n, 0, 0, 0]). ``py_shift``: the contact
        coordinate of δx_0 is p_y − py_shift (the identified centre-of-friction offset);
        the bound |p_y| ≤ λ b/2 stays on the face's own coordinate.
        """
        t0 = time.perf_counter()
        p = self.p
        dx0 = np.asarray(dx0, dtype=float)
        if xdot_ref is None:
            xdot_ref = np.tile([p.u_nom[0], 0.0, 0.0, 0.0], (p.H, 1))
        xdot_ref = np.asarray(xdot_ref, dtype=float)
        if not np.all(np.isfinite(dx0)) or xdot_ref.shape != (p.H, 4):
            return self._stop(t0, ("skipped",) * 3, "bad input: non-finite state or bad reference")
        # the p_y bound cannot be met by a state already beyond it: relax it to the state
        py_face = float(dx0[3]) + py_shift
        py_bound = max(p.lam * p.b / 2.0, abs(py_face))
        py_lo, py_hi = -py_bound - py_shift, py_bound - py_shift
        costs: list[float | None] = []
        statuses: list[str] = []
        sols = []
        for qp in self.qps:
            out, status = qp.solve(dx0, dx0, xdot_ref, py_lo, py_hi)
            statuses.append(status)
            costs.append(None if out is None else out[0])
            sols.append(None if out is None else out[1])
        # Algorithm 1: the previous mode's cost lowered by ε
        bonus = p.epsilon if self._keeps_bonus(float(dx0[3])) else 0.0
        ranked = [
            (c - (bonus if MODES[j] == self.prev_mode else 0.0), j)
            for j, c in enumerate(costs)
            if c is not None
        ]
        if not ranked:
            return self._stop(t0, tuple(statuses), "all families infeasible: safe stop")
        _, best = min(ranked)
        z = sols[best]
        assert z is not None
        du = z[:2].copy()
        u = self.p_u_nom + du
        # never command outside the hard bounds because of solver tolerance
        u = np.clip(u, [p.u_n_min, p.u_t_min], [p.u_n_max, p.u_t_max])
        self.prev_mode = MODES[best]
        return MPCSolution(
            u=u,
            du=u - self.p_u_nom,
            mode=MODES[best],
            costs=(costs[0], costs[1], costs[2]),
            statuses=(statuses[0], statuses[1], statuses[2]),
            solve_ms=(time.perf_counter() - t0) * 1e3,
            predicted_dx=z[2 * p.H :].reshape(p.H, 4),
            status="ok",
            reason=f"{MODES[best]} family has the lowest cost",
        )

    @property
    def p_u_nom(self) -> Array:
        return np.asarray(self.p.u_nom, dtype=float)

    def _stop(self, t0: float, statuses, reason: str) -> MPCSolution:
        self.prev_mode = None
        return MPCSolution(
            u=np.zeros(2),
            du=-self.p_u_nom,
            mode=None,
            costs=(None, None, None),
            statuses=tuple(statuses),  # type: ignore[arg-type]
            solve_ms=(time.perf_counter() - t0) * 1e3,
            predicted_dx=None,
            status="infeasible",
            reason=reason,
        )

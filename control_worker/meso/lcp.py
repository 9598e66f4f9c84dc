"""Linear complementarity: a lexicographic Lemke solver, and a warm-start by basis reuse.

Find z >= 0 with w = M z + q >= 0 and z.w = 0. No maintained Python package ships a working
Lemke (lemkelcp is broken on Python 3; quantecon pulls numba), so this is a small tableau
implementation. Lexicographic ratio tests (Cottle–Pang–Stone, sec. 4.4) make it terminate on
degenerate problems — which ours are: two-point sticking is statically indeterminate.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv

PIVOT_TOL = 1e-9  # relative to the largest entry of the entering column


@dataclass(frozen=True)
class LcpResult:
    """Solution of one LCP; ``basis[i]`` is True where z_i (not w_i) is basic."""

    success: bool
    reason: str
    z: np.ndarray
    w: np.ndarray
    pivots: int
    basis: tuple[bool, ...] = ()


def _lex_min_row(T: np.ndarray, col: np.ndarray, rows: np.ndarray, n: int) -> int:
    """Row among ``rows`` whose vector (rhs, B^-1 row) / col is lexicographically smallest."""
    cand = list(rows)
    # first key: the ratio of right-hand sides; then the columns of B^-1 (the w block)
    keys = [T[:, -1]] + [T[:, j] for j in range(n)]
    for key in keys:
        ratios = key[cand] / col[cand]
        best = ratios.min()
        scale = max(1.0, abs(best))
        cand = [r for r, v in zip(cand, ratios, strict=True) if v <= best + 1e-9 * scale]
        if len(cand) == 1:
            break
    return cand[0]


def lemke(M: np.ndarray, q: np.ndarray, max_pivots: int | None = None) -> LcpResult:
    """Solve the LCP (M, q) by Lemke's complementary pivoting with covering vector 1."""
    M = np.asarray(M, dtype=float)
    q = np.asarray(q, dtype=float)
    n = q.size
    # rounding-level negatives (e.g. a tangential rate of 1e-12 from θ = 1e-17) count as zero:
    # starting Lemke on them only walks a degenerate path
    if q.min(initial=0.0) >= -1e-12 * max(1.0, float(np.abs(q).max(initial=0.0))):
        return LcpResult(True, "trivial", np.zeros(n), q.copy(), 0, (False,) * n)
    max_pivots = max_pivots or 50 * (n + 1)
    # columns: w (0..n-1), z (n..2n-1), z0 (2n), rhs.  The tableau B^-1 [I -M -1 q] is rebuilt
    # from the original data at every pivot (n is small): rounding then cannot accumulate along
    # the degenerate pivot paths that two-point sticking produces.
    A = np.hstack([np.eye(n), -M, -np.ones((n, 1)), q[:, None]])
    T = A.copy()
    basis = list(range(n))
    z0 = 2 * n
    # z0's column is -1 in every row, so the leaving row is the lexicographic minimum of (q, I)
    r = _lex_min_row(T, -T[:, z0], np.arange(n), n)
    entering = z0
    pivots = 0
    while pivots < max_pivots:
        leaving = basis[r]
        basis[r] = entering
        pivots += 1
        _, _, T, info = dgesv(A[:, basis], A)
        if info != 0:
            return LcpResult(False, "singular basis", np.zeros(n), q.copy(), pivots)
        if leaving == z0:
            break
        entering = leaving + n if leaving < n else leaving - n  # the complement enters
        col = T[:, entering]
        rows = np.nonzero(col > PIVOT_TOL * max(1.0, float(np.abs(col).max())))[0]
        if rows.size == 0:
            return LcpResult(
                False, "secondary ray: no solution found", np.zeros(n), q.copy(), pivots
            )
        r = _lex_min_row(T, col, rows, n)
    else:
        return LcpResult(
            False, f"no termination after {max_pivots} pivots", np.zeros(n), q.copy(), pivots
        )
    x = np.zeros(2 * n + 1)
    x[basis] = T[:, -1]
    z = np.maximum(x[n : 2 * n], 0.0)
    w = M @ z + q
    return LcpResult(
        True, "solved", z, w, pivots, tuple(n <= b < 2 * n for b in basis_sorted(basis, n))
    )


def basis_sorted(basis: list[int], n: int) -> list[int]:
    """Map the final basis to one variable index per complementary pair (w_i -> i, z_i -> n+i)."""
    out = list(range(n))
    for b in basis:
        if b < n:
            out[b] = b
        elif b < 2 * n:
            out[b - n] = b
    return out


@functools.lru_cache(maxsize=256)
def _basis_index(zbasic: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the basic z and the mask of the basic w.

    Cached: a time step reuses a handful of bases.
    """
    idx = np.flatnonzero(zbasic)
    free = ~np.array(zbasic, dtype=bool)
    idx.flags.writeable = free.flags.writeable = False
    return idx, free


def solve_with_basis(M: np.ndarray, q: np.ndarray, zbasic: tuple[bool, ...]) -> LcpResult | None:
    """Try a known complementary basis (e.g. the previous time step's): exact when it is feasible.

    Returns None when the basis is singular or infeasible for (M, q); the caller then runs Lemke.
    """
    n = q.size
    if len(zbasic) != n:
        return None
    idx, free = _basis_index(tuple(zbasic))
    z = np.zeros(n)
    if idx.size:
        Mbb = M[idx[:, None], idx]
        _, _, zb, info = dgesv(
            Mbb, -q[idx]
        )  # LAPACK directly: np.linalg.solve's checks cost more here
        if info != 0 or not np.isfinite(zb).all() or zb.min() < -1e-10:
            return None
        z[idx] = np.maximum(zb, 0.0)
    w = M @ z + q
    scale = max(1.0, float(np.abs(q).max()))
    if w[free].min(initial=0.0) < -1e-10 * scale:
        return None
    return LcpResult(True, "warm basis", z, w, 0, tuple(zbasic))


def complementarity_residual(M: np.ndarray, q: np.ndarray, z: np.ndarray) -> float:
    """max(|z_i w_i|, -min(z), -min(w)): zero for an exact LCP solution."""
    w = M @ z + q
    return float(max(np.abs(z * w).max(initial=0.0), -z.min(initial=0.0), -w.min(initial=0.0)))

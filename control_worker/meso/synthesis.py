"""Robust-input synthesis of seed 000 §IV-C, and the "maximal uncertainty" worlds it tests.

The input box is sampled with a low-dispersion Sobol set (scipy ``qmc``, scrambled with a fixed seed
so runs are reproducible); round k uses the first 2^(k·d) points, whose per-axis dispersion halves
each round. Rounds stop once the dispersion reaches the actuation bound. Within a round, new points
are tried cheapest first. The first input admissible at the nominal state and parameters AND under
every maximal-uncertainty world is returned. Without a robust test (the nominal plan the verify
command compares against) the search runs to the final dispersion and returns the cheapest input
admissible at nominal: what a planner that trusts the model picks.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from control_worker.meso.params import MesoParams, MesoUncertainty

MAX_POINTS = 256  # per input space; keeps a plan to seconds (said in the result when hit)


@dataclass(frozen=True)
class SynthesisResult:
    success: bool
    reason: str
    u: tuple[float, ...] | None  # the chosen input (continuous coordinates)
    tested: int  # inputs simulated at nominal
    robust_tested: int  # inputs simulated under the maximal uncertainties
    dispersion: float  # final per-axis dispersion relative to the box (max over axes)


@dataclass(frozen=True)
class World:
    """One 'maximal uncertainty' corner: parameters plus pose/actuation offsets (µm, rad)."""

    params: MesoParams
    d_pose: tuple[float, float, float]  # true − predicted part pose
    dtp_err: tuple[float, float]
    stp_err: tuple[float, float]


def corner_worlds(
    nominal: MesoParams, unc: MesoUncertainty, box: tuple[float, float, float], use_stp: bool
) -> list[World]:
    """Extreme worlds: μ at both ends, e_θ/e_x at both extremes, α at ±bound, part pose at the
    corners of ``box`` in (y, θ) (x only sets the standoff), probe y errors at ±actuation."""
    r = unc.damping_rel
    out = []
    mus = sorted({unc.mu_lo, unc.mu_hi})
    damp = [(1 - r, 1 + r), (1 + r, 1 - r)] if r > 0 else [(1.0, 1.0)]
    alphas = sorted({-unc.misalign, unc.misalign})
    dys = sorted({-box[1], box[1]})
    dths = sorted({-box[2], box[2]})
    acts = sorted({-unc.actuation, unc.actuation})
    stps = acts if use_stp else [0.0]
    for mu, (fx, fth), a, dy, dth, ad, ast in itertools.product(
        mus, damp, alphas, dys, dths, acts, stps
    ):
        p = nominal.with_(
            mu=mu,
            e_x=nominal.e_x * fx,
            e_y=nominal.e_y * fx,
            e_theta=nominal.e_theta * fth,
            misalign=a,
        )
        out.append(World(p, (box[0], dy, dth), (0.0, ad), (0.0, ast)))
    return out


def first_admissible(
    lo: Sequence[float],
    hi: Sequence[float],
    resolution: float,
    nominal_ok: Callable[[tuple[float, ...]], bool],
    robust_ok: Callable[[tuple[float, ...]], bool] | None,
    cost: Callable[[tuple[float, ...]], float],
) -> SynthesisResult:
    """Halve the sampling dispersion until it reaches ``resolution``; return the first input that
    passes ``nominal_ok`` and (unless None) ``robust_ok``."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    d = lo_a.size
    span = hi_a - lo_a
    if np.any(span < 0):
        return SynthesisResult(False, "empty input box", None, 0, 0, math.nan)
    seen = 0
    tested = robust_tested = 0
    best: tuple[float, ...] | None = None  # nominal-only search: the cheapest admissible input
    k = 1
    disp = 1.0
    while True:
        m = min(k * d, int(math.log2(MAX_POINTS)))
        n = 2**m
        # the same seeded scrambled net each round: its first `seen` points were tried already
        pts = qmc.Sobol(d, scramble=True, seed=0).random_base2(m)[seen:]
        cell = 1.0 / 2**k
        seen = n
        cand = [tuple(float(v) for v in lo_a + p * span) for p in pts]
        cand.sort(key=cost)
        for u in cand:
            tested += 1
            if not nominal_ok(u):
                continue
            if robust_ok is None:
                best = u if best is None or cost(u) < cost(best) else best
                continue
            robust_tested += 1
            if robust_ok(u):
                return SynthesisResult(True, "robust", u, tested, robust_tested, disp)
        disp = 0.5 * cell
        if float((span * disp).max(initial=0.0)) <= resolution or n >= MAX_POINTS:
            if robust_ok is None and best is not None:
                return SynthesisResult(
                    True, "cheapest input admissible at nominal", best, tested, 0, disp
                )
            why = (
                "dispersion reached the actuation bound"
                if n < MAX_POINTS
                else f"{MAX_POINTS} samples"
            )
            what = "robust" if robust_ok is not None else "admissible"
            return SynthesisResult(
                False,
                f"no {what} motion ({why}; {tested} inputs tried)",
                None,
                tested,
                robust_tested,
                disp,
            )
        k += 1

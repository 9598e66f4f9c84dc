"""Meso-scale mechanics: Lemke, mode enumeration and the reference note's oracle table (§3.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_worker.meso.lcp import complementarity_residual, lemke
from control_worker.meso.mechanics import (
    Contact,
    build_lcp,
    enumerate_modes,
    solve_step,
    tip_contacts,
)
from control_worker.meso.params import MesoParams, PartGeometry

# the note's frame: part x along the LONG side (a = 808), y along the short side (b = 418.5)
NOTE = MesoParams(part=PartGeometry(hx=808.0, hy=418.5))
Q0 = np.zeros(3)


def _contact(p, n, u, mu=0.3, gap=0.0, label="c"):
    return Contact(
        np.array(p, float), np.array(n, float), gap, np.array(u, float), mu, "tip", label
    )


# id: (contacts, mu, expected (vx µm/s, vy µm/s, ω mrad/s))
# reference note §3.2, ρ² = 376 903.5 µm²
ORACLE = {
    "S1": ([((808, 0), (-1, 0), (-10, 0))], 0.3, (-10.0, 0.0, 0.0)),
    "S2": ([((808, 300), (-1, 0), (-10, 0))], 0.3, (-9.1963, -2.1647, 2.6791)),
    "S3": ([((808, 300), (-1, 0), (-10, 0))], 0.2, (-9.0077, -1.8015, 3.3077)),
    "S3p": ([((808, 300), (-1, 0), (-10, 0))], 0.05, (-8.2875, -0.4144, 5.7080)),
    "S4": ([((808, 418.5), (-1, 0), (-10, 0))], 0.3, (-8.3645, -2.5093, 3.9081)),
    "L1": ([((0, -418.5), (0, 1), (0, 10))], 0.3, (0.0, 10.0, 0.0)),
    "L2": ([((400, -418.5), (0, 1), (0, 10))], 0.3, (-2.3233, 7.7443, 5.6392)),
    "L3": ([((808, -418.5), (0, 1), (0, 10))], 0.3, (-1.2180, 4.0600, 7.3514)),
    "D1": (
        [((-600, -418.5), (0, 1), (0, 10)), ((600, -418.5), (0, 1), (0, 10))],
        0.3,
        (0.0, 10.0, 0.0),
    ),
    "D2": (
        [((-600, -418.5), (0, 1), (2, 10)), ((600, -418.5), (0, 1), (2, 10))],
        0.3,
        (2.0, 10.0, 0.0),
    ),
    "D3": (
        [((-600, -418.5), (0, 1), (5, 10)), ((600, -418.5), (0, 1), (5, 10))],
        0.3,
        (3.0, 10.0, 0.0),
    ),
    "D4": (
        [((808, -300), (-1, 0), (-10, 0)), ((808, 300), (-1, 0), (-10, 0))],
        0.3,
        (-10.0, 0.0, 0.0),
    ),
}


def _solve(case, params=NOTE, h=1.0):
    specs, mu, _ = ORACLE[case]
    cts = [_contact(p, n, u, mu, label=f"c{i}") for i, (p, n, u) in enumerate(specs)]
    return (
        cts,
        solve_step(cts, Q0, params.with_(mu=mu), h),
        enumerate_modes(cts, Q0, params.with_(mu=mu), h),
    )


@pytest.mark.parametrize("case", sorted(ORACLE))
def test_oracle_velocities_lemke_and_enumeration(case):
    _, lcp, enum = _solve(case)
    want = np.array(ORACLE[case][2])
    for res in (lcp, enum):
        assert res.success, res.reason
        got = res.v * np.array([1.0, 1.0, 1e3])
        # the note prints 4 decimals (its S3′ ω reads 5.7080 where we get 5.70821: 3e-4 on ω)
        assert np.all(np.abs(got - want) <= np.array([6e-5, 6e-5, 3e-4]))
    # velocities agree between the two solvers (forces may not, in the two-point cases)
    np.testing.assert_allclose(lcp.v, enum.v, atol=1e-9)


@pytest.mark.parametrize("case", sorted(ORACLE))
def test_oracle_complementarity(case):
    specs, mu, _ = ORACLE[case]
    cts = [_contact(p, n, u, mu) for p, n, u in specs]
    M, q, *_ = build_lcp(cts, Q0, NOTE.with_(mu=mu), 1.0, NOTE.part.hy)
    res = lemke(M, q)
    assert res.success
    assert complementarity_residual(M, q, res.z) <= 1e-9


def test_sliding_and_sticking_modes():
    assert _solve("S2")[1].modes == ("stick",)
    assert _solve("S3")[1].modes[0].startswith("slide")
    assert _solve("D1")[1].modes == ("stick", "stick")
    assert all(m.startswith("slide") for m in _solve("D3")[1].modes)


@pytest.mark.parametrize("case", ["S2", "S3", "L2", "D3"])
@pytest.mark.parametrize("c", [1 / 7.3, 3.0, 250.0])
def test_scale_invariance_in_E(case, c):
    base = _solve(case)[1].v
    scaled = NOTE.with_(e_x=NOTE.e_x * c, e_y=NOTE.e_y * c, e_theta=NOTE.e_theta * c)
    np.testing.assert_allclose(_solve(case, scaled)[1].v, base, atol=1e-9)


@pytest.mark.parametrize("case", ["S2", "S3", "S3p"])
def test_mirror_symmetry(case):
    specs, mu, _ = ORACLE[case]
    mirrored = [_contact((p[0], -p[1]), (n[0], -n[1]), (u[0], -u[1]), mu) for p, n, u in specs]
    v = solve_step(mirrored, Q0, NOTE.with_(mu=mu), 1.0).v
    v0 = _solve(case)[1].v
    np.testing.assert_allclose(v, [v0[0], -v0[1], -v0[2]], atol=1e-12)


def test_sticking_threshold_matches_closed_form():
    # μ*(s) = d|s|/(ρ² + d²): short face d = a, s = 300 µm -> 0.2354 (note §3.2)
    rho2 = NOTE.rho2
    mu_star = 808 * 300 / (rho2 + 808**2)
    assert mu_star == pytest.approx(0.2354, abs=1e-4)
    for dmu, mode in ((1e-4, "stick"), (-1e-4, "slide")):
        c = [_contact((808, 300), (-1, 0), (-10, 0), mu=mu_star + dmu)]
        assert solve_step(c, Q0, NOTE, 1.0).modes[0].startswith(mode)


def test_tip_geometry_gap_and_normal():
    part = NOTE.part
    cts = tip_contacts(Q0, np.array([900.0, 100.0]), np.zeros(2), 0.3, part, reach=100.0, label="t")
    assert len(cts) == 1 and cts[0].gap == pytest.approx(92.0)
    np.testing.assert_allclose(cts[0].normal, [-1, 0], atol=1e-12)
    # the same tip seen from a part turned by 90°: the long face now faces +x at 418.5
    q = np.array([0.0, 0.0, math.pi / 2])
    cts = tip_contacts(q, np.array([450.0, 100.0]), np.zeros(2), 0.3, part, reach=100.0, label="t")
    assert any(c.gap == pytest.approx(450.0 - 418.5) for c in cts)


def test_gap_closes_within_one_step_only_when_reached():
    # a tip 5 µm away moving at 10 µm/s: with h = 0.2 s it cannot touch, with h = 1 s it pushes
    c = [_contact((813, 0), (-1, 0), (-10, 0), gap=5.0)]
    assert np.allclose(solve_step(c, Q0, NOTE, 0.2).v, 0.0)
    v = solve_step(c, Q0, NOTE, 1.0).v
    assert v[0] == pytest.approx(-5.0)  # only the last 5 µm of the step push the part


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 8), st.integers(0, 10_000))
def test_lemke_psd_complementarity(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    S = rng.normal(size=(n, n))
    M = A @ A.T + (S - S.T) + 1e-3 * np.eye(n)  # positive definite (plus skew): always solvable
    q = rng.normal(size=n)
    res = lemke(M, q)
    assert res.success
    assert complementarity_residual(M, q, res.z) <= 1e-9


def test_lemke_reports_infeasible():
    res = lemke(np.array([[0.0]]), np.array([-1.0]))  # w = -1 whatever z is
    assert not res.success and "ray" in res.reason

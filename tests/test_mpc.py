"""The family-of-modes MPC: QP assembly checked against an independent solve, Algorithm 1,
infeasibility handling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize

from control_worker.push.mpc import FamilyMPC, family_schedules
from control_worker.push.params import TABLE4_MU_P, PushControlParams
from control_worker.push.pusher_slider import MODES


def test_family_nine():
    fam = family_schedules(5, 2)
    assert fam[0] == ("ST",) * 5
    assert fam[1] == ("SL", "SL", "ST", "ST", "ST")
    assert fam[2] == ("SR", "SR", "ST", "ST", "ST")


def _reference_cost(p: PushControlParams, schedule, dx0, xdot_ref, WH=None):
    """Problem (8) condensed onto δu and solved by SLSQP — written independently of mpc.py."""
    m = p.model()
    H, h = p.H, p.Ts
    u_nom = np.array(p.u_nom)
    lin = {md: m.discretize(*m.linearize(np.zeros(4), u_nom, md), h) for md in MODES}
    f_nom = {md: m.xdot_mode(np.zeros(4), u_nom, md) for md in MODES}
    W, R = np.diag(p.W), np.diag(p.R)
    WH = np.diag(p.W_H) if WH is None else WH

    def rollout(du):
        du = du.reshape(H, 2)
        xs = []
        G0 = m.input_matrix(dx0, schedule[0])
        x = dx0 + h * (G0 @ (u_nom + du[0]) - xdot_ref[0])
        xs.append(x)
        for n in range(1, H):
            Ad, Bd = lin[schedule[n]]
            x = Ad @ x + Bd @ du[n] + h * (f_nom[schedule[n]] - xdot_ref[n])
            xs.append(x)
        return np.array(xs), du

    def cost(z):
        xs, du = rollout(z)
        J = sum(xs[n] @ W @ xs[n] for n in range(H - 1)) + xs[-1] @ WH @ xs[-1]
        return float(J + sum(d @ R @ d for d in du))

    def ineq(z):  # ≥ 0 form
        xs, du = rollout(z)
        out = []
        g_l, g_r = m.gamma(dx0[3])
        u0 = u_nom + du[0]
        if schedule[0] == "ST":
            out += [g_l * u0[0] - u0[1], u0[1] - g_r * u0[0]]
        elif schedule[0] == "SL":
            out += [u0[1] - g_l * u0[0] - p.cone_margin]
        else:
            out += [g_r * u0[0] - u0[1] - p.cone_margin]
        for n in range(1, H):
            E, D, g = m.cone_constraints(np.zeros(4), u_nom, schedule[n], p.cone_margin)
            out += list(g - E @ xs[n - 1] - D @ du[n])
        bound = max(p.lam * p.b / 2, abs(dx0[3]))
        out += list(bound - np.abs(xs[:, 3]))
        return np.array(out)

    lo = np.tile(np.array([p.u_n_min, p.u_t_min]) - u_nom, H)
    hi = np.tile(np.array([p.u_n_max, p.u_t_max]) - u_nom, H)
    best = None
    for start in (np.zeros(2 * H), np.tile([0.0, 0.01 if schedule[0] == "SL" else -0.01], H)):
        res = minimize(
            cost,
            np.clip(start, lo, hi),
            method="SLSQP",
            bounds=list(zip(lo, hi, strict=True)),
            constraints=[{"type": "ineq", "fun": ineq}],
            options={"ftol": 1e-14, "maxiter": 500},
        )
        if res.success and (best is None or res.fun < best.fun):
            best = res
    assert best is not None
    return best.fun, best.x[:2]


@pytest.mark.parametrize(
    "dx0", [np.array([-0.002, 0.004, 0.03, 0.01]), np.array([0.001, -0.003, -0.05, -0.015])]
)
def test_qp_matches_independent_solve(dx0):
    p = replace(PushControlParams(), H=6, H_m=2, riccati_terminal=False)  # Table 4's W_H
    mpc = FamilyMPC(p)
    xdot_ref = np.tile([p.u_nom[0], 0, 0, 0], (p.H, 1))
    xdot_ref[4:] = 0.0  # the reference stops inside the horizon
    sol = mpc.solve(dx0, xdot_ref)
    for j, sched in enumerate(family_schedules(p.H, p.H_m)):
        J_ref, du_ref = _reference_cost(p, sched, dx0, xdot_ref)
        assert sol.costs[j] is not None
        assert sol.costs[j] == pytest.approx(J_ref, rel=2e-3, abs=1e-7)
    best = int(np.argmin(sol.costs))
    _, du_best = _reference_cost(p, family_schedules(p.H, p.H_m)[best], dx0, xdot_ref)
    np.testing.assert_allclose(sol.du, du_best, atol=2e-4)
    assert sol.mode == MODES[best]


def test_algorithm1_keeps_previous_mode_within_epsilon():
    dx0 = np.array([0.0, 0.002, 0.02, 0.004])
    p0 = replace(PushControlParams(), H=8, epsilon=0.0, eps_toward_centre=False)  # the seed's
    free = FamilyMPC(p0).solve(dx0)
    costs = np.array(free.costs, dtype=float)
    order = np.argsort(costs)
    gap = costs[order[1]] - costs[order[0]]
    runner_up = MODES[order[1]]
    # ε just above the gap: the previous mode (the runner-up) wins
    sticky = FamilyMPC(replace(p0, epsilon=gap * 1.5 + 1e-9))
    sticky.prev_mode = runner_up
    assert sticky.solve(dx0).mode == runner_up
    # ε below the gap: the cheaper family still wins
    loose = FamilyMPC(replace(p0, epsilon=gap * 0.5))
    loose.prev_mode = runner_up
    assert loose.solve(dx0).mode == MODES[order[0]]


def test_a_slide_keeps_its_bonus_only_toward_the_face_centre():
    dx0 = np.array([0.0, 0.0, 0.0, 0.004])  # on the line, contact 4 mm above the centre
    # at Table 4's μ_sp the stick is the cheapest family here (at the controller's narrower
    # cone the slide toward the centre already is, and the rule has nothing to decide)
    p0 = replace(PushControlParams(), H=8, epsilon=0.0, mu_p=TABLE4_MU_P)
    model = p0.model()  # the rule's premise: sliding right lowers p_y, sliding left raises it
    for u_t, mode, sign in ((-0.01, "SR", -1.0), (0.01, "SL", 1.0)):
        u = np.array([0.005, u_t])
        assert model.mode(dx0, u) == mode and sign * model.xdot(dx0, u)[3] > 0
    costs = dict(zip(MODES, FamilyMPC(p0).solve(dx0).costs, strict=True))
    assert min(costs, key=lambda m: costs[m]) == "ST"
    for slide in ("SR", "SL"):  # SR carries the contact toward the centre here, SL away from it
        eps = 1.5 * (costs[slide] - costs["ST"])
        for toward_centre, expected in ((False, slide), (True, slide if slide == "SR" else "ST")):
            mpc = FamilyMPC(replace(p0, epsilon=eps, eps_toward_centre=toward_centre))
            mpc.prev_mode = slide
            assert mpc.solve(dx0).mode == expected, (slide, toward_centre)
            mirrored = FamilyMPC(replace(p0, epsilon=eps, eps_toward_centre=toward_centre))
            mirrored.prev_mode = (
                "SL" if slide == "SR" else "SR"
            )  # the mirror image: p_y below the centre
            assert mirrored.solve(-dx0).mode == {"SR": "SL", "SL": "SR", "ST": "ST"}[expected]


def test_all_families_infeasible_gives_safe_stop():
    p = replace(
        PushControlParams(),
        H=5,
        H_m=1,
        u_n_max=0.002,
        u_nom=(0.0015, 0.0),
        u_t_min=0.01,
        u_t_max=0.02,
        cone_margin=0.05,
    )
    sol = FamilyMPC(p).solve(np.zeros(4))
    assert not sol.feasible and sol.status == "infeasible"
    np.testing.assert_array_equal(sol.u, [0.0, 0.0])
    assert sol.costs == (None, None, None)
    assert all("infeasible" in s for s in sol.statuses)


def test_bad_state_does_not_raise():
    sol = FamilyMPC(replace(PushControlParams(), H=5)).solve(np.array([np.nan, 0, 0, 0]))
    assert not sol.feasible and "bad input" in sol.reason
    assert np.all(np.isfinite(sol.u))


def test_commands_respect_bounds_and_closed_loop_converges():
    p = replace(PushControlParams(), H=10)
    mpc, m = FamilyMPC(p), p.model()
    x = np.array([0.0, 0.0, 0.05, 0.015])
    for k in range(300):
        dx = np.array([x[0] - p.u_nom[0] * k * p.Ts, x[1], x[2], x[3]])
        sol = mpc.solve(dx)
        assert sol.feasible
        assert p.u_n_min - 1e-12 <= sol.u[0] <= p.u_n_max + 1e-12
        assert p.u_t_min - 1e-12 <= sol.u[1] <= p.u_t_max + 1e-12
        x = m.integrate(x, sol.u, p.Ts, 10)
    # open loop from the same state: the off-centre contact turns the slider away
    x_ol = m.integrate(np.array([0.0, 0.0, 0.05, 0.015]), p.u_nom, 300 * p.Ts, 300)
    assert abs(x[3]) < 0.003  # contact brought back to the face centre
    # (after 15 s the heading still carries the y correction: 2.9° with the Riccati W_H)
    assert abs(x[2]) < 0.15 * abs(x_ol[2]) and abs(x[1]) < 0.5 * abs(x_ol[1])


def test_repeatable():
    p = replace(PushControlParams(), H=8)
    a = FamilyMPC(p).solve(np.array([0.0, 0.003, 0.01, 0.005]))
    b = FamilyMPC(p).solve(np.array([0.0, 0.003, 0.01, 0.005]))
    np.testing.assert_allclose(a.u, b.u, atol=1e-12)


def test_cli_bench_prints_one_json_object():
    import json
    import subprocess
    import sys

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "bench",
            "mpc",
            "--json",
            "--steps",
            "20",
            "--horizon",
            "8",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert {"horizon", "families", "step_ms_p50", "step_ms_p99", "steps"} <= set(out)
    assert out["horizon"] == 8 and out["families"] == 3 and out["steps"] == 20


def test_scalar_first_step_matrix_matches_model():
    from control_worker.push.mpc import _input_matrix_scalar

    m = PushControlParams().model()
    rng = np.random.default_rng(2)
    for _ in range(50):
        th, py = rng.uniform(-1, 1), rng.uniform(-0.04, 0.04)
        g_l, g_r = m.gamma(py)
        for mode in MODES:
            G = np.array(_input_matrix_scalar(m, th, py, mode, g_l, g_r)).reshape(4, 2)
            np.testing.assert_allclose(
                G, m.input_matrix(np.array([0, 0, th, py]), mode), atol=1e-14
            )


def test_riccati_terminal_weight():
    from scipy.linalg import solve_discrete_are  # noqa: F401  (the reference equation)

    from control_worker.push.mpc import terminal_weight

    p = PushControlParams()
    m = p.model()
    np.testing.assert_array_equal(
        terminal_weight(m, replace(p, riccati_terminal=False)), np.diag(p.W_H)
    )
    pr = replace(p, riccati_terminal=True, H=6, H_m=2)
    WH = terminal_weight(m, pr)
    Ad, Bd = m.discretize(*m.linearize(np.zeros(4), p.u_nom, "ST"), p.Ts)
    A, B, Q, R = Ad[:3, :3], Bd[:3], np.diag(p.W[:3]), np.diag(p.R)
    P = WH[:3, :3]
    resid = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(resid).max() < 1e-6 * np.abs(P).max()
    assert np.all(np.linalg.eigvalsh(P) > 0) and WH[3, 3] == p.riccati_py_weight
    # the QP with this non-diagonal terminal block still matches the independent solve
    dx0 = np.array([-0.002, 0.004, 0.03, 0.01])
    xdot_ref = np.tile([pr.u_nom[0], 0, 0, 0], (pr.H, 1))
    sol = FamilyMPC(pr).solve(dx0, xdot_ref)
    J_ref, _ = _reference_cost(pr, family_schedules(pr.H, pr.H_m)[0], dx0, xdot_ref, WH)
    assert sol.costs[0] == pytest.approx(J_ref, rel=2e-3, abs=1e-7)

"""Meso-scale primitives, synthesis, planner, plant and CLI (seed 000)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control_worker.meso import MesoTask, MesoUncertainty, plan_assembly
from control_worker.meso.params import MesoParams
from control_worker.meso.primitives import (
    chi_one_point_sticking,
    chi_two_point_sticking,
    lemma1_condition,
    lemma3_condition,
    run_step,
    sticking_ratio,
)
from control_worker.meso.synthesis import first_admissible
from server.cli import main
from sim.meso_experiments import X_GAP_UM, X_PUSH_UM, _run_table, _table_steps, lipschitz
from sim.meso_plant import draw_world, execute, run_trials

P = MesoParams()


def test_seed_task_has_a_robust_plan(robust_plan):
    d = robust_plan.as_dict()
    assert d["success"] and d["robust"]
    prims = [s["primitive"] for s in d["steps"]]
    assert prims[-2:] == ["rotation", "x-translation"]
    # geometry for the dashboard, in metres
    assert d["part"]["length_m"] == pytest.approx(1616e-6)
    assert d["slot"]["half_width_m"] > d["part"]["width_m"] / 2
    for s in d["steps"]:
        assert len(s["probes"]["dtp_tips_start_m"]) == 2
        assert abs(s["probes"]["dtp_tips_start_m"][0][0]) < 5e-3
    fin = d["predicted_final_X_WP"]
    assert abs(fin["x_m"]) <= 76e-6 and abs(fin["y_m"]) <= 76e-6
    assert abs(math.remainder(fin["theta_rad"] - math.pi / 2, math.pi)) <= math.radians(5)
    # the seed's closed-form conditions were checked and hold
    flags = [
        v
        for sec in d["checks"].values()
        if isinstance(sec, dict)
        for k, v in sec.items()
        if k.endswith("_ok")
    ]
    assert flags and all(flags)


def test_robust_plan_in_uncertain_worlds(robust_plan):
    outs = run_trials(robust_plan, 12, seed=3)
    assert all(o.success for o in outs), [o.reason for o in outs if not o.success]
    # the nominal world (no error at all) ends where the plan predicted
    w = draw_world(
        np.random.default_rng(0),
        P,
        MesoUncertainty(0, 0, 0, 0.3, 0.3, 0, 0),
        len(robust_plan.steps),
    )
    o = execute(robust_plan, w)
    assert o.success
    np.testing.assert_allclose(o.final[:2], robust_plan.predicted_final[:2], atol=1e-6)


def test_adaptive_stepper_matches_fixed_fine_steps(robust_plan, monkeypatch):
    """The default adaptive step (what plan and verify use) against fixed 1 µm steps, in seeded
    uncertain worlds with the slot walls: same outcome, final pose within a few µm (the slot
    tolerance is 76 µm; the default gives ≤ 1.8 µm here), with a fraction of the steps."""
    import sim.meso_plant as plant

    rng = np.random.default_rng(7)
    worlds = [
        draw_world(rng, robust_plan.params, robust_plan.bounds, len(robust_plan.steps))
        for _ in range(3)
    ]
    adaptive = [execute(robust_plan, w, keep=True) for w in worlds]
    run_step = plant.run_step
    monkeypatch.setattr(plant, "run_step", lambda *a, **k: run_step(*a, **{**k, "tol_um": 0.0}))
    fine = [execute(robust_plan, w, step_um=1.0, keep=True) for w in worlds]
    for a, f in zip(adaptive, fine, strict=True):
        assert a.success == f.success, (a.reason, f.reason)
        assert (
            np.abs(np.subtract(a.final[:2], f.final[:2])).max() < 3.0
        )  # µm; 50 µm of local error gives 5.4
        assert abs(math.remainder(a.final[2] - f.final[2], math.pi)) < math.radians(0.1)
        n_a = sum(len(tr.t) for tr in a.trajectories)
        n_f = sum(len(tr.t) for tr in f.trajectories)
        assert n_a < n_f / 8


def test_plant_adds_bounded_sensing_and_actuation_errors():
    b = MesoUncertainty()
    rng = np.random.default_rng(1)
    for _ in range(50):
        w = draw_world(rng, P, b, 3)
        assert b.mu_lo <= w.params.mu <= b.mu_hi
        assert abs(w.sense_err[0]) <= b.sense_pos and abs(w.sense_err[2]) <= b.sense_theta
        assert np.abs(np.array(w.dtp_err)).max() <= b.actuation
        assert abs(w.params.e_theta / P.e_theta - 1) <= b.damping_rel


@pytest.mark.parametrize(
    "task, bounds, words",
    [
        (MesoTask(start=(-1e-3, 0.0, 0.0)), MesoUncertainty(), "outside the workspace"),
        (MesoTask(tol_position=0.0), MesoUncertainty(), "tolerances must be > 0"),
        (MesoTask(), MesoUncertainty(mu_lo=0.4, mu_hi=0.3), "impossible friction interval"),
        (MesoTask(start=(2e-3, 0.0, math.radians(60))), MesoUncertainty(), "from upright"),
    ],
)
def test_bad_input_is_refused_with_a_reason(task, bounds, words):
    plan = plan_assembly(task, bounds)
    assert not plan.success and words in plan.reason and plan.steps == ()


def test_no_robust_plan_says_why():
    # too close to the slot: the turned part would overlap the slot's jaws
    plan = plan_assembly(MesoTask(start=(300e-6, 0.0, 0.0)), MesoUncertainty())
    assert not plan.success and "no robust plan" in plan.reason and "too close" in plan.reason
    # a friction interval reaching down to 0.02: no rotation is certain under every μ in it
    slippery = plan_assembly(MesoTask(), replace(MesoUncertainty(), mu_lo=0.02))
    assert not slippery.success and slippery.steps == ()
    assert slippery.reason.startswith("no robust rotation: no robust motion"), slippery.reason


def test_synthesis_halves_dispersion_and_reports_no_robust_motion():
    seen = []
    res = first_admissible(
        (0.0,), (100.0,), 5.0, lambda u: seen.append(u) or True, lambda u: False, lambda u: 0.0
    )
    assert not res.success and "no robust motion" in res.reason
    assert res.dispersion * 100.0 <= 5.0  # stopped at the actuation bound
    assert len(seen) == len(set(seen)) == 2**4  # 100 / 2^(4+1) ≤ 5: four rounds, new points only
    res = first_admissible(
        (0.0,), (100.0,), 5.0, lambda u: u[0] > 60, lambda u: u[0] > 80, lambda u: -u[0]
    )
    assert res.success and res.u[0] > 80


def test_lemma1_condition_matches_the_closed_form_ratio():
    q = np.zeros(3)
    # DTP top tip on the right long face, 300 µm below the centre: ratio 0.227 (note-style μ*)
    n = np.array([-1.0, 0.0])
    fn, ratio = sticking_ratio(q, np.array([418.5, -300.0]), n, np.array([-1.0, 0.0]), P)
    assert fn > 0 and ratio == pytest.approx(418.5 * 300 / (P.rho2 + 418.5**2), rel=1e-9)
    assert lemma1_condition(q, -300.0, P.with_(mu=0.24))
    assert not lemma1_condition(q, -350.0, P.with_(mu=0.24))


def test_table1_y_translation_matches_theory_within_1um():
    q0 = np.zeros(3)
    z = [(0.0, 0.0)] * 2
    qn = _run_table("I", q0, q0, P, P, z, z, 1.0)
    tilt = abs(_table_steps("I", q0, P, 1.0)[0].predicted[2])
    s_b = (100.0 + P.part.hx * math.sin(tilt)) / math.cos(tilt)
    theory = -(350.0 + s_b) * (1 - math.cos(tilt))
    assert abs(qn[1] - theory) <= 1.0
    assert abs(qn[2]) < 1e-9  # stood back up against both tips


def test_table3_two_point_push_is_rigid():
    q0 = np.array([0.0, 0.0, math.pi / 2])
    z = [(0.0, 0.0)]
    qn = _run_table("III", q0, q0, P, P, z, z, 4.0)
    np.testing.assert_allclose(qn - q0, [-(X_PUSH_UM - X_GAP_UM), 0.0, 0.0], atol=1e-6)


def test_two_point_sticking_property_on_real_pushes():
    # Table III: both DTP tips on the end face, rigid push -> Lemma 2's property holds
    q0 = np.array([0.0, 0.0, math.pi / 2])
    tr = run_step(q0, _table_steps("III", q0, P, 4.0)[0], P)
    assert chi_two_point_sticking(tr) and not chi_one_point_sticking(tr, "dtp_top", +1)
    # Table II: the passive STP touches too -> not a two-point (DTP-only) sticking motion
    q1 = np.zeros(3)
    tr2 = run_step(q1, _table_steps("II", q1, P, 4.0)[0], P)
    assert tr2.success and not chi_two_point_sticking(tr2)


def test_lemma3_condition_reading():
    assert lemma3_condition(P.with_(misalign=0.0), d_lever=100.0)
    assert not lemma3_condition(
        P.with_(misalign=0.0), d_lever=0.0
    )  # no lever: no first-touching tip
    assert not lemma3_condition(
        P.with_(misalign=math.atan(P.mu * 1.1)), d_lever=1e6
    )  # outside the cone
    small = math.atan(50.0 / P.tip_spacing)
    assert lemma3_condition(P.with_(misalign=small), d_lever=60.0)
    assert not lemma3_condition(P.with_(misalign=small), d_lever=40.0)


def test_dtp_is_more_robust_than_stp():
    lip = lipschitz(n_base=3, push=300.0, step_um=4.0)
    for k in ("x0_um", "theta0_rad", "d2_um", "E_rel", "mu"):
        assert lip["DTP"][k] < lip["STP"][k], k
    assert lip["DTP"]["y0_um"] <= lip["STP"]["y0_um"] + 1e-6  # both carry a y offset through (≈ 1)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["meso", "plan", "--x-um", "-10"], "outside the workspace"),
        (["meso", "plan", "--tol-um", "0"], "tolerances must be > 0"),
        (["meso", "verify", "--mu-lo", "0.5", "--mu-hi", "0.3"], "impossible friction interval"),
        (["meso", "verify", "--trials", "0"], "--trials must be > 0"),
        (["meso", "robustness", "--half-widths", "x"], "--half-widths: not a number: 'x'"),
        (["meso", "robustness", "--half-widths", "0.5"], "each must lie in (0, 0.3]"),
    ],
)
def test_cli_bad_input_exit_2(argv, words, capsys, tmp_path):
    try:
        code = main([*argv, "--out", str(tmp_path)])
    except SystemExit as exc:  # argparse (and its type functions) refuse with exit 2
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1, err

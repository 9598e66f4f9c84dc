"""Grasp force control: the limit-surface static part pinned, the plant, the closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from control_worker.grasp.execution import (
    GraspMotionParams,
    GraspSession,
    min_jerk,
    quintic_to_rest,
)
from control_worker.grasp.force import (
    TORSION_FACTOR,
    GraspForceController,
    GraspForceParams,
    SoftContact,
    TactileReading,
)
from sim.grasp_plant import Fruit, GraspPlant
from sim.pick_experiments import GraspExperimentConfig, baseline_force, run_grasp_experiment


def test_static_part_pinned_against_closed_forms() -> None:
    c = SoftContact(mu=0.6, k_a=0.0032, gamma=1 / 3)
    # translation only: f = σ f_t / μ
    assert c.min_normal_force(1.2, 0.0, margin=1.1) == pytest.approx(1.1 * 1.2 / 0.6, rel=1e-9)
    # torsion only: σ τ = (3π/16) μ k_a f^(4/3)  →  f = (σ τ / ((3π/16) μ k_a))^(3/4)
    tau = 0.02
    expect = (1.1 * tau / (TORSION_FACTOR * 0.6 * 0.0032)) ** 0.75
    assert c.min_normal_force(0.0, tau, margin=1.1) == pytest.approx(expect, rel=1e-6)
    # combined load sits exactly on the LS boundary at the returned force, and needs more
    f = c.min_normal_force(1.0, 0.01, margin=1.0)
    assert c.ls_ratio(1.0, 0.01, f) == pytest.approx(1.0, abs=1e-6)
    assert f > max(c.min_normal_force(1.0, 0.0), c.min_normal_force(0.0, 0.01))
    assert c.min_normal_force(0.0, 0.0) == 0.0
    assert c.min_normal_force(100.0, 0.0, f_hi=45.0) == float("inf")


def test_min_jerk_profile() -> None:
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    p, v, a = min_jerk(1.0)
    assert p == pytest.approx(1.0) and v == pytest.approx(0.0) and a == pytest.approx(0.0)
    assert min_jerk(0.5)[1] == pytest.approx(1.875)  # peak velocity 15/8


def test_quintic_to_rest_meets_its_boundary_conditions() -> None:
    p0, v0, p1, T = 0.01, 0.02, 0.15, 0.8
    assert quintic_to_rest(p0, v0, p1, T, 0.0) == pytest.approx((p0, v0, 0.0))
    assert quintic_to_rest(p0, v0, p1, T, T) == pytest.approx((p1, 0.0, 0.0), abs=1e-12)
    # with v0 = 0 it is the unit minimum-jerk profile scaled
    p, v, a = quintic_to_rest(0.0, 0.0, 2.0, 4.0, 1.0)
    mp, mv, ma = min_jerk(0.25)
    assert (p, v, a) == pytest.approx((2.0 * mp, 2.0 * mv / 4.0, 2.0 * ma / 16.0))


def test_lift_off_is_gentle_and_the_lift_stays_within_the_baselines_acceleration() -> None:
    m = GraspMotionParams()
    s = GraspSession(None, "j", m)
    t0, t1 = s.phase_ends_s[:2]
    ts = np.arange(t0, t1 + 1e-9, 1e-4)
    z = np.array([s.motion_at(t)[0][2] for t in ts])
    vz = np.array([s.motion_at(t)[1][2] for t in ts])
    az = np.array([s.motion_at(t)[2][2] for t in ts])
    # through the first liftoff_m the gripper never exceeds the lift-off speed
    assert vz[z <= m.liftoff_m].max() <= m.liftoff_speed_m_s * (1 + 1e-9)
    assert z[-1] == pytest.approx(m.lift_m) and vz[-1] == pytest.approx(0.0, abs=1e-9)
    # position, velocity, acceleration consistent and continuous (finite differences)
    assert np.allclose(np.gradient(z, ts), vz, atol=1e-4) and np.allclose(
        np.gradient(vz, ts), az, atol=0.05
    )
    # the fixed-force baseline is sized for the minimum-jerk peak 5.77 lift_m / lift_s²
    assert np.abs(az).max() <= 5.7735 * m.lift_m / m.lift_s**2
    assert s.phase_at(t1 - 1e-6) == "lift" and s.phase_at(t1 + 1e-6) == "transport"


def test_dynamic_part_does_not_stack_on_the_static_part_and_the_lead_only_raises() -> None:
    ctrl = GraspForceController()
    steady = TactileReading(5.0, (0.0, 1.0), 0.008)
    f_ns = ctrl.p.contact.min_normal_force(1.0, 0.008, ctrl.p.margin, f_hi=ctrl.p.f_max)
    for _ in range(1000):  # 2 s of a constant load well inside the LS: no slip, no lead
        cmd = ctrl.step(steady, steady)
    assert cmd.f_nd < 0.01 and cmd.f_n == pytest.approx(f_ns, rel=0.01)
    # a sudden heavier load: the command leads (above the static requirement) while it rises …
    heavy = TactileReading(5.0, (0.0, 2.0), 0.016)
    f_ns_heavy = ctrl.p.contact.min_normal_force(2.0, 0.016, ctrl.p.margin, f_hi=ctrl.p.f_max)
    cmds = [ctrl.step(heavy, heavy) for _ in range(500)]
    assert max(c.f_n for c in cmds[:20]) > f_ns_heavy
    assert all(c.f_n >= min(c.f_ns, ctrl.p.f_max) - 1e-9 for c in cmds)
    # … and never exceeds the larger of f_ns and the slow static level plus f_nd by more than
    # the lead
    assert (
        max(c.f_n for c in cmds)
        < f_ns_heavy + max(c.f_nd for c in cmds) + ctrl.p.actuator_tau_s * 1e3
    )
    # back to the light load: no lead below what the static law asks
    for _ in range(500):
        c = ctrl.step(steady, steady)
        assert c.f_n >= c.f_ns - 1e-9


def _held(force_n: float) -> GraspPlant:
    fruit = Fruit(mass=0.2, mu=0.6, k_a=0.0032, r_off=(0.01, 0.0))
    plant = GraspPlant([fruit])
    for _ in range(200):  # 0.4 s lifted, static
        plant.advance(0.002, np.array([force_n]), np.zeros((1, 2)), np.array([0.05]))
    return plant


def test_plant_holds_above_and_drops_below_the_limit_surface() -> None:
    plant = _held(12.0)
    need = plant.holding_force_needed()[0]
    assert 0 < need < 12.0
    assert not plant.dropped[0] and plant.peak_slip[0] < 1e-3
    # the friction wrench carries the weight once the fruit has settled
    assert plant.w[0, 1] == pytest.approx(0.2 * 9.81, rel=0.02)
    weak = _held(0.5 * need)
    assert weak.dropped[0]


def test_readings_split_the_wrench_between_fingers() -> None:
    plant = _held(12.0)
    left, right = plant.readings()[0]
    assert left.f_n == pytest.approx(plant.f[0], abs=0.2)
    assert left.f_t[1] + right.f_t[1] == pytest.approx(plant.w[0, 1], abs=0.2)


def test_controller_raises_force_with_the_measured_load() -> None:
    ctrl = GraspForceController()
    light = TactileReading(2.0, (0.0, 0.5), 0.001)
    heavy = TactileReading(2.0, (0.0, 1.5), 0.01)
    f_light = [ctrl.step(light, light).f_n for _ in range(50)][-1]
    ctrl.reset()
    f_heavy = [ctrl.step(heavy, heavy).f_n for _ in range(50)][-1]
    assert f_heavy > f_light >= ctrl.p.f_min


def test_session_phases_and_motion() -> None:
    s = GraspSession(None, "j")
    m = GraspMotionParams()
    assert s.phase_at(0.0) == "close" and s.phase_at(m.close_s + 0.01) == "lift"
    p, _, _ = s.motion_at(s.phase_ends_s[1])
    assert p[2] == pytest.approx(m.lift_m)
    p, _, _ = s.motion_at(s.duration_s)
    assert p[2] == pytest.approx(0.0) and p[0] == pytest.approx(m.transport_W[0])


def test_closed_loop_holds_every_fruit_with_less_force_than_the_baseline() -> None:
    cfg = GraspExperimentConfig(n_runs=6, seed=4)
    res = run_grasp_experiment(cfg)
    assert res["controller"]["drops"] == 0
    assert res["controller"]["above_bruise_limit"] == 0
    assert res["baseline_force_n"] == pytest.approx(
        baseline_force(GraspForceParams(), GraspMotionParams(), cfg)
    )
    # the controller adapts to the fruit: its worst over-squeeze is well below the fixed force's,
    # and its typical peak within issue 5's 1.5× of the force that would just have held the fruit
    assert res["controller"]["force_ratio_max"] < res["baseline"]["force_ratio_max"]
    assert res["controller"]["force_ratio_median"] <= 1.5


def test_grasp_cli_rejects_a_bad_friction_assumption(capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    assert main(["sim", "grasp", "--mu-hat", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mu-hat" in err[0]

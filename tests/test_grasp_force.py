"""Grasp force control: the limit-surface static part pinned, the plant, the closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from control_worker.grasp_exec import GraspMotionParams, GraspSession, min_jerk
from control_worker.grasp_force import (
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
    p, _, _ = s.motion_at(m.close_s + m.lift_s)
    assert p[2] == pytest.approx(m.lift_m)
    p, _, _ = s.motion_at(s.duration_s)
    assert p[2] == pytest.approx(0.0) and p[0] == pytest.approx(m.transport_W[0])


def test_closed_loop_holds_every_fruit_with_less_force_than_the_baseline() -> None:
    cfg = GraspExperimentConfig(n_runs=6, seed=4)
    res = run_grasp_experiment(cfg)
    assert res["controller"]["drops"] == 0
    assert res["controller"]["above_bruise_limit"] == 0
    assert res["baseline_force_n"] == pytest.approx(baseline_force(GraspForceParams(), GraspMotionParams(), cfg))
    # the controller adapts to the fruit: its worst over-squeeze is well below the fixed force's
    assert res["controller"]["force_ratio_max"] < res["baseline"]["force_ratio_max"]

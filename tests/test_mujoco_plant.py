"""The MuJoCo pusher–slider plant: its physics against exact references, and its interface."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_worker.push.pusher_slider import GRAVITY, PusherSlider, rot_WS
from sim.mujoco_plant import (
    MuJoCoPlantParams,
    MuJoCoPusherPlant,
    point_support_twist,
    support_loads,
)


def _push(plant, v, periods):
    for _ in range(periods):
        plant.apply(v)
        plant.step()


@pytest.mark.parametrize("p_y", [0.01, 0.03])
def test_slow_push_matches_exact_coulomb_point_supports(p_y):
    """Quasi-static limit: the rotation rate of a slow sticking push equals the exact Coulomb
    solution for four corner supports (loads following the push's pitch moment)."""
    p = MuJoCoPlantParams(mu_p=0.6, Ts=0.01)
    plant = MuJoCoPusherPlant(p, x0=(0.0, 0.0, 0.0, p_y))
    _push(plant, [0.005, 0.0], 30)
    x = plant.true_state
    u = rot_WS(x[2]).T @ np.array([0.005, 0.0])
    exact = point_support_twist(
        p.support_points(), p.mass * GRAVITY, p.mu_g, (-p.a / 2, x[3]), tuple(u), p.mu_p,
        z_push=p.height / 2,
    )  # fmt: skip
    assert exact.sticking
    assert plant.brick_velocity[2] == pytest.approx(exact.omega, rel=0.03)
    # …and the uniform-pressure model, which this plant is not, turns it 15–25 % faster
    model = PusherSlider(p.a, p.b, p.mu_p).xdot(x, u)[2]
    assert 0.7 < plant.brick_velocity[2] / model < 0.88


def test_exact_coulomb_reference_known_cases():
    pts = np.array([[0.03, 0.04], [-0.03, 0.04], [-0.03, -0.04], [0.03, -0.04]])
    # a push through the centre translates the brick, with force μ_g W
    central = point_support_twist(pts, 2.0, 0.5, (-0.031, 0.0), (0.01, 0.0), 0.3)
    assert central.omega == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(central.f_S, [1.0, 0.0], atol=1e-9)
    # an off-centre push turns it away from the contact side, and loads sum to the weight
    off = point_support_twist(pts, 2.0, 0.5, (-0.031, 0.02), (0.01, 0.0), 0.3)
    assert off.omega < 0
    loads = support_loads(pts, 2.0, np.array([1.0, 0.0]), 0.02)
    assert loads.sum() == pytest.approx(2.0)
    assert loads[0] > loads[1]  # the front supports carry more under a forward push


def test_sliding_friction_force_is_mu_g_m_g():
    p = MuJoCoPlantParams(mu_p=0.0, Ts=0.01)
    plant = MuJoCoPusherPlant(p, x0=(0.0, 0.0, 0.0, 0.0))
    _push(plant, [0.01, 0.0], 50)
    forces, x_start = [], plant.true_state[0]
    for _ in range(100):
        _push(plant, [0.01, 0.0], 1)
        forces.append(plant.contact_force_N)
    assert np.mean(forces) == pytest.approx(p.mu_g * p.mass * GRAVITY, rel=0.02)
    assert (plant.true_state[0] - x_start) / 1.0 == pytest.approx(0.01, rel=0.01)  # it slid


def test_results_do_not_depend_on_the_step_size():
    finals = []
    for h in (0.001, 0.0005, 0.00025):
        plant = MuJoCoPusherPlant(MuJoCoPlantParams(timestep=h), x0=(0.0, 0.0, 0.0, 0.015))
        _push(plant, [0.005, 0.0], 20)  # sticking, turning
        _push(plant, [0.005, 0.004], 20)  # sliding along the face
        finals.append(plant.true_state)
    f = np.array(finals)
    assert np.ptp(f[:, :2], axis=0).max() < 1e-4  # 0.1 mm
    assert np.ptp(f[:, 3]) < 1e-4
    assert np.ptp(f[:, 2]) < math.radians(0.1)
    assert abs(f[0, 2]) > math.radians(2.0)  # it did turn: the comparison means something


def test_pusher_is_joint_driven_and_its_friction_drags_the_brick():
    """The reference's mocap trap: a joint-driven pusher with μ_p = 1 moving diagonally
    sticks to the face and carries the brick sideways."""
    p = MuJoCoPlantParams(mu_p=1.0)
    plant = MuJoCoPusherPlant(p, x0=(0.0, 0.0, 0.0, 0.0))
    assert plant.model.nmocap == 0 and plant.model.nu == 2
    x0 = plant.true_state
    _push(plant, [0.005, 0.005], 80)  # 4 s
    x = plant.true_state
    assert x[1] - x0[1] > 0.008  # the brick went sideways with the pusher
    assert abs(x[3] - x0[3]) < 0.002  # the pusher barely slid along the face


def test_split_friction_table_turns_a_centred_push():
    p = MuJoCoPlantParams(mu_g_split=(0.45, 0.2))  # left half (y ≥ 0) grips more
    plant = MuJoCoPusherPlant(p, x0=(0.0, 0.0, 0.0, 0.0))
    _push(plant, [0.005, 0.0], 40)
    assert plant.true_state[2] > math.radians(1.0)  # turns toward the grippier side
    even = MuJoCoPusherPlant(MuJoCoPlantParams(), x0=(0.0, 0.0, 0.0, 0.0))
    _push(even, [0.005, 0.0], 40)
    assert abs(even.true_state[2]) < math.radians(0.05)


def test_delay_separation_shove_and_failure_like_the_model_plant():
    plant = MuJoCoPusherPlant(MuJoCoPlantParams(d=3), x0=(0.0, 0.0, 0.0, 0.0))
    _push(plant, [0.01, 0.0], 3)
    assert abs(plant.true_state[0]) < 1e-5  # commands still in flight
    _push(plant, [0.01, 0.0], 6)
    assert plant.true_state[0] > 0.002 and plant.in_contact
    _push(plant, [-0.01, 0.0], 6)  # pull away: the brick stays, contact is lost
    assert not plant.in_contact
    shoved = MuJoCoPusherPlant(MuJoCoPlantParams(shoves=((0.1, 0.02),)), x0=(0, 0, 0, 0))
    _push(shoved, [0.0, 0.0], 3)
    assert shoved.true_state[1] == pytest.approx(0.02, abs=1e-4)
    assert shoved.true_state[3] == pytest.approx(-0.02, abs=1e-4)
    off = MuJoCoPusherPlant(MuJoCoPlantParams(), x0=(0.0, 0.0, 0.0, 0.0))
    _push(off, [0.005, 0.05], 40)  # slide along the face until it runs off
    assert off.failed and "left the face" in off.reason


def test_seeded_noise_is_reproducible():
    p = MuJoCoPlantParams(pose_noise_xy=0.001, pose_noise_theta=0.01)
    a = MuJoCoPusherPlant(p, seed=5).measure()
    b = MuJoCoPusherPlant(p, seed=5).measure()
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, MuJoCoPusherPlant(p, seed=6).measure())


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="timestep"):
        MuJoCoPlantParams(timestep=0.002)
    with pytest.raises(ValueError, match="support"):
        MuJoCoPlantParams(support="uniform")

"""The simulated pusher–slider plant: delay, separation, face limits, shoves, noise, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.pusher_plant import PlantParams, PusherSliderPlant


def _run(plant, commands):
    for v in commands:
        plant.apply(v)
        plant.step()


def test_actuation_delay_is_d_periods():
    plant = PusherSliderPlant(PlantParams(d=3))
    _run(plant, [[0.01, 0.0]] * 3)
    assert plant.true_state[0] == 0.0  # three periods of commands still in flight
    _run(plant, [[0.01, 0.0]])
    assert plant.true_state[0] == pytest.approx(0.01 * 0.05, abs=1e-12)


def test_sub_steps_are_at_most_2ms():
    assert PusherSliderPlant(PlantParams()).h <= 0.002
    with pytest.raises(ValueError):
        PlantParams(substep=0.005)


def test_separation_and_recontact_without_reprojection():
    plant = PusherSliderPlant(PlantParams())
    _run(plant, [[0.01, 0.0]] * 4)
    x_before = plant.true_state.copy()
    _run(plant, [[-0.01, 0.0]] * 2)  # pull away
    assert not plant.in_contact
    np.testing.assert_array_equal(plant.true_state[:3], x_before[:3])  # the slider stays
    assert plant.pusher_W[0] < x_before[0] - 0.031 - 0.0009
    _run(plant, [[0.01, 0.0]] * 2)  # come back: touches again after closing the gap
    assert plant.in_contact
    assert plant.true_state[0] == pytest.approx(x_before[0], abs=2e-4)


def test_failure_when_contact_leaves_the_face():
    plant = PusherSliderPlant(PlantParams())
    _run(plant, [[0.005, 0.05]] * 40)  # slide along the face until it runs off
    assert plant.failed and "left the face" in plant.reason
    assert not plant.in_contact


def test_shove_moves_the_slider_and_the_contact_point():
    plant = PusherSliderPlant(PlantParams(shoves=((0.1, 0.02),)))
    _run(plant, [[0.0, 0.0]] * 4)  # robot at rest: only the shove moves the slider
    x = plant.true_state
    assert x[1] == pytest.approx(0.02, abs=1e-9)
    assert x[3] == pytest.approx(-0.02, abs=1e-9)  # the pusher stayed where it was
    assert plant.in_contact


def test_mismatch_changes_the_motion():
    cmds = [[0.005, 0.004]] * 40  # outside the cone: sliding, so μ_p matters
    a = PusherSliderPlant(PlantParams(mu_p=0.19), x0=(0, 0, 0, 0.01))
    b = PusherSliderPlant(PlantParams(mu_p=0.152), x0=(0, 0, 0, 0.01))
    _run(a, cmds)
    _run(b, cmds)
    assert np.abs(a.true_state - b.true_state).max() > 1e-4


def test_noise_is_seeded_and_has_the_configured_sigma():
    params = PlantParams(pose_noise_xy=0.001, pose_noise_theta=math.radians(0.5))
    m1 = np.array([PusherSliderPlant(params, seed=7).measure() for _ in range(1)])
    m2 = np.array([PusherSliderPlant(params, seed=7).measure() for _ in range(1)])
    np.testing.assert_array_equal(m1, m2)
    plant = PusherSliderPlant(params, seed=3)
    samples = np.array([plant.measure() for _ in range(4000)])
    assert np.std(samples[:, 0]) == pytest.approx(0.001, rel=0.08)
    assert np.std(samples[:, 2]) == pytest.approx(math.radians(0.5), rel=0.08)
    assert abs(np.mean(samples[:, 1])) < 1e-4
    assert not np.allclose(PusherSliderPlant(params, seed=4).measure(), samples[0])


def test_deterministic_with_process_noise():
    params = PlantParams(process_noise_v=0.001, d=2)
    runs = []
    for _ in range(2):
        p = PusherSliderPlant(params, seed=11)
        _run(p, [[0.005, 0.0]] * 20)
        runs.append(p.true_state)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_non_finite_command_stands_still():
    plant = PusherSliderPlant(PlantParams())
    _run(plant, [[float("nan"), 0.0]])
    np.testing.assert_array_equal(plant.true_state, [0, 0, 0, 0])

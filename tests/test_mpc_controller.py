"""PushController: the per-period surface the pick pipeline and the worker drive."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from control_worker.push.control import PushController
from control_worker.push.params import PushControlParams
from sim.pusher_plant import PlantParams, PusherSliderPlant


def _params():
    return replace(PushControlParams(), H=10)


def test_step_telemetry_is_json_ready():
    ctl = PushController(_params())
    ctl.reset(np.array([0, 0, 0, 0.01]), [(0.05, 0.0)], 0.0)
    s = ctl.step(np.array([0, 0, 0, 0.01]), 0.0)
    d = s.as_dict()
    json.dumps(d)
    assert set(d["costs"]) == {"ST", "SL", "SR"} and s.mode in ("ST", "SL", "SR")
    assert s.status == "tracking" and not s.done
    # world command = the slider-frame command rotated by the predicted heading (θ = 0 here)
    np.testing.assert_allclose(s.v_WP, s.u, atol=1e-12)


def test_closed_loop_reaches_a_short_goal_with_delay():
    p = _params()
    plant = PusherSliderPlant(PlantParams(d=p.d), x0=(0, 0, 0.02, 0.01))
    ctl = PushController(p)
    x = plant.measure()
    ctl.reset(x, [(0.04, 0.0)], 0.0)
    for k in range(400):
        s = ctl.step(x, k * p.Ts)
        if s.done:
            break
        plant.apply(s.v_WP)
        plant.step()
        x = plant.measure()
    assert s.done and s.status == "goal_reached"
    assert abs(plant.true_state[0] - 0.04) < 0.003
    # the 2 cm push from a 1 cm off-centre contact: the lateral error stays bounded (at ū
    # = 5 mm/s the slider cannot move sideways faster than ~1 mm/s, see docs/control.md)
    assert abs(plant.true_state[1]) < 0.015 and plant.in_contact


def test_bad_measurement_and_contact_loss_give_safe_stops():
    ctl = PushController(_params())
    ctl.reset(np.zeros(4), [(0.05, 0.0)], 0.0)
    s = ctl.step(np.array([np.nan, 0, 0, 0]), 0.0)
    assert s.status == "safe_stop" and not s.done and np.all(s.v_WP == 0)
    s = ctl.step(np.array([0, 0, 0, 0.06]), 0.05)  # beyond the face (b/2 = 0.041)
    assert s.status == "contact_lost" and s.done and np.all(s.u == 0)
    assert ctl.step(np.zeros(4), 0.1).done  # stays stopped


def test_pose_filter_reduces_noise_and_gain_one_is_raw():
    p = replace(_params(), H=6)
    plant = PusherSliderPlant(
        PlantParams(d=p.d, pose_noise_xy=0.001, pose_noise_theta=0.0087), x0=(0, 0, 0, 0.0), seed=5
    )
    ctl = PushController(p)
    x = plant.measure()
    ctl.reset(x, [(0.2, 0.0)], 0.0)
    raw_err, est_err = [], []
    for k in range(200):
        s = ctl.step(x, k * p.Ts)
        if k > 20:
            truth = plant.true_state
            raw_err.append(x - truth)
            est_err.append(ctl._x_est - truth)
        plant.apply(s.v_WP)
        plant.step()
        x = plant.measure()
    raw, est = np.std(raw_err, axis=0), np.std(est_err, axis=0)
    assert np.all(est < 0.7 * raw)
    assert est[3] < 0.5 * raw[3]  # p_y: the model knows it best, its gain is the lowest
    raw_ctl = PushController(replace(p, pose_filter_gain=1.0))
    raw_ctl.reset(np.zeros(4), [(0.2, 0.0)], 0.0)
    z = np.array([0.001, -0.002, 0.01, 0.003])
    raw_ctl.step(z, 0.0)
    np.testing.assert_array_equal(raw_ctl._x_est, z)


def test_pose_filter_takes_a_jump_seen_twice_but_not_one_outlier():
    p = _params()
    ctl = PushController(p)
    ctl.reset(np.zeros(4), [(0.2, 0.0)], 0.0)
    ctl._filter(np.zeros(4))  # with nothing executing the prediction is the last estimate

    def see(z):
        ctl._executing = np.zeros(2)
        return ctl._filter(np.asarray(z, float)).copy()

    small = see([0.0, 0.002, 0.0, 0.002])
    np.testing.assert_allclose(
        small, [0, p.pose_filter_gain * 0.002, 0, p.contact_filter_gain * 0.002]
    )
    see([0.0, 0.0, 0.0, 0.0])
    outlier = see([0.0, 0.008, 0.0, 0.0])  # one 8 mm outlier is blended, not believed
    assert 0.0 < outlier[1] < 0.5 * 0.008
    see([0.0, 0.0, 0.0, 0.0])
    shove = [0.001, 0.024, 0.002, -0.024]  # a shove: the slider moved, the pusher did not
    first = see(shove)
    assert abs(first[1]) < 0.5 * 0.024
    np.testing.assert_allclose(see(shove), shove)  # seen twice: taken as measured


def test_params_from_strings():
    import pytest

    p = PushControlParams.from_strings(["H=35", "W_H=6,6000,6,0", "c=none", "epsilon=0.002"])
    assert p.H == 35 and p.W_H == (6.0, 6000.0, 6.0, 0.0) and p.c is None and p.epsilon == 0.002
    with pytest.raises(ValueError, match="KEY=VALUE"):
        PushControlParams.from_strings(["nope=1"])
    with pytest.raises(ValueError):
        PushControlParams.from_strings(["H=abc"])
    with pytest.raises(ValueError):
        PushControlParams.from_strings(["H_m=50"])  # H_m > H

"""Delay compensation: the FIFO arithmetic checked against a delayed plant."""

from __future__ import annotations

import numpy as np
import pytest

from control_worker.push.delay import DelayCompensator
from control_worker.push.pusher_slider import PusherSlider
from sim.pusher_plant import PlantParams, PusherSliderPlant

MODEL = PusherSlider(0.062, 0.082, 0.19)


def _commands(n, seed=1):
    rng = np.random.default_rng(seed)
    # always pushing (v_n > 0 in the world x ≈ slider x here): no separation
    return [np.array([rng.uniform(0.002, 0.01), 0.002 * rng.standard_normal()]) for _ in range(n)]


@pytest.mark.parametrize("d", [1, 3, 5])
def test_prediction_is_exact_with_a_perfect_model(d):
    plant = PusherSliderPlant(PlantParams(d=d), x0=(0.0, 0.0, 0.05, 0.005))
    comp = DelayCompensator(MODEL, d, 0.05, substeps=25)
    truth, preds = [], []
    for v in _commands(30):
        x = plant.true_state
        truth.append(x)
        preds.append(comp.predict(x))
        comp.push(v)
        plant.apply(v)
        plant.step()
    truth, preds = np.array(truth), np.array(preds)
    err = np.abs(preds[:-d] - truth[d:]).max()
    assert err < 1e-9
    # the reference code's off-by-one (integrating one command too many or too few) is wrong
    assert np.abs(preds[: -d - 1] - truth[d + 1 :]).max() > 1e3 * max(err, 1e-12)


def test_buffer_holds_exactly_d_commands_oldest_first():
    comp = DelayCompensator(MODEL, 3, 0.05)
    assert len(comp.in_flight) == 3 and all(np.all(v == 0) for v in comp.in_flight)
    for i in range(5):
        comp.push([i, 0.0])
    assert [v[0] for v in comp.in_flight] == [2.0, 3.0, 4.0]


def test_zero_delay_is_identity():
    comp = DelayCompensator(MODEL, 0, 0.05)
    comp.push([0.01, 0.0])
    x = np.array([0.1, 0.2, 0.3, 0.01])
    np.testing.assert_array_equal(comp.predict(x), x)


def test_bad_initial_buffer():
    with pytest.raises(ValueError):
        DelayCompensator(MODEL, 3, 0.05, initial=[[0, 0]])
    with pytest.raises(ValueError):
        DelayCompensator(MODEL, -1, 0.05)

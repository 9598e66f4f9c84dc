"""The pusher–slider model pinned against the reference note's numbers (§2, §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import dblquad

from control_worker.push.pusher_slider import (
    PusherSlider,
    c_from_max_torque,
    rectangle_mean_distance,
    rot_WS,
)

UCLV = PusherSlider(0.068, 0.082, 0.19, c=0.027761)  # c = the value uclv_fompush used
MIT = PusherSlider(0.09, 0.09, 0.3, c=0.036742)
ZERO = np.zeros(4)


def test_contact_face_is_the_back_face():
    assert MIT.p_x == -0.045
    assert PusherSlider(0.062, 0.082, 0.19).p_x == pytest.approx(-0.031)


@pytest.mark.parametrize(("a", "b", "expected"), [(0.09, 0.09, 0.034434), (0.068, 0.082, 0.028771)])
def test_mean_distance_closed_form(a, b, expected):
    assert rectangle_mean_distance(a, b) == pytest.approx(expected, abs=1e-6)
    num, _ = dblquad(lambda y, x: np.hypot(x, y), -a / 2, a / 2, -b / 2, b / 2)
    assert rectangle_mean_distance(a, b) == pytest.approx(num / (a * b), rel=1e-9)
    assert PusherSlider(a, b, 0.3).c == pytest.approx(expected, abs=1e-6)


def test_c_override_and_from_torque():
    assert PusherSlider(0.068, 0.082, 0.19, c=0.02).c == 0.02
    # NMPC's tau_max = 0.0251 N·m for the santal box → the buggy a/√6 value again (§2.2)
    assert c_from_max_torque(0.0251, 0.32, 0.2875) == pytest.approx(0.02781, abs=1e-5)


def test_gamma_at_centre():
    g_l, g_r = MIT.gamma(0.0)
    assert g_l == pytest.approx(0.75, abs=1e-4) and g_r == pytest.approx(-0.75, abs=1e-4)
    g_l, g_r = UCLV.gamma(0.0)
    assert g_l == pytest.approx(0.475, abs=1e-4)
    assert UCLV.gamma_slope(0.0)[0] == pytest.approx(40.14, abs=0.01)
    assert MIT.gamma_slope(0.0)[0] == pytest.approx(25.83, abs=0.01)


def test_uclv_linearisation_numbers():
    A, B = UCLV.linearize(ZERO, [0.01, 0.0], "ST")
    np.testing.assert_allclose(B, [[1, 0], [0, 0.4], [0, -17.65], [0, 0]], atol=5e-3)
    assert A[1, 2] == pytest.approx(0.01) and A[1, 3] == pytest.approx(-0.1765, abs=1e-4)
    assert A[2, 3] == pytest.approx(-5.190, abs=1e-3)
    assert np.count_nonzero(np.abs(A) > 1e-12) == 3
    A, B = UCLV.linearize(ZERO, [0.01, 0.0], "SL")
    np.testing.assert_allclose(B, [[1, 0], [0.19, 0], [-8.382, 0], [-0.475, 1]], atol=1e-3)
    np.testing.assert_allclose(A[:, 3], [-0.0838, -0.0159, -12.27, -0.401], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(A[:, 2], [-0.0019, 0.01, 0, 0], atol=1e-6)


def test_mit_linearisation_and_sliding_nominal():
    A, B = MIT.linearize(ZERO, [0.05, 0.0], "ST")
    np.testing.assert_allclose(B, [[1, 0], [0, 0.4], [0, -13.33], [0, 0]], atol=5e-3)
    assert A[2, 3] == pytest.approx(-14.81, abs=0.01)
    A, B = MIT.linearize(ZERO, [0.05, 0.0], "SL")
    np.testing.assert_allclose(A[:, 3], [-0.5, -0.15, -32.04, -1.292], rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(B, [[1, 0], [0.3, 0], [-10, 0], [-0.75, 1]], atol=1e-3)
    A_r, B_r = MIT.linearize(ZERO, [0.05, 0.0], "SR")
    np.testing.assert_allclose(B_r, [[1, 0], [-0.3, 0], [10, 0], [0.75, 1]], atol=1e-3)
    assert A_r[0, 2] == pytest.approx(-A[0, 2]) and A_r[0, 3] == pytest.approx(-A[0, 3])
    np.testing.assert_allclose(
        MIT.xdot_mode(ZERO, [0.05, 0], "SL"), [0.05, 0.015, -0.5, -0.0375], atol=1e-4
    )
    np.testing.assert_allclose(
        MIT.xdot_mode(ZERO, [0.05, 0], "SR"), [0.05, -0.015, 0.5, 0.0375], atol=1e-4
    )


def test_linearisation_matches_finite_differences_off_nominal():
    x0 = np.array([0.01, -0.02, 0.3, 0.012])
    u0 = np.array([0.012, 0.004])
    for mode in ("ST", "SL", "SR"):
        A, B = UCLV.linearize(x0, u0, mode)
        for i in range(4):
            e = np.zeros(4)
            e[i] = 1e-6
            fd = (UCLV.xdot_mode(x0 + e, u0, mode) - UCLV.xdot_mode(x0 - e, u0, mode)) / 2e-6
            np.testing.assert_allclose(A[:, i], fd, atol=1e-6)
        np.testing.assert_allclose(B @ u0, UCLV.xdot_mode(x0, u0, mode), atol=1e-12)


def test_discretisation_and_cone_rows():
    A, B = UCLV.linearize(ZERO, [0.01, 0.0], "ST")
    Ad, Bd = PusherSlider.discretize(A, B, 0.05)
    np.testing.assert_allclose(Ad, np.eye(4) + 0.05 * A)
    np.testing.assert_allclose(Bd, 0.05 * B)
    E, D, g = MIT.cone_constraints(ZERO, [0.05, 0.0], "ST")
    np.testing.assert_allclose(D, [[-0.75, 1], [-0.75, -1]], atol=1e-4)
    np.testing.assert_allclose(g, [0.0375, 0.0375], atol=1e-5)
    np.testing.assert_allclose(E[:, 3], [-0.05 * 25.83, 0.05 * 25.83], atol=2e-3)
    E, D, g = MIT.cone_constraints(ZERO, [0.05, 0.0], "SL", margin=0.005)
    np.testing.assert_allclose(D, [[0.75, -1]], atol=1e-4)
    assert g[0] == pytest.approx(-0.0375 - 0.005, abs=1e-5)
    E, D, g = MIT.cone_constraints(ZERO, [0.05, 0.0], "SR", margin=0.005)
    np.testing.assert_allclose(D, [[0.75, 1]], atol=1e-4)
    assert g[0] == pytest.approx(-0.0375 - 0.005, abs=1e-5)


def test_cone_rows_agree_with_mode_classification():
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = np.array([0, 0, 0, rng.uniform(-0.03, 0.03)])
        u = np.array([rng.uniform(0.001, 0.02), rng.uniform(-0.02, 0.02)])
        # exact rows at the state itself (deviation 0 about (x, u))
        E, D, g = UCLV.cone_constraints(x, u, "ST")
        inside = bool(np.all(g >= -1e-12))
        assert inside == (UCLV.mode(x, u) == "ST")


def test_mode_classification():
    assert UCLV.mode(ZERO, [0.01, 0.0]) == "ST"
    assert UCLV.mode(ZERO, [0.01, 0.006]) == "SL"
    assert UCLV.mode(ZERO, [0.01, -0.006]) == "SR"
    assert UCLV.mode(ZERO, [0.0, 0.0]) == "ST"
    np.testing.assert_array_equal(UCLV.xdot(ZERO, [-0.01, 0.003]), [0, 0, 0, 0.003])


def _contact_point_velocity(model, x, xd):
    """d/dt of the material point of S under the contact (p_y frozen)."""
    dR = np.array([[-np.sin(x[2]), -np.cos(x[2])], [np.cos(x[2]), -np.sin(x[2])]])
    return xd[:2] + xd[2] * dR @ np.array([model.p_x, x[3]])


@settings(max_examples=60, deadline=None)
@given(
    theta=st.floats(-3.0, 3.0),
    p_y=st.floats(-0.04, 0.04),
    v_n=st.floats(0.001, 0.05),
    ratio=st.floats(-3.0, 3.0),
)
def test_kinematic_consistency(theta, p_y, v_n, ratio):
    """Sticking ⇒ the slider's material point under the pusher moves with the pusher.

    Sliding ⇒ the normal components still agree and ṗ_y is the tangential slip."""
    x = np.array([0.1, -0.2, theta, p_y])
    u = np.array([v_n, ratio * v_n])
    xd = UCLV.xdot(x, u)
    v_C = rot_WS(theta).T @ _contact_point_velocity(UCLV, x, xd)  # in S
    if UCLV.mode(x, u) == "ST":
        np.testing.assert_allclose(v_C, u, atol=1e-12)
        assert xd[3] == 0.0
    else:
        assert v_C[0] == pytest.approx(u[0], abs=1e-12)
        assert xd[3] == pytest.approx(u[1] - v_C[1], abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    theta=st.floats(-1.0, 1.0),
    p_y=st.floats(-0.04, 0.04),
    v_n=st.floats(0.0005, 0.05),
    v_t=st.floats(-0.05, 0.05),
)
def test_mirror_symmetry(theta, p_y, v_n, v_t):
    """Mirroring about the slider's x axis maps SL ↔ SR and flips y, θ, p_y."""
    x = np.array([0.0, 0.0, theta, p_y])
    xm = np.array([0.0, 0.0, -theta, -p_y])
    g_l, g_r = UCLV.gamma(p_y)
    gm_l, gm_r = UCLV.gamma(-p_y)
    assert g_l == pytest.approx(-gm_r, rel=1e-12) and g_r == pytest.approx(-gm_l, rel=1e-12)
    xd = UCLV.xdot(x, [v_n, v_t])
    xdm = UCLV.xdot(xm, [v_n, -v_t])
    np.testing.assert_allclose(xdm, xd * np.array([1, -1, -1, -1]), atol=1e-12)
    swap = {"ST": "ST", "SL": "SR", "SR": "SL"}
    mode, mode_m = UCLV.mode(x, [v_n, v_t]), UCLV.mode(xm, [v_n, -v_t])
    if abs(v_t - g_l * v_n) > 1e-12 and abs(v_t - g_r * v_n) > 1e-12:
        assert mode_m == swap[mode]


@settings(max_examples=30, deadline=None)
@given(theta=st.floats(-3.0, 3.0), p_y=st.floats(-0.04, 0.04), v_n=st.floats(0.001, 0.05))
def test_world_input_is_a_rotation(theta, p_y, v_n):
    x = np.array([0.0, 0.0, theta, p_y])
    u = np.array([v_n, 0.3 * v_n])
    np.testing.assert_allclose(UCLV.xdot_world(x, rot_WS(theta) @ u), UCLV.xdot(x, u), atol=1e-12)


def test_integrator_converges_and_is_driftless():
    x0 = np.array([0.0, 0.0, 0.1, 0.01])
    u = np.array([0.01, 0.003])
    coarse = UCLV.integrate(x0, u, 1.0, substeps=10)
    fine = UCLV.integrate(x0, u, 1.0, substeps=400)
    assert np.max(np.abs(coarse - fine)) < 1e-7
    np.testing.assert_array_equal(UCLV.integrate(x0, [0.0, 0.0], 1.0), x0)
    # sticking straight push from the centre: pure translation along the slider's x
    out = UCLV.integrate(np.zeros(4), [0.01, 0.0], 2.0)
    np.testing.assert_allclose(out, [0.02, 0, 0, 0], atol=1e-12)
    # world-frame input held: the same as body-frame when θ does not change
    np.testing.assert_allclose(
        UCLV.integrate(np.zeros(4), [0.01, 0.0], 2.0, world=True), out, atol=1e-12
    )


def test_bad_parameters_raise():
    with pytest.raises(ValueError):
        PusherSlider(-0.1, 0.1, 0.2)
    with pytest.raises(ValueError):
        PusherSlider(0.1, 0.1, 0.2, c=0.0)


@settings(max_examples=80, deadline=None)
@given(
    theta=st.floats(-3.0, 3.0),
    p_y=st.floats(-0.04, 0.04),
    v_n=st.floats(-0.01, 0.05),
    v_t=st.floats(-0.05, 0.05),
)
def test_fast_xdot_equals_matrix_form(theta, p_y, v_n, v_t):
    x = np.array([0.3, -0.1, theta, p_y])
    u = np.array([v_n, v_t])
    if v_n <= 0:
        expected = np.array([0, 0, 0, v_t])
    else:
        expected = UCLV.xdot_mode(x, u, UCLV.mode(x, u))
    np.testing.assert_allclose(UCLV.xdot(x, u), expected, atol=1e-12)

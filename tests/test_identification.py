"""Online identification of c, μ_p and the centre-of-friction offset, and its use by the MPC."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control_worker.push.control import PushController
from control_worker.push.identification import PushIdentifier
from control_worker.push.mpc import FamilyMPC
from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider, rot_WS

P = PushControlParams()
# the drives below are noise-free: tell the filters so, or they average like for a tracker
QUIET = replace(P, ident_theta_sigma=math.radians(0.02), ident_py_sigma=1e-5)


def _drive(ident: PushIdentifier, truth: PusherSlider, commands, x0, offset=0.0, slide=False):
    """Feed the identifier a noise-free push of `truth` (centre of friction at `offset`)."""
    x = np.asarray(x0, dtype=float)
    ident.observe(x, np.zeros(2), False, in_contact=False)  # a new push: a new window
    ident.observe(x, np.asarray(commands[0]), slide, in_contact=True)
    for u in commands:
        xs = x.copy()
        xs[3] -= offset
        xs = truth.integrate(xs, rot_WS(float(x[2])) @ np.asarray(u), P.Ts, 5, world=True)
        xs[3] += offset
        x = xs
        ident.observe(x, np.asarray(u), slide, in_contact=True)
    return x


def test_identifies_c_and_mu_p_of_a_mismatched_model():
    truth = PusherSlider(P.a, P.b, 0.8 * P.mu_p, c=1.3 * P.model().c)
    ident = PushIdentifier(QUIET)
    # sticking pushes at an offset turn the slider (they excite c) …
    cmds = [(0.005, 0.0)] * 60 + [(0.005, 0.0)] * 60
    x = _drive(ident, truth, cmds, (0.0, 0.0, 0.0, 0.02))
    _drive(ident, truth, [(0.005, 0.0)] * 60, (x[0], x[1], x[2], -0.02))
    assert ident.estimate().updates_c > 5
    assert ident.c == pytest.approx(truth.c, rel=0.03)
    # … slides along the face inform μ_p
    for py in (0.015, -0.015, 0.01, -0.01):
        _drive(ident, truth, [(0.005, -math.copysign(0.012, py))] * 11, (0, 0, 0, py), slide=True)
    assert ident.estimate().updates_mu >= 3
    assert ident.mu_p == pytest.approx(truth.mu_p, rel=0.1)


def test_identifies_the_centre_of_friction_offset_from_straight_pushes():
    truth = PusherSlider(P.a, P.b, P.mu_p)
    ident = PushIdentifier(QUIET)
    _drive(ident, truth, [(0.005, 0.0)] * 600, (0.0, 0.0, 0.0, 0.006), offset=0.004)
    assert ident.offset_y == pytest.approx(0.004, abs=5e-4)


def test_estimates_stay_within_physical_bounds_and_need_excitation():
    ident = PushIdentifier(P)
    c0 = ident.c
    # a straight push through the centre says nothing about c
    _drive(ident, P.model(), [(0.005, 0.0)] * 100, (0.0, 0.0, 0.0, 0.0))
    assert ident.estimate().updates_c == 0 and ident.c == pytest.approx(c0)
    # absurd data (the slider spinning hard) cannot push c outside its bounds
    for k in range(40):
        ident.observe(np.array([0.0, 0.0, 0.2 * k, 0.02]), np.array([0.005, 0.0]), False, True)
    lo, hi = P.ident_c_bounds
    assert lo * c0 <= ident.c <= hi * c0
    assert abs(ident.offset_y) <= P.b / 4


def test_mpc_set_model_updates_the_qps_in_place_like_a_fresh_build():
    new = PusherSlider(P.a, P.b, 0.15, c=1.3 * P.model().c)
    updated = FamilyMPC(P)
    solvers = [qp.solver for qp in updated.qps]
    updated.set_model(new)
    fresh = FamilyMPC(P, new)
    assert [qp.solver for qp in updated.qps] == solvers  # the same OSQP problems
    for dx in ([0.001, 0.002, 0.01, 0.005], [0.0, -0.003, -0.02, -0.01], [0.0, 0.0, 0.0, 0.02]):
        a, b = updated.solve(np.array(dx)), fresh.solve(np.array(dx))
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        np.testing.assert_allclose(a.costs, b.costs, rtol=1e-6)
        assert a.mode == b.mode


def test_controller_identification_is_switchable():
    off = PushController(replace(P, identify=False))
    assert off.ident is None and off.ident_estimate is None
    on = PushController(replace(P, identify=True))
    on.reset(np.zeros(4), [(0.1, 0.0)], 0.0)
    est = on.ident_estimate
    assert est is not None and est.c == pytest.approx(P.model().c)
    assert PushControlParams.from_strings(["identify=true"]).identify is True
    with pytest.raises(ValueError, match="ident_window"):
        replace(P, ident_window=1)

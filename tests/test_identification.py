"""Online identification of c, μ_p and the centre-of-friction offset, and its use by the MPC."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from control_worker.push.control import PushController
from control_worker.push.identification import PushIdentifier
from control_worker.push.mpc import FamilyMPC
from control_worker.push.params import TABLE4_MU_P, PushControlParams
from control_worker.push.pusher_slider import PusherSlider, cone_edges, rot_WS

# Table 4's model (μ_sp 0.19, not the controller's lower bound) against truths 20–30 % off it:
# the identifier's own prior is centred on the model it is given
P = replace(PushControlParams(), mu_p=TABLE4_MU_P)
# the drives below are noise-free: tell μ_p's filter so, or it averages like for a tracker
# (c and o_y keep the tracker's heading-noise model: their grid needs a posterior that is not a
# spike between two grid points)
QUIET = replace(P, ident_py_sigma=1e-5)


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
    # sticking pushes at an offset turn the slider (they excite c; at ±10 mm they stick on
    # the truth's μ_p, which is not known yet) …
    x = _drive(ident, truth, [(0.005, 0.0)] * 120, (0.0, 0.0, 0.0, 0.01))
    _drive(ident, truth, [(0.005, 0.0)] * 60, (x[0], x[1], x[2], -0.01))
    assert ident.estimate().updates_c > 5
    assert ident.c == pytest.approx(truth.c, rel=0.03)
    # … slides along the face inform μ_p
    for py in (0.015, -0.015, 0.01, -0.01):
        _drive(ident, truth, [(0.005, -math.copysign(0.012, py))] * 11, (0, 0, 0, py), slide=True)
    assert ident.estimate().updates_mu >= 3
    assert ident.mu_p == pytest.approx(truth.mu_p, rel=0.1)


def test_slides_seen_before_c_is_known_are_rescored_once_it_is():
    """μ_p's windows scored at the model's c (30 % low here) read μ_p 30 % low for the rest
    of the push: once turns have measured c, the stored windows count at the new c."""
    truth = PusherSlider(P.a, P.b, 0.8 * P.mu_p, c=1.3 * P.model().c)
    ident = PushIdentifier(QUIET)
    for py in (0.015, -0.015, 0.01, -0.01):
        _drive(ident, truth, [(0.005, -math.copysign(0.012, py))] * 11, (0, 0, 0, py), slide=True)
    assert ident.c == P.model().c  # slides do not measure c
    x = _drive(ident, truth, [(0.005, 0.0)] * 120, (0.0, 0.0, 0.0, 0.01))
    _drive(ident, truth, [(0.005, 0.0)] * 60, (x[0], x[1], x[2], -0.01))
    assert ident.c == pytest.approx(truth.c, rel=0.03)
    _drive(ident, truth, [(0.005, -0.012)] * 11, (0, 0, 0, 0.015), slide=True)
    assert ident.mu_p == pytest.approx(truth.mu_p, rel=0.1)


def test_each_candidate_s_turn_is_the_sticking_map_within_its_cone():
    """A period of a heading track adds, per candidate (c, o_y), the sticking map's turn with
    v_t clipped to that candidate's motion cone (an in-place rewrite of these sums once
    dropped a term of the right edge's numerator, for 46 of the 779 candidates here)."""
    ident = PushIdentifier(P)
    z0 = np.array([0.0, 0.0, 0.0, 0.012])
    ident.observe(z0, np.array([0.005, 0.0]), False, in_contact=True)  # opens the track
    u = np.array([0.006, 0.004])  # outside some candidates' cones, inside others'
    turn0 = ident._turn.copy()
    ident.observe(z0 + np.array([0.0003, 0.0, 0.0, 0.0]), u, False, in_contact=True)
    pyc = z0[3] - ident._cand_oy
    g_l, g_r = cone_edges(ident._cand_c2, P.model().p_x, ident.mu_p, pyc)
    vt = np.clip(u[1], g_r * u[0], g_l * u[0])
    assert np.any(vt != u[1]) and np.any(vt == u[1])
    px = P.model().p_x
    expected = P.Ts * (px * vt - pyc * u[0]) / (ident._cand_c2 + px * px + pyc * pyc)
    np.testing.assert_allclose(ident._turn - turn0, expected, rtol=1e-12, atol=1e-15)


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


def test_the_identifier_reads_each_frame_as_captured_with_the_command_before_it():
    """A measurement carried to the present by the model would feed the model's own motion
    back to the identifier as data: the controller gives it the capture, with the command
    that ran in the period before the capture, once per frame; a frame skipped breaks its
    tracks."""
    ctl = PushController(replace(P, identify=True))
    ident = ctl.ident
    assert ident is not None
    seen: list[tuple[int, np.ndarray, np.ndarray]] = []
    breaks: list[int] = []
    ident.observe = lambda z, u_S, slide, in_contact: bool(seen.append((k, z, u_S)))  # type: ignore[method-assign]
    ident.restart = lambda: breaks.append(k)  # type: ignore[method-assign]
    cap = [np.array([0.001 * j, 0.0, 0.0, 0.0]) for j in range(20)]  # the frame of period j
    ctl.reset(cap[0], [(0.3, 0.0)], 0.0)
    ages = [0] + [1] * 9 + [2] + [1] * 3  # a frame seen twice (age 2), then one skipped
    decided = []
    for k, age in enumerate(ages):
        decided.append(ctl.step(cap[k - age], k * P.Ts, age * P.Ts).v_WP)
    ran = [np.zeros(2)] * P.d + decided  # the command that ran in period j (the delay line)
    assert [k for k, _, _ in seen] == [k for k in range(2, len(ages)) if k != 10]
    for k, z, u_S in seen:
        j = k - ages[k]  # the frame's period
        np.testing.assert_array_equal(z, cap[j])
        np.testing.assert_allclose(u_S, ran[j - 1])  # θ = 0: the slider frame is the world's
    assert breaks == [11]  # frame 9 came after 8, frame 10 never


def _closed_loop(params: PushControlParams, truth: PusherSlider, steps: int) -> PushController:
    """The controller pushing a noise-free `truth` (no delay in the world) for `steps` periods."""
    ctl = PushController(params)
    x = np.array([0.0, 0.0, math.radians(2.0), 0.015])
    ctl.reset(x, [(0.5, 0.0)], 0.0)
    for k in range(steps):
        s = ctl.step(x, k * params.Ts)
        assert not s.done, s.reason
        x = truth.integrate(x, s.v_WP, params.Ts, 5, world=True)
    return ctl


def test_identified_model_feeds_the_estimator_and_the_qps_only_when_asked():
    truth = PusherSlider(P.a, P.b, 0.8 * P.mu_p, c=1.3 * P.model().c)
    nominal = P.model()
    # by default the identified c and μ_p stay with the identifier (the offset is adopted)
    kept = _closed_loop(replace(QUIET, identify=True), truth, 120)
    assert kept.model == nominal and kept.ident_estimate != PushIdentifier(P).estimate()
    # where an estimate goes, not whether it is sure yet: any change beyond 2 % is adopted
    asked = replace(QUIET, identify=True, ident_adopt_model=True, ident_adopt_sigmas=0.0)
    ctl = _closed_loop(asked, truth, 120)
    # the pose filter and the delay predictor use the identified model …
    assert ctl.model != nominal
    assert ctl.delay.model == ctl.model
    # … while the QPs keep the nominal one (ident_mpc off by default)
    assert all(qp.model == nominal for qp in ctl.mpc.qps)
    both = _closed_loop(replace(asked, ident_mpc=True), truth, 120)
    assert both.model != nominal
    assert all(qp.model == both.model for qp in both.mpc.qps)


def test_a_shove_is_not_read_as_a_centre_of_friction_offset():
    # a push through the centre of friction, then the slider shoved 24 mm sideways (p_y jumps
    # with it): the window across the shove must not turn the jump into an offset
    ident = PushIdentifier(QUIET)
    x = _drive(ident, P.model(), [(0.005, 0.0)] * 15, (0.0, 0.0, 0.0, 0.0))
    x = x + np.array([0.0, 0.024, 0.0, -0.024])
    for _ in range(32):  # the pusher keeps pushing through the shove
        x = P.model().integrate(x, rot_WS(float(x[2])) @ np.array([0.005, 0.0]), P.Ts, 5, True)
        ident.observe(x, np.array([0.005, 0.0]), False, in_contact=True)
    assert abs(ident.offset_y) < 0.001


def test_the_contact_bound_stays_on_the_face_with_an_offset():
    # a large lateral error makes the MPC slide the contact as far as it may; with a
    # centre-of-friction offset o_y the QPs see p_y − o_y, but the face ends at |p_y| = b/2
    mpc = FamilyMPC(P)
    oy = 0.015
    sol = mpc.solve(np.array([0.0, 0.03, 0.0, 0.02 - oy]), py_shift=oy)
    assert sol.feasible and sol.predicted_dx is not None
    py_face = sol.predicted_dx[:, 3] + oy
    bound = P.lam * P.b / 2.0
    assert py_face.max() <= bound + 1e-5
    assert py_face.max() > bound - 0.005  # it does go there: the bound is what holds it


def test_tracker_noise_on_a_straight_push_does_not_move_c():
    # the exact model pushed straight through its centre, seen with the tracker's noise
    # (1 mm, 0.5°): Δθ over a window is noise, so c must stay where it is while o_y learns
    rng = np.random.default_rng(1)
    ident = PushIdentifier(P)
    x = np.zeros(4)
    u = np.array([0.005, 0.0])
    ident.observe(x, np.zeros(2), False, in_contact=False)
    for _ in range(300):
        x = P.model().integrate(x, rot_WS(float(x[2])) @ u, P.Ts, 5, world=True)
        noise = rng.normal(0.0, 1.0, 4) * np.array([0.001, 0.001, math.radians(0.5), 0.001])
        ident.observe(x + noise, u, False, in_contact=True)
    assert ident.estimate().updates_offset > 20
    assert ident.c == pytest.approx(P.model().c, rel=0.02)
    assert abs(ident.offset_y) < 0.002


def _noisy_slides(ident: PushIdentifier, truth: PusherSlider, pys, u, seed: int) -> None:
    """Commanded slides of 11 periods from each start p_y in ``pys``, towards the face's
    centre (u = (v_n, |v_t|)), seen through a tracker's noise (1 mm on p_y, 0.5° heading)."""
    rng = np.random.default_rng(seed)
    for py in pys:
        x = np.array([0.0, 0.0, 0.0, py])
        cmd = np.array([u[0], -math.copysign(u[1], py)])
        ident.observe(x, np.zeros(2), False, in_contact=False)
        for _ in range(11):
            x = truth.integrate(x, rot_WS(float(x[2])) @ cmd, P.Ts, 5, world=True)
            noisy = x + np.array([0, 0, rng.normal(0, math.radians(0.5)), rng.normal(0, 1e-3)])
            ident.observe(noisy, cmd, True, in_contact=True)


def test_a_slide_informs_mu_p_but_holds_c_and_the_offset():
    """In a slide the brick's contact point moves with the pusher less the slip, measured from
    two noisy p_y readings: 1 mm of tracker noise on a 10 mm slip read as a turn moved c (to its
    lower bound on MuJoCo). A window with a commanded slide updates μ_p only."""
    truth = PusherSlider(P.a, P.b, 0.8 * P.mu_p)  # the model's own c: nothing to learn
    ident = PushIdentifier(P)
    _noisy_slides(ident, truth, (0.015, -0.015, 0.01, -0.01) * 3, (0.01, 0.02), seed=3)
    est = ident.estimate()
    assert est.updates_mu >= 6
    assert (est.c, est.offset_y, est.updates_c) == (P.model().c, 0.0, 0)


@pytest.mark.parametrize("seed", range(4))
def test_mu_p_through_the_tracker_s_noise_is_read_from_every_frame_of_a_push(seed):
    """The corrections of a shove recovery: short slides between sticking stretches, p_y seen
    with the tracker's 1 mm. Scored from the two frames at a window's ends, μ_p read −30 to
    +23 % on the model plant with c × 1.3 and μ_p × 0.8 (disturbance, seeds 0–4); p_y does not
    move while the contact sticks, so the frames around a slide pin its ends, and a filter over
    every frame reads μ_p within 10 % (c known here: the turns tell it, the slides do not)."""
    truth = PusherSlider(P.a, P.b, 0.8 * P.mu_p, c=1.3 * P.model().c)
    ident = PushIdentifier(replace(P, c=truth.c))  # the model's c is the truth's
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    ident.observe(x, np.zeros(2), False, in_contact=False)
    for k in range(48):  # 48 corrections: stick 1 s, slide 0.4 s beyond the cone, each way
        side = 1.0 if k % 2 else -1.0
        for cmd, slide, n in (((0.005, 0.0), False, 20), ((0.01, side * 0.006), True, 8)):
            for _ in range(n):
                x = truth.integrate(x, rot_WS(float(x[2])) @ np.asarray(cmd), P.Ts, 5, world=True)
                noisy = x + np.array([0.0, 0.0, 0.0, rng.normal(0.0, 1e-3)])
                ident.observe(noisy, np.asarray(cmd), slide, in_contact=True)
    assert ident.estimate().updates_mu >= 40  # about one posterior with news per slide
    assert ident.mu_p == pytest.approx(truth.mu_p, rel=0.1)


def test_the_contact_filters_batches_are_the_plain_recursion():
    """μ_p's contact filters are scored a batch at a time in closed form; they must be the
    plain recursion, period by period: each candidate's p_y predicted through its cone (taken
    at the p_y measured at the period's start) and corrected with the shared gain."""
    ident = PushIdentifier(P)
    rng = np.random.default_rng(4)
    py = 0.004
    ident.observe(np.array([0.0, 0.0, 0.0, py]), np.zeros(2), False, in_contact=False)
    periods = []
    for k in range(137):  # sticking, slides each way and a restart
        u = np.array([0.004 + 0.006 * rng.random(), rng.normal(0.0, 0.004)])
        if k == 70:
            ident.observe(np.array([0.0, 0.0, 0.0, py]), np.zeros(2), False, in_contact=False)
        py = float(np.clip(py + rng.normal(0.0, 0.0004), -0.02, 0.02))
        ident.observe(np.array([0.0, 0.0, 0.0, py]), u, bool(abs(u[1]) > 0.003), in_contact=True)
        periods.append((py, u))
    tracks = ident._contact
    cost, r0 = tracks.cost(tracks._oy, tracks.r0 + 1)
    # the plain recursion over the kept periods
    c2 = tracks.c2_grid[r0 : r0 + tracks.rows][:, None]
    mu = ident.mu_grid[None, :]
    want = np.zeros_like(cost)
    x = None
    for y, vn, vt, at, S, K in tracks.kept:
        if vn == 0.0:
            x = np.full(cost.shape, y - tracks._oy)
            continue
        g_l, g_r = cone_edges(c2, P.model().p_x, mu, at - tracks._oy)
        x = x + P.Ts * (vt - np.clip(vt, g_r * vn, g_l * vn))
        nu = (y - tracks._oy) - x
        want += nu * nu / S
        x = x + K * nu
    assert len(tracks.kept) == 137 and sum(row[1] == 0.0 for row in tracks.kept) == 2
    np.testing.assert_allclose(cost, want, rtol=1e-9, atol=1e-12)


def test_slides_that_hardly_tell_mu_p_apart_leave_it_near_the_model_s_and_say_so():
    """Slides far outside every cone (v_t = 4 v_n) slip nearly as much at any μ_p: through
    1 mm of tracker noise they hardly inform it. A flat prior's posterior mean over the grid's
    [0.05, 0.8] then read high (+30 to +104 % on the straight push of the model plant with
    μ_p × 0.8); the estimate must stay near the model's and report its spread."""
    truth = PusherSlider(P.a, P.b, P.mu_p)  # the model itself
    reads = []
    for seed in range(8):
        ident = PushIdentifier(P)
        _noisy_slides(ident, truth, (0.012, -0.012) * 2, (0.002, 0.008), seed=5 + 100 * seed)
        est = ident.estimate()
        assert est.updates_mu >= 2
        reads.append(est.mu_p / truth.mu_p)
        assert est.mu_sigma > 0.1 * est.mu_p  # not measured, and it says so
    assert 0.8 < float(np.median(reads)) < 1.2, reads


def test_the_tracker_s_heading_noise_on_a_straight_push_does_not_collapse_c():
    """The tracker's heading error is larger than ident_theta_sigma (p95 ≈ 1.8°) and enters
    its p_y too (the contact is seen from the tracked pose: δp_y = −p_x δθ). Windows picked by
    their measured turn were the noisy ones, a turn without a cause, which reads as c → 0 (on
    MuJoCo `proposed` c fell to its lower bound); excitation is the commanded turn."""
    rng = np.random.default_rng(2)
    ident = PushIdentifier(P)
    x = np.zeros(4)
    u = np.array([0.005, 0.0])
    ident.observe(x, np.zeros(2), False, in_contact=False)
    for _ in range(600):
        x = P.model().integrate(x, rot_WS(float(x[2])) @ u, P.Ts, 5, world=True)
        dth = rng.normal(0.0, math.radians(1.0))
        seen = x + np.array([0.0, 0.0, dth, -P.model().p_x * dth])
        ident.observe(seen, u, False, in_contact=True)
    est = ident.estimate()
    assert est.updates_c == 0
    # without a commanded turn c may wander within its own spread, but not beyond it (the
    # controller adopts neither) and not toward its lower bound
    assert abs(est.c - P.model().c) < P.ident_adopt_sigmas * est.c_sigma
    assert est.c > 0.8 * P.model().c


def test_a_commanded_turn_measures_c_and_leaves_the_offset_alone():
    """A straight push, then sticking turns at p_y = −25 mm of a slider whose c is 1.4 × the
    model's, with its centre of friction on the geometric centre: c is found and o_y stays
    near 0, within its own spread. One turn rate cannot tell c from o_y; updated jointly from
    one scalar per window, most of each turn's innovation went into o_y (−1.6 mm on MuJoCo's
    symmetric brick, a steady 3° heading error)."""
    truth = PusherSlider(P.a, P.b, P.mu_p, c=1.4 * P.model().c)
    ident = PushIdentifier(QUIET)
    x = _drive(ident, truth, [(0.005, 0.0)] * 60, (0.0, 0.0, 0.0, 0.0))
    _drive(ident, truth, [(0.005, 0.0)] * 60, (x[0], x[1], x[2], -0.025))
    est = ident.estimate()
    assert est.updates_c > 3
    assert est.c == pytest.approx(truth.c, rel=0.05)
    assert abs(est.offset_y) < min(0.0015, P.ident_adopt_sigmas * est.offset_sigma)


def _coloured_heading_noise(rng: np.random.Generator, n: int) -> np.ndarray:
    """A tracker-like heading error: white 0.7° on a slow first-order 0.35° (τ = 10 s)."""
    phi = math.exp(-P.Ts / 10.0)
    slow = np.zeros(n)
    slow[0] = rng.normal(0.0, math.radians(0.35))
    for k in range(1, n):
        slow[k] = phi * slow[k - 1] + rng.normal(0.0, math.radians(0.35) * math.sqrt(1 - phi**2))
    return slow + rng.normal(0.0, math.radians(0.7), n)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_large_offset_is_adopted_within_six_seconds_and_a_slow_heading_error_is_not(seed):
    """A straight push through the geometric centre, seen with a coloured heading error:
    a slider whose centre of friction is 8 mm off is known to be offset within 6 s (a 30 mm
    push: the estimate clear of 0 by twice its spread, so the controller adopts it), while a
    symmetric one is never claimed offset over a 75 mm push, although its heading error
    drifts by tenths of a degree over seconds (a fit that took that error for white noise
    followed the drift). The spread includes c's: a straight push does not tell c, and the
    turn an offset gives scales with 1 / (c² + p_x²)."""
    truth = P.model()
    u = np.array([0.005, 0.0])
    for offset in (0.008, 0.0):
        rng = np.random.default_rng(seed)
        noise = _coloured_heading_noise(rng, 300)
        ident = PushIdentifier(P)
        x = np.zeros(4)
        ident.observe(x, np.zeros(2), False, in_contact=False)
        claimed = []
        for k in range(300):
            xs = x.copy()
            xs[3] -= offset
            xs = truth.integrate(xs, rot_WS(float(x[2])) @ u, P.Ts, 5, world=True)
            xs[3] += offset
            x = xs
            ident.observe(x + np.array([0.0, 0.0, noise[k], 0.0]), u, False, in_contact=True)
            est = ident.estimate()
            claimed.append(abs(est.offset_y) > max(0.002, P.ident_adopt_sigmas * est.offset_sigma))
        if offset:
            assert any(claimed[:120])
            assert ident.offset_y == pytest.approx(offset, abs=0.0015)
        else:
            assert not any(claimed)


class _Estimates:
    """Stands in for the identifier: hands the controller one estimate per period."""

    def __init__(self, offsets):
        self.offsets = list(offsets)
        self.now = (0.0, 0.01)

    def observe(self, *args, **kwargs) -> bool:
        self.now = self.offsets.pop(0)
        return True

    def estimate(self):
        oy, sigma = self.now
        c = P.model().c
        return replace(PushIdentifier(P).estimate(), c=c, offset_y=oy, offset_sigma=sigma)


def test_the_controller_moves_its_offset_only_to_the_near_edge_of_the_estimate_s_band():
    """The split table's first clear offset estimate was 13–14 mm against the 8–9 mm it
    settled at; adopted whole, it cost a slide there and another back. The offset in use
    moves only when it lies more than 1 mm outside the estimate's 2 σ band, and then to the
    band's near edge; so it also follows an estimate that has become sure (a floor of 2 mm
    on the gap left it 1.5 mm off one sure to 0.1 mm for good)."""
    ctl = PushController(replace(P, identify=True))
    ctl.reset(np.zeros(4), [(0.1, 0.0)], 0.0)
    ctl.ident = est = _Estimates(
        [(0.014, 0.003), (0.009, 0.001), (0.011, 0.0005), (0.0105, 0.0001), (0.0115, 0.0001)]
    )
    used = []
    for _ in range(5):
        est.observe()
        ctl._adopt()
        used.append(ctl._offset)
    assert used == pytest.approx([0.008, 0.008, 0.010, 0.010, 0.0113])


def test_an_offset_read_from_an_early_heading_drift_is_not_adopted():
    """The model plant with c × 1.3 has no offset, but its straight push read 2.7 ± 1.0 mm
    after 8 s (seed 17, the tracker's slow heading error); adopted (0.7 mm, the band's edge),
    that offset switched the push 11 times after 2 s, against once without identification."""
    ctl = PushController(replace(P, identify=True))
    ctl.reset(np.zeros(4), [(0.1, 0.0)], 0.0)
    ctl.ident = est = _Estimates([(0.0027, 0.001), (0.0002, 0.001)])
    for _ in range(2):
        est.observe()
        ctl._adopt()
        assert ctl._offset == 0.0

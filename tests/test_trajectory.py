"""Trajectory generation by frame switching: X of (12), references (13)–(14), switching."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_worker.push.trajectory import Trajectory, error_in_frame, fillet, pose_matrix


def test_pose_matrix_of_the_seed_example():
    X = pose_matrix([(0.07, 0.0), (0.12, 0.10)], start_xy=(0, 0), start_heading=0.0)
    np.testing.assert_allclose(
        X, [[0.07, 0, 0], [0.07, 0, 1.1071], [0.12, 0.10, 1.1071]], atol=1e-4
    )


def test_pose_matrix_uses_absolute_headings_and_turns_the_short_way():
    X = pose_matrix([(1, 0), (1, 1), (0, 1), (0, 0)], start_heading=0.0)
    np.testing.assert_allclose(
        X[:, 2],
        [0, math.pi / 2, math.pi / 2, math.pi, math.pi, 3 * math.pi / 2, 3 * math.pi / 2],
        atol=1e-12,
    )
    X = pose_matrix([(1, 0), (2, -0.5)], start_heading=0.0)
    assert X[1, 2] == pytest.approx(math.atan2(-0.5, 1))
    with pytest.raises(ValueError):
        pose_matrix([(0, 0)])


def test_translation_reference_and_state_based_switch():
    tr = Trajectory([(0.07, 0.0), (0.12, 0.10)], v=0.005, alpha=math.radians(5))
    tr.start(np.array([0.0, 0.002, 0.0, 0.0]), t=0.0)
    f = tr.frame
    assert f.kind == "translate" and f.origin == (0.0, 0.002)
    assert f.heading0 == pytest.approx(math.atan2(-0.002, 0.07))  # towards P1 from where it is
    np.testing.assert_allclose(
        tr.ref_pose(2.0)[:2],
        np.array(f.origin) + 0.01 * np.array([math.cos(f.heading0), math.sin(f.heading0)]),
        atol=1e-12,
    )
    v = tr.horizon_velocities(13.93, 4, 0.05)  # the nominal end: L / v = 14.006 s
    np.testing.assert_allclose(v[:, 0], [0.005, 0.005, 0.0, 0.0])
    # the clock alone does not switch: still short of the end at t = 20 s
    assert tr.update(np.array([0.05, 0.0, 0.0, 0.0]), 20.0).status == "tracking"
    ev = tr.update(np.array([0.0695, 0.0012, 0.05, 0.0]), 21.0)
    assert ev.status == "segment_done" and tr.frame.kind == "rotate"
    # re-anchored at the measured pose
    assert tr.frame.origin == (0.0695, 0.0012) and tr.frame.heading0 == 0.05
    assert tr.frame.length == pytest.approx(math.atan2(0.10, 0.05) - 0.05)


def test_rotation_ramp_and_timeout():
    tr = Trajectory(
        [(0.0, 0.1)], v=0.005, alpha=math.radians(5), timeout_factor=1.0, timeout_slack=1.0
    )
    tr.start(np.zeros(4), 0.0)
    f = tr.frame
    assert f.kind == "rotate" and f.sign == 1.0
    assert tr.ref_pose(2.0)[2] == pytest.approx(math.radians(10))
    np.testing.assert_allclose(tr.horizon_velocities(0.0, 2, 0.05)[0], [0, 0, math.radians(5), 0])
    assert tr.ref_pose(100.0)[2] == pytest.approx(math.pi / 2)
    ev = tr.update(np.zeros(4), f.duration + 1.5)  # never turned: times out
    assert ev.status == "segment_timeout" and tr.frame.kind == "translate"


def test_goal_reached_on_last_segment():
    tr = Trajectory([(0.1, 0.0)], v=0.005, alpha=0.1)
    tr.start(np.zeros(4), 0.0)
    ev = tr.update(np.array([0.0995, 0.0, 0.0, 0.0]), 25.0)
    assert ev.status == "goal_reached" and tr.done


def test_error_in_frame():
    e = error_in_frame(np.array([1.0, 1.0, 0.1, 0.01]), np.array([1.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(e, [1.0, 0.0, 0.1 - math.pi / 2, 0.01], atol=1e-12)


def test_line_hold_follows_the_planned_line_when_close_and_re_aims_when_far():
    wps = [(0.07, 0.0), (0.12, 0.10)]
    theta = math.atan2(0.10, 0.05)
    for hold, pos, expect_line in (
        (0.03, (0.08, -0.01), True),
        (0.03, (0.12, 0.0), False),
        (0.0, (0.08, -0.01), False),
    ):
        tr = Trajectory(wps, v=0.005, alpha=math.radians(5), line_hold=hold)
        tr.start(np.zeros(4), 0.0)
        tr.update(np.array([0.0695, 0.0, 0.0, 0.0]), 14.0)  # → the rotation
        ev = tr.update(np.array([pos[0], pos[1], theta, 0.0]), 30.0)  # rotated, but displaced
        f = tr.frame
        assert ev.status == "segment_done" and f.kind == "translate"
        c, s = math.cos(theta), math.sin(theta)
        lateral = -s * (pos[0] - 0.12) + c * (pos[1] - 0.10)
        if expect_line:  # on P1→P2 at the slider's projection, along Θ: it ends heading Θ
            assert f.heading0 == pytest.approx(theta)
            assert -s * (f.origin[0] - 0.12) + c * (f.origin[1] - 0.10) == pytest.approx(
                0.0, abs=1e-12
            )
            assert tr.error(np.array([pos[0], pos[1], theta, 0.0]), 30.0)[1] == pytest.approx(
                lateral
            )
        else:  # the seed's re-anchoring: from where the slider is, straight at P2
            assert f.origin == pos and f.heading0 == pytest.approx(
                math.atan2(0.10 - pos[1], 0.12 - pos[0])
            )
        end = np.array(f.origin) + f.length * np.array([math.cos(f.heading0), math.sin(f.heading0)])
        np.testing.assert_allclose(end, [0.12, 0.10], atol=1e-12)


def test_min_turn_decides_whether_a_turn_is_a_pure_rotation():
    for min_turn, rows in ((math.radians(10), 2), (math.radians(50), 1)):
        tr = Trajectory([(0.04, 0.03)], v=0.005, alpha=0.1, min_turn=min_turn)  # a 36.9° turn
        tr.start(np.zeros(4), 0.0)
        assert len(tr.X) == rows
        assert tr.frame.kind == ("rotate" if rows == 2 else "translate")


def test_translation_ends_on_its_lateral_and_heading_error_too():
    """Along-track progress alone is not the goal: beside the line, the line is extended by
    end_overshoot, and still beside it at the extension's end the push is goal_missed."""
    kw = dict(
        v=0.005,
        alpha=0.1,
        end_lateral_tol=0.003,
        end_heading_tol=math.radians(2.0),
        end_overshoot=0.003,
    )
    tr = Trajectory([(0.1, 0.0)], **kw)
    tr.start(np.zeros(4), 0.0)
    ev = tr.update(np.array([0.0995, 0.006, 0.0, 0.0]), 25.0)  # 6 mm beside the line
    assert ev.status == "tracking" and not tr.done and "extended" in ev.reason
    ev = tr.update(np.array([0.1015, 0.005, 0.0, 0.0]), 25.5)  # still correcting
    assert ev.status == "tracking"
    ev = tr.update(np.array([0.1025, 0.005, 0.0, 0.0]), 26.0)  # at the extension's end
    assert ev.status == "goal_missed" and tr.done and "+5.0 mm" in ev.reason
    turned = Trajectory([(0.1, 0.0)], **kw)
    turned.start(np.zeros(4), 0.0)
    ev = turned.update(np.array([0.0995, 0.0, math.radians(4.0), 0.0]), 25.0)
    assert ev.status == "tracking" and not turned.done  # heading beyond 2°: not done
    back = turned.update(np.array([0.101, 0.001, math.radians(1.0), 0.0]), 25.5)
    assert back.status == "goal_reached"  # corrected on the extension


# the seed's turn at P1 = (0.07, 0): 0° → Θ = atan2(0.10, 0.05), tan Θ = 2, so tan(Θ/2) is
# (√5 − 1)/2 = 0.618034 and a 60 mm fillet's tangent points lie 37.082 mm either side of P1
SEED = [(0.07, 0.0), (0.12, 0.10)]
THETA = math.atan2(0.10, 0.05)


def test_fillet_of_the_seed_turn_against_hand_numbers():
    start, end, phi = fillet((0.07, 0.0), 0.0, THETA, 0.06)
    assert phi == pytest.approx(1.107149, abs=1e-6)
    np.testing.assert_allclose(start, (0.032918, 0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(end, (0.086584, 0.033167, THETA), atol=1e-6)
    # clockwise: the mirror image
    start, end, phi = fillet((0.07, 0.0), 0.0, -THETA, 0.06)
    assert phi == pytest.approx(-1.107149, abs=1e-6)
    np.testing.assert_allclose(end, (0.086584, -0.033167, -THETA), atol=1e-6)


def test_turn_radius_replaces_the_rotation_by_an_arc_tangent_to_both_lines():
    tr = Trajectory(SEED, v=0.005, alpha=math.radians(5), turn_radius=0.06)
    tr.start(np.zeros(4), 0.0)
    np.testing.assert_allclose(tr.X, [[0.07, 0, 0], [0.07, 0, THETA], [0.12, 0.10, THETA]])
    kinds = [s.kind for s in tr.segments]
    assert kinds == ["translate", "arc", "translate"]
    assert tr.segments[0].target == pytest.approx((0.032918, 0.0, 0.0), abs=1e-6)
    assert tr.segments[2].target == pytest.approx((0.12, 0.10, THETA))
    ev = tr.update(np.array([0.0322, 0.0, 0.0, 0.0]), 7.0)
    f = tr.frame
    assert ev.status == "segment_done" and f.kind == "arc" and f.sign == 1.0
    assert f.origin == pytest.approx((0.032918, 0.0), abs=1e-6)  # where it was planned
    assert f.length == pytest.approx(0.06 * 1.107149, abs=1e-6)  # R φ = 66.43 mm
    # the centre is (0.032918, 0.06); half-way round, ψ = φ/2 = 0.553574:
    # x = 0.032918 + 0.06 sin ψ = 0.064462, y = 0.06 − 0.06 cos ψ = 0.008961
    half = 7.0 + f.length / 2 / 0.005
    np.testing.assert_allclose(tr.ref_pose(half), (0.064462, 0.008961, 0.553574), atol=1e-6)
    np.testing.assert_allclose(tr.ref_pose(1e3), (0.086584, 0.033167, THETA), atol=1e-6)
    np.testing.assert_allclose(tr.horizon_velocities(7.0, 1, 0.05)[0], [0.005, 0, 0.005 / 0.06, 0])
    # a turn with no line before it (the slider's own heading) stays a rotation in place
    rot = Trajectory([(0.0, 0.1)], v=0.005, alpha=0.1, turn_radius=0.06)
    rot.start(np.zeros(4), 0.0)
    assert [s.kind for s in rot.segments] == ["rotate", "translate"]


def test_fillet_shrinks_to_fit_short_lines():
    tr = Trajectory([(0.02, 0.0), (0.02, 0.05)], v=0.005, alpha=0.1, turn_radius=0.06)
    tr.start(np.zeros(4), 0.0)
    arc = tr.segments[1]
    # a 90° turn (tan 45° = 1): the 20 mm first line keeps a fifth, R = 0.8 × 20 mm
    assert arc.kind == "arc" and arc.radius == pytest.approx(0.016)
    assert tr.segments[0].target[0] == pytest.approx(0.004)


def test_arc_follows_the_slider_along_the_path_and_ends_at_the_next_line():
    tr = Trajectory(SEED, v=0.005, alpha=math.radians(5), turn_radius=0.06, timeout_slack=1.0)
    tr.start(np.zeros(4), 0.0)
    tr.update(np.array([0.0322, 0.0, 0.0, 0.0]), 7.0)
    # 1 s into the arc the slider is already half-way round (ahead of the clock): the
    # reference is re-timed to its projection, so it sees no along-track error
    on_arc = np.array([0.064462, 0.008961, 0.553574, -0.01])
    assert tr.update(on_arc, 8.0).status == "tracking"
    np.testing.assert_allclose(tr.error(on_arc, 8.0)[:3], [0.0, 0.0, 0.0], atol=1e-5)
    # 5 mm outside the arc (away from its centre) is a lateral error of −5 mm
    out = on_arc + 0.005 * np.array([math.sin(0.553574), -math.cos(0.553574), 0, 0])
    tr.update(out, 8.05)
    np.testing.assert_allclose(tr.error(out, 8.05)[:2], [0.0, -0.005], atol=1e-6)
    # past the arc's end: the last line, along Θ from the tangent point
    ev = tr.update(np.array([0.0868, 0.0336, THETA, -0.01]), 9.0)
    assert ev.status == "segment_done" and tr.frame.kind == "translate"
    assert tr.frame.heading0 == pytest.approx(THETA)
    # the time-out counts from the arc's start, not from its re-timed clock
    stuck = Trajectory(SEED, v=0.005, alpha=0.1, turn_radius=0.06, timeout_slack=1.0)
    stuck.start(np.zeros(4), 0.0)
    stuck.update(np.array([0.0322, 0.0, 0.0, 0.0]), 7.0)
    nominal = stuck.frame.duration
    times = np.arange(7.0, 7.0 + 2 * nominal + 2.0, 0.5)
    events = [stuck.update(np.array([0.0329, 0.0, 0.0, 0.0]), float(t)).status for t in times]
    first = events.index("segment_timeout")
    assert times[first] - 7.0 > 2 * nominal + 1.0 >= times[first - 1] - 7.0


def test_last_line_ends_on_the_goal_heading_not_on_its_re_aimed_direction():
    """Re-aimed at P2 from a slider the rotation left 40 mm beside the planned line, the last
    line arrives along its own direction: at P2 that is 33° off Θ, which is a miss."""
    tr = Trajectory(
        SEED,
        v=0.005,
        alpha=math.radians(5),
        line_hold=0.03,
        end_lateral_tol=0.003,
        end_heading_tol=math.radians(2.0),
        end_overshoot=0.003,
    )
    tr.start(np.zeros(4), 0.0)
    tr.update(np.array([0.0695, 0.0, 0.0, 0.0]), 14.0)  # → the rotation in place
    displaced = (0.128, 0.029)  # 38 mm beside the planned line: beyond line_hold
    tr.update(np.array([*displaced, THETA, 0.0]), 24.0)
    f = tr.frame
    assert f.kind == "translate" and abs(f.heading0 - THETA) > math.radians(30)
    arrive = np.array([0.12 - 0.0004 * math.cos(f.heading0), 0.10, f.heading0, 0.0])
    ev = tr.update(arrive, 40.0)  # at P2, on its line, along it: not yet Θ
    assert ev.status == "tracking" and not tr.done
    ev = tr.update(
        arrive + [0.0035 * math.cos(f.heading0), 0.0035 * math.sin(f.heading0), 0, 0], 41.0
    )
    assert ev.status == "goal_missed" and tr.done and "heading" in ev.reason


def test_two_fillets_share_a_short_line():
    # corners 40 mm apart: the first 90° turn takes half the 40 mm middle line (R tan 45° =
    # 20 mm), the second a fifth less of the 20 mm left (16 mm): the 60 mm radius shrinks
    tr = Trajectory([(0.1, 0.0), (0.1, 0.04), (0.0, 0.04)], v=0.005, alpha=0.1, turn_radius=0.06)
    tr.start(np.zeros(4), 0.0)
    assert [s.kind for s in tr.segments] == ["translate", "arc", "translate", "arc", "translate"]
    assert [tr.segments[i].radius for i in (1, 3)] == pytest.approx([0.02, 0.016])
    np.testing.assert_allclose(tr.segments[1].target[:2], (0.1, 0.02), atol=1e-12)
    np.testing.assert_allclose(tr.segments[2].target[:2], (0.1, 0.024), atol=1e-12)
    np.testing.assert_allclose(tr.segments[3].start[:2], (0.1, 0.024), atol=1e-12)
    np.testing.assert_allclose(tr.segments[3].target[:2], (0.084, 0.04), atol=1e-12)


def test_the_lead_on_a_line_s_clock_is_capped_but_not_a_rotation_s_offset():
    line = Trajectory([(0.3, 0.0)], v=0.005, alpha=0.1)
    line.start(np.zeros(4), 0.0)
    ahead = np.array([0.02, 0.003, 0.0, 0.0])  # 20 mm ahead of the clock at t = 0
    np.testing.assert_allclose(line.error(ahead, 0.0), [0.02, 0.003, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(line.error(ahead, 0.0, 0.006), [0.006, 0.003, 0.0, 0.0])
    behind = np.array([0.0, 0.0, 0.0, 0.0])  # a lag is left whole
    assert line.error(behind, 4.0, 0.006)[0] == pytest.approx(-0.02)
    turn = Trajectory([(0.0, 0.1)], v=0.005, alpha=0.1)  # a rotation in place first
    turn.start(np.zeros(4), 0.0)
    assert turn.frame.kind == "rotate"
    assert turn.error(ahead, 0.0, 0.006)[0] == pytest.approx(0.02)

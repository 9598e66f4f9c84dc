"""Trajectory generation by frame switching: X of (12), references (13)–(14), switching."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_worker.push.trajectory import Trajectory, error_in_frame, pose_matrix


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

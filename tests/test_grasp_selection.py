"""Grasp selection geometry: signed distances, the candidate sphere, feasibility and the choice."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import (
    Obstacle,
    X_from_pose3d,
    candidate_frame,
    obstacles_from_scene,
    pose3d_from_X,
    select_grasp,
    signed_distance,
)
from server.protocol import ObjectEstimateMsg, Pose3D, SceneEstimateMsg

BRICK = [0.082, 0.062, 0.044]


def obj(
    oid: str, kind: str, x: float, y: float, z: float, size: list[float], yaw: float = 0.0
) -> ObjectEstimateMsg:
    q = Rotation.from_euler("z", yaw).as_quat(scalar_first=True)
    return ObjectEstimateMsg(
        id=oid, kind=kind, X_WO=Pose3D(p=[x, y, z], q_wxyz=list(q)), size_m=size, confidence=1.0
    )  # type: ignore[arg-type]


def scene(*bricks: tuple[float, float], apple_size: float = 0.09) -> SceneEstimateMsg:
    objs = [obj("apple", "apple", 0.0, 0.0, apple_size / 2, [apple_size] * 3)]
    objs += [obj(f"brick_{i}", "brick", x, y, 0.022, BRICK) for i, (x, y) in enumerate(bricks)]
    return SceneEstimateMsg(cell="c", stamp_s=0.0, objects=objs, success=True)


def test_signed_distance_pinned() -> None:
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("z", np.pi / 2).as_matrix()
    box = Obstacle("b", "box", X, np.array([0.2, 0.1, 0.05]))
    # after the 90° yaw the long axis (0.2) lies along world y
    pts = np.array([[0.3, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.0], [0.2, 0.3, 0.05]])
    d = signed_distance(box, pts)
    np.testing.assert_allclose(d, [0.2, 0.1, -0.05, np.hypot(0.1, 0.1)], atol=1e-12)
    sph = Obstacle("s", "sphere", np.eye(4), np.array([0.04, 0, 0]))
    np.testing.assert_allclose(signed_distance(sph, np.array([[0.0, 0.1, 0.0]])), [0.06])
    np.testing.assert_allclose(
        signed_distance(Obstacle("t", "table"), np.array([[1.0, 2.0, -0.01]])), [-0.01]
    )


@settings(max_examples=30, deadline=None)
@given(st.floats(0, 2 * np.pi), st.floats(0.2, np.pi / 2), st.floats(0.05, 0.3))
def test_candidate_frame_points_at_centre(az: float, el: float, r: float) -> None:
    c = np.array([0.1, -0.2, 0.05])
    X = candidate_frame(c, az, el, r)
    R = X[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(X[:3, 3] + r * R[:, 2], c, atol=1e-12)  # z_G through the centre
    assert abs(R[2, 1]) < 1e-12  # closing axis horizontal
    back = X_from_pose3d(pose3d_from_X(X))
    np.testing.assert_allclose(back, X, atol=1e-9)


def test_free_apple_is_graspable_and_from_above_when_tall_enough() -> None:
    # the pushing extension protrudes 36 mm below the right fingertip: a vertical grasp needs the
    # fruit centre high enough for it to clear the table (the seed's "gripper design" limit)
    tall = SceneEstimateMsg(
        cell="c",
        stamp_s=0.0,
        success=True,
        objects=[obj("apple", "apple", 0.0, 0.0, 0.065, [0.1, 0.1, 0.13])],
    )
    big = select_grasp(obstacles_from_scene(tall), "apple")
    assert (
        big.success and big.best is not None and big.best.elevation_rad == pytest.approx(np.pi / 2)
    )
    small = select_grasp(obstacles_from_scene(scene(apple_size=0.09)), "apple")
    assert small.success and small.best is not None and small.best.elevation_rad < np.pi / 2
    vertical = [c for c in small.candidates if c.elevation_rad == pytest.approx(np.pi / 2)]
    assert vertical and all(c.blocked_by == ("table",) for c in vertical)


def test_one_brick_blocks_only_the_candidates_that_close_onto_it() -> None:
    free = select_grasp(obstacles_from_scene(scene()), "apple")
    sel = select_grasp(obstacles_from_scene(scene((0.09, 0.0))), "apple")
    assert sel.success
    newly = [
        c
        for c, f in zip(sel.candidates, free.candidates, strict=True)
        if f.feasible and not c.feasible
    ]
    assert newly and all("brick_0" in c.blocked_by for c in newly)
    best = sel.best
    assert best is not None and best.feasible and best.clearance_m >= 0.004
    # the chosen closing axis does not point at the brick (which sits along +x)
    y_G = best.X_WG[:3, 1]
    assert abs(y_G[0]) < 0.9


def test_surrounded_apple_has_no_grasp_and_names_the_blockers() -> None:
    sel = select_grasp(obstacles_from_scene(scene((0.09, 0.0), (-0.09, 0.0), (0.0, 0.09))), "apple")
    assert not sel.success and sel.chosen is None
    assert "brick_0" in sel.reason and set(sel.blockers) >= {"brick_0", "brick_1", "brick_2"}
    msg = sel.to_msg()
    assert msg.chosen is None and len(msg.candidates) == len(sel.candidates)


def test_bad_targets_get_reasons() -> None:
    g = obstacles_from_scene(scene())
    assert "not in the scene" in select_grasp(g, "pear").reason
    wide = select_grasp(obstacles_from_scene(scene(apple_size=0.13)), "apple")
    assert not wide.success and "gripper opens" in wide.reason
    far = SceneEstimateMsg(
        cell="c",
        stamp_s=0,
        objects=[obj("apple", "apple", 2.0, 0.0, 0.045, [0.09] * 3)],
        success=True,
    )
    assert (
        "outside the reachable workspace" in select_grasp(obstacles_from_scene(far), "apple").reason
    )


def test_gripper_model_opening_and_points() -> None:
    g = GripperModel()
    assert g.max_opening_m == pytest.approx(g.min_opening_m + 0.068)
    assert g.opening_for(0.09) == pytest.approx(0.09 + 2 * g.open_margin_m)
    pts = g.points_G(0.1)
    # the fingers' inner faces are exactly half the opening from the closing axis
    inner = pts[(np.abs(pts[:, 1]) < 0.06) & (pts[:, 2] > -0.05) & (pts[:, 2] < 0.0)]
    assert np.min(np.abs(inner[:, 1])) == pytest.approx(0.05)
    tip = g.pusher_tip_G(0.1)
    assert tip[2] == pytest.approx(pts[:, 2].max())

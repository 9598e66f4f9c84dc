"""Slider tracking: depth footprint with θ unwrapping, ArUco marker, failures keep the pose."""

from __future__ import annotations

import cv2
import numpy as np

from perception_worker.footprint import fit_footprint, wrap_half_turn
from perception_worker.tracking import MarkerSpec, SliderTracker, TrackerParams
from sim.camera import RgbdCamera
from sim.scene import Marker, Scene, make_apple, make_brick, planar_pose

H = 0.056


def _track(tracker, cam, scene_of, poses, rng):
    errs = []
    for x, y, th in poses:
        f = cam.render(scene_of(x, y, th), rng)
        r = tracker.update(f.depth_m, f.rgb, f.K, f.X_WC)
        assert r.success, r.reason
        errs.append((np.hypot(r.x - x, r.y - y), abs(r.theta - th), r.source))
    return errs


def test_footprint_fit_of_a_sampled_rectangle():
    rng = np.random.default_rng(0)
    loc = rng.uniform(-0.5, 0.5, (4000, 2)) * [0.082, 0.062]
    yaw = 0.4
    c, s = np.cos(yaw), np.sin(yaw)
    xy = loc @ np.array([[c, s], [-s, c]]) + [0.1, -0.05]
    fp = fit_footprint(xy, np.full(4000, H))
    assert fp is not None
    assert np.allclose(fp.center_xy, [0.1, -0.05], atol=1e-3)
    assert abs(wrap_half_turn(fp.yaw - yaw)) < np.radians(0.5) or abs(
        wrap_half_turn(fp.yaw - yaw - np.pi / 2)
    ) < np.radians(0.5)
    assert np.allclose(sorted(fp.dims), [0.062, 0.082], atol=2e-3)
    assert fit_footprint(xy[:5], np.full(5, H)) is None


def test_depth_tracking_through_a_push_unwraps_theta():
    rng = np.random.default_rng(1)
    cam = RgbdCamera.scaled(0.5)
    apple = make_apple("apple_0", (0.0, 0.0), 1.0)
    other = make_brick("brick_1", (0.02, -0.1), 0.0)

    def scene_of(x, y, th):
        return Scene((apple, make_brick("brick_0", (x, y), th), other))

    # θ goes from 80° to 110°: through the ±90° wrap of the footprint's yaw.
    n = 10
    poses = [(0.09 + 0.002 * k, 0.04 + 0.001 * k, np.radians(80 + 3 * k)) for k in range(n)]
    tr = SliderTracker(np.array([0.062, 0.082, H]), np.array(poses[0]) + [0.004, -0.003, 0.03])
    errs = _track(tr, cam, scene_of, poses, rng)
    pos = np.array([e[0] for e in errs])
    ang = np.degrees([e[1] for e in errs])
    assert np.median(pos) < 2e-3 and np.median(ang) < 1.0
    assert all(e[2] == "depth" for e in errs)
    assert tr.pose[2] > np.radians(100)  # unwrapped, not folded back to −80°


def test_marker_tracking_and_fallback_to_depth():
    rng = np.random.default_rng(2)
    cam = RgbdCamera()
    mk = Marker(cv2.aruco.DICT_4X4_50, 5, 0.04)

    def scene_of(x, y, th):
        return Scene((make_brick("brick_0", (x, y), th, marker=mk),))

    poses = [(0.05 - 0.003 * k, -0.02, 2.9 + 0.05 * k) for k in range(6)]  # crosses θ = π
    tr = SliderTracker(
        np.array([0.062, 0.082, H]), np.array(poses[0]), marker=MarkerSpec(mk.dictionary, 5, 0.04)
    )
    errs = _track(tr, cam, scene_of, poses, rng)
    assert all(e[2] == "marker" for e in errs)
    assert max(e[0] for e in errs) < 2e-3 and np.degrees(max(e[1] for e in errs)) < 1.5
    assert tr.pose[2] > np.pi  # unwrapped across ±π
    # A tracker expecting another marker id falls back to the depth footprint.
    tr2 = SliderTracker(
        np.array([0.062, 0.082, H]), np.array(poses[-1]), marker=MarkerSpec(mk.dictionary, 9, 0.04)
    )
    f = cam.render(scene_of(*poses[-1]), rng)
    r = tr2.update(f.depth_m, f.rgb, f.K, f.X_WC)
    assert r.success and r.source == "depth"
    assert abs(r.theta - poses[-1][2]) < np.radians(1.5)


def test_lost_slider_fails_and_keeps_the_pose():
    rng = np.random.default_rng(3)
    cam = RgbdCamera.scaled(0.5)
    start = np.array([0.05, 0.02, 0.3])
    tr = SliderTracker(np.array([0.062, 0.082, H]), start)
    f = cam.render(Scene(()), rng)  # the brick is gone
    r = tr.update(f.depth_m, f.rgb, f.K, f.X_WC)
    assert not r.success and "top face" in r.reason
    assert np.array_equal(tr.pose, start) and np.allclose(r.pose, start)
    r2 = tr.update(np.zeros_like(f.depth_m), None, f.K, f.X_WC)
    assert not r2.success and "depth" in r2.reason
    far = SliderTracker(np.array([0.062, 0.082, H]), np.array([5.0, 5.0, 0.0]))
    assert not far.update(f.depth_m, None, f.K, f.X_WC).success
    assert not tr.update(None, None, f.K, f.X_WC).success
    for K_bad, X_bad in ((np.zeros((3, 3)), f.X_WC), (f.K, np.zeros((4, 4))), (np.eye(2), f.X_WC)):
        bad = tr.update(f.depth_m, None, K_bad, X_bad)
        assert not bad.success and bad.reason
    # A different box (same height, wrong footprint) where the slider should be is refused.
    big = Scene((make_brick("brick_0", (0.05, 0.02), 0.3, size=np.array([0.12, 0.14, H])),))
    f2 = cam.render(big, rng)
    r3 = tr.update(f2.depth_m, None, f2.K, f2.X_WC)
    assert not r3.success and "does not match" in r3.reason


def test_planar_pose_helper_roundtrip():
    X = planar_pose(0.1, 0.2, 0.5, 0.03)
    assert np.isclose(np.arctan2(X[1, 0], X[0, 0]), 0.5) and np.allclose(X[:3, 3], [0.1, 0.2, 0.03])


def test_partly_hidden_top_face_keeps_the_centre():
    # An occluder standing between the camera and the brick (like the gripper beside the pushed
    # face) hides a strip of the top face; the known size recovers the centre from the visible
    # edges, where the plain footprint centre would be off by millimetres.
    size = np.array([0.062, 0.082, H])
    cam = RgbdCamera()
    errs = {0.003: [], 10.0: []}
    rng = np.random.default_rng(4)
    x, y = 0.03, 0.0
    trackers = {
        tol: SliderTracker(size, np.array([x, y, 0.0]), params=TrackerParams(occlusion_tol_m=tol))
        for tol in errs
    }
    for _ in range(4):
        x += 0.002  # pushed away from the occluder, which follows
        wall = make_brick("gripper", (x - 0.043, y), 0.0, size=np.array([0.012, 0.10, 0.10]))
        f = cam.render(Scene((make_brick("brick_0", (x, y), 0.0), wall)), rng)
        for tol, tr in trackers.items():
            r = tr.update(f.depth_m, None, f.K, f.X_WC)
            assert r.success, r.reason
            errs[tol].append(np.hypot(r.x - x, r.y - y))
    assert max(errs[0.003]) < 1.5e-3
    assert min(errs[10.0]) > 3e-3  # without the correction (tolerance 10 m) the centre is biased


def test_colour_separates_a_brick_from_the_apple_touching_it_in_the_image():
    # A large apple right behind the brick's far edge crosses the top-face height with no depth
    # step: depth alone merges the two; the top face's colour keeps the apple's flank out.
    from sim.scene import random_pick_scene

    rng = np.random.default_rng(0)
    s = random_pick_scene(rng, apple_scale=1.15)
    f = RgbdCamera().render(s, rng)
    b = s["brick_0"]
    truth = b.X_WO[:2, 3]
    err = {}
    for name, rgb in (("depth only", None), ("rgb-d", f.rgb)):
        tr = SliderTracker(b.size, np.array([truth[0], truth[1], 0.0]))
        r = tr.update(f.depth_m, rgb, f.K, f.X_WC)
        assert r.success
        err[name] = np.hypot(r.x - truth[0], r.y - truth[1])
    assert err["rgb-d"] < 1.5e-3 < 3e-3 < err["depth only"]

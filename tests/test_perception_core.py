"""Cuboid order, PnP as DOPE does it, DOPE map decoding, the simulated DOPE, and the metrics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception_worker.cuboid import cuboid_points, project_cuboid
from perception_worker.keypoints import (
    SimulatedDopeDetector,
    TruthObject,
    decode_dope_maps,
    synthesize_dope_maps,
)
from perception_worker.metrics import (
    accuracy_at,
    add,
    add_s,
    auc_add,
    rotation_error_deg,
    translation_error,
)
from perception_worker.models import APPLE_CAD_SIZE
from perception_worker.pnp import flip_behind_camera, solve_cuboid_pnp

K = np.array([[610.6, 0.0, 317.7], [0.0, 610.6, 238.1], [0.0, 0.0, 1.0]])


def _rot(axis, deg):
    R, _ = cv2.Rodrigues(
        np.asarray(axis, float).reshape(3, 1) / np.linalg.norm(axis) * np.radians(deg)
    )
    return R


def test_cuboid_order_is_dopes():
    p = cuboid_points([2.0, 4.0, 6.0])
    # FrontTopRight = (+w/2, −h/2, +d/2) in DOPE's OpenCV object axes; centroid last.
    assert p[0].tolist() == [1.0, -2.0, 3.0]
    assert p[2].tolist() == [-1.0, 2.0, 3.0]
    assert p[6].tolist() == [-1.0, 2.0, -3.0]
    assert p[8].tolist() == [0.0, 0.0, 0.0]
    assert np.allclose(p[:8].mean(axis=0), 0)


def test_dope_sample_convention_reprojects_exactly():
    # DOPE's sample intrinsics (fx = fy = 768.16, c = 256) and the cracker cuboid in metres.
    Kd = np.array([[768.16, 0, 256.0], [0, 768.16, 256.0], [0, 0, 1]])
    size = np.array([16.40, 21.34, 7.18]) / 100
    R, t = _rot([0.3, 1.0, 0.2], 35), np.array([0.05, -0.03, 0.6])
    kp = project_cuboid(R, t, size, Kd)
    r = solve_cuboid_pnp(kp, size, Kd)
    assert r.success and r.method == "ITERATIVE"
    assert r.reprojection_px < 1e-3
    assert translation_error(r.t_CO, t) < 1e-5 and rotation_error_deg(r.R_CO, R) < 1e-3


def test_pnp_minimal_solver_with_five_points_and_failures():
    size = np.array([0.062, 0.082, 0.056])
    R, t = _rot([1, 0.2, 0], 140), np.array([0.02, 0.01, 0.45])
    kp = project_cuboid(R, t, size, K)
    few = kp.copy()
    few[[1, 4, 7, 8]] = np.nan  # 5 valid -> P3P on the first four
    r = solve_cuboid_pnp(few, size, K)
    assert r.method == "P3P" and r.n_points == 5
    assert r.success and translation_error(r.t_CO, t) < 2e-3
    three = kp.copy()
    three[3:] = np.nan
    bad = solve_cuboid_pnp(three, size, K)
    assert not bad.success and "at least 4" in bad.reason
    same = np.tile([[300.0, 200.0]], (9, 1))
    assert not solve_cuboid_pnp(same, size, K).success
    assert not solve_cuboid_pnp(kp, np.array([0.0, 1.0, 1.0]), K).success
    scrambled = kp[np.random.default_rng(0).permutation(9)]
    r2 = solve_cuboid_pnp(scrambled, size, K)
    assert not r2.success  # keypoints that fit no cuboid: rejected, not a silently wrong pose


def test_scale_ambiguity_of_rgb_only_pnp():
    # A larger apple seen by a detector that knows only the CAD size is put too close.
    X = np.eye(4)
    X[:3, :3] = _rot([1, 0, 0], 160)
    X[:3, 3] = [0.03, 0.02, 0.50]
    for scale in (0.8, 1.25):
        det = SimulatedDopeDetector(
            [TruthObject("apple_0", "apple", X, APPLE_CAD_SIZE * scale, 5000)], pixel_sigma=0.0
        )
        (d,) = det.detect(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640)), K)
        assert np.allclose(d.cuboid_size, APPLE_CAD_SIZE)
        r = solve_cuboid_pnp(d.keypoints_px, d.cuboid_size, K)
        # Same image: the pose lies on the same ray at distance / scale.
        assert np.allclose(r.t_CO, X[:3, 3] / scale, atol=1e-4)


def test_simulated_dope_skips_hidden_objects_and_marks_outside_keypoints():
    X = np.eye(4)
    X[:3, 3] = [0.0, 0.0, 0.5]
    hidden = TruthObject("a", "apple", X, APPLE_CAD_SIZE, 20)
    X2 = X.copy()
    X2[:3, 3] = [0.28, 0.0, 0.5]  # partly beyond the right image border
    edge = TruthObject("b", "brick", X2, np.array([0.062, 0.082, 0.056]), 3000)
    dets = SimulatedDopeDetector([hidden, edge], pixel_sigma=0.0).detect(
        None, np.zeros((480, 640)), K
    )
    assert [d.truth_id for d in dets] == ["b"]
    assert (
        np.isnan(dets[0].keypoints_px).any()
        and np.isfinite(dets[0].keypoints_px).all(axis=1).sum() >= 4
    )


def test_dope_map_decoder_recovers_two_objects():
    size = np.array([0.062, 0.082, 0.056])
    truth = [
        project_cuboid(_rot([1, 0.3, 0.1], 150), np.array([-0.08, 0.02, 0.5]), size, K),
        project_cuboid(_rot([0.2, 1, 0.1], 200), np.array([0.09, -0.04, 0.55]), size, K),
    ]
    belief, aff = synthesize_dope_maps(truth, (480, 640))
    assert belief.shape == (9, 60, 80) and aff.shape == (16, 60, 80)
    objs = decode_dope_maps(belief, aff)
    assert len(objs) == 2
    for kp_true in truth:
        kp, sc = min(objs, key=lambda o: np.nanmax(np.abs(o[0][8] - kp_true[8])))
        assert np.all(np.isfinite(kp)) and np.all(sc > 0.1)
        assert np.max(np.linalg.norm(kp - kp_true, axis=1)) < 1.0  # image px
        r = solve_cuboid_pnp(kp, size, K)
        assert r.success


def test_dope_decoder_missing_keypoint_and_bad_shapes():
    size = np.array([0.062, 0.082, 0.056])
    kp = project_cuboid(_rot([1, 0, 0], 150), np.array([0.0, 0.0, 0.5]), size, K)
    kp[3] = np.nan
    belief, aff = synthesize_dope_maps([kp], (480, 640))
    ((got, sc),) = decode_dope_maps(belief, aff)
    assert np.isnan(got[3]).all() and sc[3] == 0
    assert np.isfinite(got[[0, 1, 2, 4, 5, 6, 7, 8]]).all()
    with pytest.raises(ValueError):
        decode_dope_maps(belief[:8], aff)


def test_metrics_pinned():
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 0.03
    R = np.eye(3)
    t = np.zeros(3)
    assert add(R, t + [0.01, 0, 0], R, t, pts) == pytest.approx(0.01)
    # For a symmetric object a rotation about its axis costs nothing under ADD-S.
    a = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    ring = np.c_[0.04 * np.cos(a), 0.04 * np.sin(a), np.zeros(72)]
    Rz = _rot([0, 0, 1], 15)  # 3 samples of 5°: the ring maps onto itself
    assert add_s(Rz, t, R, t, ring) < 1e-9 < add(Rz, t, R, t, ring)
    assert add_s(R, t + 0.002, R, t, pts) <= add(R, t + 0.002, R, t, pts)
    assert rotation_error_deg(_rot([1, 2, 3], 30), np.eye(3)) == pytest.approx(30.0)
    # DOPE's AUC: thresholds arange(0, 0.1, 0.1/300): a perfect run scores 299/300.
    assert auc_add(np.zeros(10)) == pytest.approx(299 / 300)
    assert auc_add(np.full(10, np.inf)) == 0.0
    # Errors uniform on [0, 0.1) give about half the area.
    assert auc_add(np.linspace(0, 0.1, 1001)[:-1]) == pytest.approx(0.5, abs=0.005)
    assert accuracy_at([0.01, 0.03, np.nan], 0.02) == pytest.approx(1 / 3)


def test_dope_flip_of_a_solution_behind_the_camera():
    R, t = _rot([0.2, 1, 0.3], 50), np.array([0.05, -0.02, -0.4])
    R2, t2 = flip_behind_camera(R, t)
    assert np.allclose(t2, -t) and t2[2] > 0
    assert np.allclose(R2 @ R2.T, np.eye(3)) and np.isclose(np.linalg.det(R2), 1)
    # 180° about the location axis: the axis is kept, the perpendicular directions reversed.
    u = t / np.linalg.norm(t)
    assert np.allclose((R2 @ R.T) @ u, u)
    w = np.cross(u, [1.0, 0, 0])
    assert np.allclose((R2 @ R.T) @ w, -w)
    R3, t3 = flip_behind_camera(R, -t)  # already in front: unchanged
    assert np.array_equal(R3, R) and np.array_equal(t3, -t)

"""Depth refinement (seed 001 §2.2): closed form vs the seed's search, robustness, bad input."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception_worker.cuboid import project_cuboid
from perception_worker.models import apple_model, brick_model
from perception_worker.pnp import solve_cuboid_pnp
from perception_worker.refine import RefineParams, _render, _roi, mesh_arrays, refine_pose
from sim.camera import RgbdCamera
from sim.scene import Scene, make_apple, make_brick

APPLE = apple_model()


def _frame(scale, xy=(0.02, -0.01), others=(), seed=0, cam=None):
    rng = np.random.default_rng(seed)
    apple = make_apple("apple_0", xy, scale, yaw=0.7)
    cam = RgbdCamera() if cam is None else cam
    f = cam.render(Scene((apple, *others)), rng)
    X = f.X_CO("apple_0")
    kp = project_cuboid(X[:3, :3], X[:3, 3], apple.size, f.K) + rng.normal(0, 1.0, (9, 2))
    pnp = solve_cuboid_pnp(kp, APPLE.size, f.K)
    assert pnp.success
    return f, X, pnp, apple


def test_virtual_depth_scales_exactly_with_mu():
    # Equations 1-2 are a uniform scaling about the optical centre: z(σ) = μ(σ) z(0).
    K = RgbdCamera().K
    R = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    t = np.array([0.03, 0.02, 0.45])
    V, F = mesh_arrays(APPLE)
    roi = _roi(V, R, t, K, (480, 640), 2, 1 << 30)
    from perception_worker.refine import _CACHE

    sc = _CACHE.get(V, F)
    z0 = _render(sc, roi, R, t, 1.0)
    for sigma in (-0.12, 0.09):
        mu = 1 - sigma / np.linalg.norm(t)
        z = _render(sc, roi, R, t - sigma * t / np.linalg.norm(t), mu)
        hit = np.isfinite(z0)
        assert np.array_equal(hit, np.isfinite(z))  # same silhouette
        assert np.max(np.abs(z[hit] - mu * z0[hit])) < 2e-6


@pytest.mark.parametrize("scale", [0.8, 1.0, 1.25])
def test_refinement_recovers_position_and_size(scale):
    f, X, pnp, apple = _frame(scale)
    pnp_err = np.linalg.norm(pnp.t_CO - X[:3, 3])
    r = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, APPLE)
    assert r.success, r.reason
    assert np.linalg.norm(r.t_CO - X[:3, 3]) < 3e-3
    assert np.allclose(r.size / apple.size, 1, atol=0.02)
    assert r.mu == pytest.approx(scale, rel=0.02) and r.renders == 1
    assert np.array_equal(r.R_CO, pnp.R_CO)  # orientation untouched
    assert np.allclose(r.t_CO, r.mu * pnp.t_CO)  # along the viewing ray, eq. 1
    assert r.sigma == pytest.approx(np.linalg.norm(pnp.t_CO) * (1 - r.mu))
    assert r.residual_m < 3e-3
    if scale != 1.0:
        assert pnp_err > 0.05  # RGB-only PnP is far off for a scaled apple


def test_closed_form_and_search_agree():
    f, X, pnp, _ = _frame(1.15, seed=3)
    a = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, APPLE, RefineParams(method="closed_form"))
    b = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, APPLE, RefineParams(method="search"))
    assert a.success and b.success
    assert b.renders > 3 and a.renders == 1
    assert np.linalg.norm(a.t_CO - b.t_CO) < 5e-4
    assert abs(a.mu - b.mu) < 2e-3


def test_robust_to_an_occluder_in_front():
    # A brick standing between camera and apple hides part of it: the trimmed fit ignores it.
    cam = RgbdCamera()
    occ = make_brick("brick_0", (-0.07, -0.01), 0.0, size=np.array([0.03, 0.15, 0.15]))
    f, X, pnp, apple = _frame(0.9, xy=(0.0, 0.0), others=(occ,), cam=cam)
    hidden = ((f.instance == 1) & (f.depth_true_m > 0)).sum()
    assert hidden > 500
    r = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, APPLE)
    assert r.success and np.linalg.norm(r.t_CO - X[:3, 3]) < 4e-3
    assert r.n_inliers < r.n_pixels


def test_accepts_open3d_meshes_and_nan_depth():
    f, X, pnp, _ = _frame(1.1, seed=4)
    V, F = mesh_arrays(APPLE)
    legacy = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(V.copy()), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    depth = f.depth_m.astype(float, copy=True)
    depth[depth == 0] = np.nan
    r1 = refine_pose(depth, f.K, pnp.R_CO, pnp.t_CO, legacy)
    r2 = refine_pose(
        f.depth_m, f.K, pnp.R_CO, pnp.t_CO, o3d.t.geometry.TriangleMesh.from_legacy(legacy)
    )
    r3 = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, (V, F))
    assert r1.success and r2.success and r3.success
    assert np.allclose(r1.t_CO, r3.t_CO, atol=1e-9) and np.allclose(r2.t_CO, r3.t_CO, atol=1e-9)


def test_bad_frames_fail_with_a_reason():
    f, X, pnp, _ = _frame(1.0)
    R, t = pnp.R_CO, pnp.t_CO
    cases = {
        "no depth": (np.zeros_like(f.depth_m), f.K, R, t),
        "out of view": (f.depth_m, f.K, R, t + [2.0, 0, 0]),
        "behind": (f.depth_m, f.K, R, -t),
        "nan pose": (f.depth_m, f.K, R, np.full(3, np.nan)),
        "not a rotation": (f.depth_m, f.K, 2 * R, t),
        "bad K": (f.depth_m, np.eye(2), R, t),
        "singular K": (f.depth_m, np.zeros((3, 3)), R, t),
        "1-D depth": (f.depth_m.ravel(), f.K, R, t),
        # wrong object: the model placed on bare table far from the apple
        "wrong place": (f.depth_m, f.K, R, t + [0.15, 0.1, 0.0]),
    }
    for name, (d, K, R_, t_) in cases.items():
        r = refine_pose(d, K, R_, t_, APPLE)
        assert not r.success, name
        assert r.reason and r.reason != "ok", name
        if np.all(np.isfinite(t_)):
            assert np.allclose(r.t_CO, np.asarray(t_, float)), (
                name
            )  # the input pose is returned unchanged
    empty = refine_pose(f.depth_m, f.K, R, t, (np.zeros((0, 3)), np.zeros((0, 3), int)))
    assert not empty.success


def test_brick_refinement():
    rng = np.random.default_rng(2)
    b = make_brick("brick_0", (0.05, 0.03), 0.4)
    f = RgbdCamera().render(Scene((b,)), rng)
    X = f.X_CO("brick_0")
    kp = project_cuboid(X[:3, :3], X[:3, 3], b.size, f.K) + rng.normal(0, 1.5, (9, 2))
    pnp = solve_cuboid_pnp(kp, b.size, f.K)
    r = refine_pose(f.depth_m, f.K, pnp.R_CO, pnp.t_CO, brick_model())
    assert r.success and np.linalg.norm(r.t_CO - X[:3, 3]) < 3e-3


@settings(max_examples=20, deadline=None)
@given(
    mu=st.floats(0.5, 1.6),
    axis=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.1, 1)),
    angle=st.floats(0, 3.1),
    xy=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.08, 0.08)),
)
def test_closed_form_is_exact_on_noise_free_scaled_depth(mu, axis, angle, xy):
    # Measured depth = the model scaled by μ about the optical centre: μ* must be μ.
    import cv2

    K = RgbdCamera.scaled(0.5).K
    R, _ = cv2.Rodrigues(np.asarray(axis, float).reshape(3, 1) / np.linalg.norm(axis) * angle)
    t = np.array([xy[0], xy[1], 0.5])
    V, F = mesh_arrays(APPLE)
    from perception_worker.refine import _CACHE

    roi = _roi(V, R, t, K, (240, 320), 2, 1 << 30)
    z = _render(_CACHE.get(V, F), roi, R, mu * t, mu)
    depth = np.zeros((240, 320))
    hit = np.isfinite(z)
    depth[roi.rows[hit], roi.cols[hit]] = z[hit]
    r = refine_pose(depth, K, R, t, APPLE)
    assert r.success and r.mu == pytest.approx(mu, abs=1e-5)
    assert np.allclose(r.t_CO, mu * t, atol=1e-5) and np.allclose(
        r.size, mu * APPLE.size, rtol=1e-5
    )
    assert r.residual_m < 1e-5

"""The simulated RGB-D camera: z-depth, pixel convention, masks, and the depth noise model."""

from __future__ import annotations

import numpy as np
import pytest

from perception_worker.cuboid import project_points
from sim.camera import DepthNoise, RgbdCamera, look_at
from sim.scene import Scene, make_apple, make_brick, random_pick_scene


def _down(height):
    return look_at([0.0, 0.0, height], [0.0, 0.0, 0.0])


def test_depth_is_z_not_range_and_noise_free_without_rng():
    cam = RgbdCamera.scaled(0.25, X_WC=look_at([0.0, 0.0, 0.6], [0.0, 0.0, 0.0]))
    f = cam.render(Scene(()))
    assert (
        f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8 and f.depth_m.dtype == np.float32
    )
    # Looking straight down at the table: z-depth is 0.6 at the centre *and* at the corners.
    assert np.allclose(f.depth_m, 0.6, atol=1e-5)
    assert np.all(f.instance == -1)


def test_pixel_convention_matches_opencv_projection():
    cam = RgbdCamera(X_WC=_down(0.5), noise=DepthNoise.none())
    brick = make_brick("brick_0", (0.03, -0.02), 0.3)
    f = cam.render(Scene((brick,)))
    # The brick's top face centre projects (OpenCV, pixel centres at integers) onto the mask's
    # centroid.
    top_W = brick.X_WO[:3, 3] + [0, 0, brick.size[2] / 2]
    X_CW = np.linalg.inv(f.X_WC)
    uv = project_points((X_CW[:3, :3] @ top_W + X_CW[:3, 3])[None], f.K)[0]
    top = f.mask("brick_0") & (np.abs(f.depth_m - (0.5 - brick.size[2])) < 1e-4)
    vv, uu = np.nonzero(top)
    assert np.hypot(uu.mean() - uv[0], vv.mean() - uv[1]) < 0.15
    assert f.depth_true_m[int(round(uv[1])), int(round(uv[0]))] == pytest.approx(
        0.5 - brick.size[2], abs=1e-5
    )


def test_masks_poses_and_truth():
    rng = np.random.default_rng(0)
    s = random_pick_scene(rng)
    f = RgbdCamera.scaled(0.5).render(s, rng)
    assert f.object_ids == s.ids
    for i, o in enumerate(s.objects):
        assert f.mask(o.id).sum() > 200
        assert np.allclose(f.X_WO[i], o.X_WO)
        assert np.allclose(f.X_WC @ f.X_CO(o.id), o.X_WO)
    truth = f.truth()
    assert [t.id for t in truth] == list(s.ids) and all(t.visible_px > 200 for t in truth)
    # The apple is red, the bricks are not.
    red = f.rgb[f.mask("apple_0")].mean(axis=0)
    assert red[0] > 2 * red[1]
    # Rendering twice with equal seeds is reproducible.
    g = RgbdCamera.scaled(0.5).render(s, np.random.default_rng(5))
    h = RgbdCamera.scaled(0.5).render(s, np.random.default_rng(5))
    assert np.array_equal(g.depth_m, h.depth_m) and np.array_equal(g.rgb, h.rgb)


def test_depth_noise_grows_with_z_squared():
    noise = DepthNoise(sigma_z2=0.004, hole_prob=0.0, flying_prob=0.0, quantum_m=0.0)
    sig = []
    for z in (0.4, 0.8):
        cam = RgbdCamera.scaled(0.25, X_WC=_down(z), noise=noise)
        f = cam.render(Scene(()), np.random.default_rng(1))
        d = f.depth_m[f.depth_m > 0]
        assert d.size > 0.5 * f.depth_m.size
        sig.append(float(np.std(d - z)))
    assert sig[0] == pytest.approx(0.004 * 0.4**2, rel=0.15)
    assert sig[1] / sig[0] == pytest.approx(4.0, rel=0.2)


def test_holes_flying_pixels_and_quantisation():
    cam = RgbdCamera(X_WC=_down(0.5), noise=DepthNoise(hole_prob=0.05, flying_prob=1.0))
    s = Scene((make_brick("brick_0", (0.0, 0.0)), make_apple("apple_0", (0.12, 0.05), 1.0)))
    f = cam.render(s, np.random.default_rng(3))
    valid = f.depth_m > 0
    assert 0.03 < 1 - valid.mean() < 0.2  # holes
    q = f.depth_m[valid] / 0.001
    assert np.allclose(q, np.round(q), atol=1e-3)  # 1 mm units
    # Flying pixels: values between the brick's top (0.444) and the table (0.5) at its edges.
    mid = valid & (f.depth_m > 0.452) & (f.depth_m < 0.492) & (f.instance != 1)
    assert mid.sum() > 50
    assert np.all(f.depth_true_m[mid] > 0)


def test_camera_pose_is_validated():
    cam = RgbdCamera.scaled(0.25)
    with pytest.raises(ValueError):
        cam.X_WC = np.ones((4, 4))
    cam.X_WC = _down(0.7)
    assert cam.render(Scene(())).depth_m[10, 10] == pytest.approx(0.7, abs=1e-5)

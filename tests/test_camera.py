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


def test_casting_only_the_bodies_pixels_equals_a_full_cast(monkeypatch):
    """The renderer casts only the rays inside the bodies' image boxes and takes the rest from
    the cached bare table: frames (noise included) equal a cast of every pixel, also after the
    camera moved (the cache follows the pose) and with the pusher rod reaching out of view."""
    from sim.camera import pusher_body

    scene = random_pick_scene(np.random.default_rng(3))
    rod = (pusher_body((0.05, 0.12)),)
    poses = [_down(0.6), look_at([-0.2, 0.05, 0.45], [0.05, 0.0, 0.0])]
    cam = RgbdCamera.scaled(0.3)
    fast = []
    for X in poses:
        cam.X_WC = X
        fast.append(cam.render(scene, np.random.default_rng(5), rod))
    every = RgbdCamera.scaled(0.3)
    monkeypatch.setattr(
        RgbdCamera, "_body_pixels", lambda self, bodies: np.arange(self.width * self.height)
    )
    for X, f in zip(poses, fast, strict=True):
        every.X_WC = X
        ref = every.render(scene, np.random.default_rng(5), rod)
        assert np.count_nonzero(f.instance >= 0) > 100  # the objects are in view
        np.testing.assert_array_equal(f.depth_true_m, ref.depth_true_m)
        np.testing.assert_array_equal(f.depth_m, ref.depth_m)
        np.testing.assert_array_equal(f.instance, ref.instance)
        np.testing.assert_array_equal(f.rgb, ref.rgb)


def _flying_pixels_full_scan(cam, z, cos_in, hit, rng):
    """The depth noise with flying pixels found by comparing every pixel to its 4 neighbours."""
    nz = cam.noise
    out = z.astype(np.float32)
    H, W = out.shape
    pad = np.pad(out, 1, mode="edge")
    other = out.copy()
    jump = np.zeros_like(out)
    for nb in (pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]):
        j = np.abs(nb - out)
        bigger = j > jump
        jump = np.where(bigger, j, jump)
        other = np.where(bigger, nb, other)
    u = rng.random((3, H, W), dtype=np.float32)
    edge = hit & (jump > nz.edge_jump_m) & (u[0] < nz.flying_prob) & (other > 0)
    out = np.where(edge, (1 - u[1]) * out + u[1] * other, out)
    out += rng.standard_normal((H, W), dtype=np.float32) * np.float32(nz.sigma_z2) * out * out
    holes = (u[2] < nz.hole_prob) | (cos_in < nz.grazing_cos)
    out[~hit | holes] = 0.0
    out = np.rint(out / nz.quantum_m) * np.float32(nz.quantum_m)
    return out.astype(np.float32)


def test_flying_pixels_searched_beside_steps_equal_a_full_neighbour_scan():
    cam = RgbdCamera.scaled(0.3)
    f = cam.render(random_pick_scene(np.random.default_rng(4)))
    z = f.depth_true_m
    hit = z > 0
    cos_in = np.random.default_rng(1).uniform(0.0, 1.0, z.shape).astype(np.float32)
    got = cam._noisy_depth(z, cos_in, hit, np.random.default_rng(9))
    ref = _flying_pixels_full_scan(cam, z, cos_in, hit, np.random.default_rng(9))
    moved = (np.abs(got - np.rint(z / 0.001) * 0.001) > 0.004) & (got > 0)
    assert moved.sum() > 20  # there are flying pixels to find
    np.testing.assert_array_equal(got, ref)

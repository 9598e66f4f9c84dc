"""Scenes of seed 001 §6: the random layout's invariants, the procedural apple, moving objects."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception_worker.models import APPLE_CAD_SIZE, BRICK_SIZE, apple_mesh
from sim.scene import (
    R_APPLE,
    R_JUICE,
    _footprint_corners,
    _rects_overlap,
    make_apple,
    planar_pose,
    random_pick_scene,
)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_random_pick_scene_layout(seed):
    s = random_pick_scene(np.random.default_rng(seed))
    assert s.ids == ("apple_0", "brick_0", "brick_1", "brick_2")
    apple = s["apple_0"]
    scale = apple.size / APPLE_CAD_SIZE
    assert np.allclose(scale, scale[0]) and 0.8 <= scale[0] <= 1.25
    assert np.allclose(apple.X_WO[:3, 3], [0, 0, apple.size[2] / 2])  # fixed, resting on the table
    bricks = s.of_kind("brick")
    for b in bricks:
        assert np.allclose(b.size, BRICK_SIZE)
        assert np.allclose(b.X_WO[:3, :3], np.eye(3))  # fixed orientation
        x, y = b.X_WO[:2, 3]
        assert abs(x) <= 0.15 and abs(y) <= 0.12
        assert np.hypot(x, y) >= R_APPLE + R_JUICE
        # the true footprints do not touch the real apple (which may exceed r_apple)
        d = np.abs([x, y]) - BRICK_SIZE[:2] / 2
        assert np.linalg.norm(np.maximum(d, 0)) >= 0.5 * apple.size[:2].max() - 1e-9
    for i in range(3):
        for j in range(i + 1, 3):
            p, q = bricks[i].X_WO[:2, 3], bricks[j].X_WO[:2, 3]
            assert np.linalg.norm(p - q) >= 2 * R_JUICE
            assert not _rects_overlap(
                _footprint_corners(p, 0.0, BRICK_SIZE), _footprint_corners(q, 0.0, BRICK_SIZE)
            )


def test_layout_is_reproducible_and_varies():
    a = random_pick_scene(np.random.default_rng(7))
    b = random_pick_scene(np.random.default_rng(7))
    c = random_pick_scene(np.random.default_rng(8))
    assert all(np.array_equal(x.X_WO, y.X_WO) for x, y in zip(a.objects, b.objects, strict=True))
    assert not np.allclose(a["brick_0"].X_WO, c["brick_0"].X_WO)


def test_bricks_spread_like_a_gaussian_around_the_apple():
    rng = np.random.default_rng(0)
    xy = np.array(
        [b.X_WO[:2, 3] for _ in range(60) for b in random_pick_scene(rng).of_kind("brick")]
    )
    assert np.all(np.abs(xy.mean(axis=0)) < 0.02)  # centred on the apple
    assert xy[:, 0].std() > 0.04 and xy[:, 1].std() > 0.04


def test_apple_mesh_is_lobed_with_a_dimple_not_a_sphere():
    v, f = apple_mesh()
    assert np.allclose(np.ptp(v, axis=0), APPLE_CAD_SIZE)
    assert f.min() == 0 and f.max() == len(v) - 1
    # watertight: every edge is shared by exactly two triangles
    e = np.sort(np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)
    # outward orientation: positive volume
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert vol > 0
    r = np.linalg.norm(v / (APPLE_CAD_SIZE / 2), axis=1)
    assert r.max() - r.min() > 0.15  # far from an ellipsoid
    top = v[np.argmax(v[:, 2])]
    assert (
        np.hypot(*top[:2]) > 0.005
    )  # the highest point is on the shoulder: the stem sits in a dimple


def test_with_pose_moves_one_object_only():
    s = random_pick_scene(np.random.default_rng(1))
    X = planar_pose(0.05, -0.02, 0.4, BRICK_SIZE[2] / 2)
    s2 = s.with_pose("brick_1", X)
    assert np.allclose(s2["brick_1"].X_WO, X)
    assert np.array_equal(s2["brick_0"].X_WO, s["brick_0"].X_WO)
    assert np.array_equal(s["brick_1"].X_WO, s.objects[2].X_WO)  # original untouched
    with pytest.raises(KeyError):
        s.with_pose("brick_9", X)
    with pytest.raises(ValueError):
        s["brick_0"].X_WO[0, 0] = 2.0  # frozen arrays


def test_apple_scale_and_crate():
    s = random_pick_scene(np.random.default_rng(2), apple_scale=1.2, crate=True)
    assert np.allclose(s["apple_0"].size, APPLE_CAD_SIZE * 1.2)
    assert s.crate is not None and s.crate.kind == "crate" and len(s.bodies()) == 5
    assert make_apple("apple_1", (0.1, 0.0), 0.9).X_WO[2, 3] == pytest.approx(
        APPLE_CAD_SIZE[2] * 0.45
    )

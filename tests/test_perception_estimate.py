"""Whole scene estimates: simulated DOPE and weight-free sources, bad frames."""

from __future__ import annotations

import numpy as np
import pytest

from perception_worker.cuboid import project_cuboid
from perception_worker.keypoints import (
    DopeNetworkSource,
    SimulatedDopeDetector,
    synthesize_dope_maps,
)
from perception_worker.models import BRICK_SIZE
from perception_worker.scene_estimate import estimate_scene
from sim.camera import RgbdCamera
from sim.scene import Scene, make_apple, make_brick, random_pick_scene


def _pos_err(scene, o):
    truth = min(scene.of_kind(o.kind), key=lambda q: np.linalg.norm(q.X_WO[:3, 3] - o.X_WO[:3, 3]))
    return np.linalg.norm(o.X_WO[:3, 3] - truth.X_WO[:3, 3]), o.size / truth.size


def test_scene_estimate_with_simulated_dope():
    rng = np.random.default_rng(11)
    scene = random_pick_scene(rng, apple_scale=1.2)
    f = RgbdCamera().render(scene, rng)
    est = estimate_scene(
        f.rgb, f.depth_m, f.K, f.X_WC, source=SimulatedDopeDetector(f.truth(), rng=rng)
    )
    assert est.success and len(est.of_kind("apple")) == 1 and len(est.of_kind("brick")) == 3
    assert {o.truth_id for o in est.objects} == set(scene.ids)
    for o in est.objects:
        assert o.refined and np.isfinite(o.residual)
        e, ratio = _pos_err(scene, o)
        assert e < 4e-3, (o.id, e)
        assert np.all(np.abs(ratio - 1) < 0.03)
    assert est.timings["total"] >= est.timings["refine"] > 0
    # Without refinement the 1.2× apple is ~8 cm off (the seed's Table 2 failure mode).
    raw = estimate_scene(
        f.rgb,
        f.depth_m,
        f.K,
        f.X_WC,
        source=SimulatedDopeDetector(f.truth(), rng=rng),
        refine=False,
    )
    (a,) = raw.of_kind("apple")
    assert not a.refined and _pos_err(scene, a)[0] > 0.05


def test_scene_estimate_weight_free():
    rng = np.random.default_rng(12)
    scene = random_pick_scene(rng)
    f = RgbdCamera().render(scene, rng)
    est = estimate_scene(f.rgb, f.depth_m, f.K, f.X_WC)  # images only
    assert est.success
    assert len(est.of_kind("apple")) == 1 and len(est.of_kind("brick")) == 3
    for o in est.objects:
        e, ratio = _pos_err(scene, o)
        assert e < 5e-3, (o.id, e)
        assert np.all(np.abs(ratio - 1) < 0.05)
        assert o.truth_id is None


@pytest.mark.parametrize("gap_m", [0.012, 0.001])
def test_boxes_whose_image_regions_merge_are_told_apart(gap_m: float) -> None:
    """Seen obliquely, a brick's side face joins the image region of a brick just behind it (5
    of 200 random scenes had two bricks seen as one); on the table their tops stay apart. Here
    two bricks almost touch corner to corner, 12 mm or 1 mm apart along x."""
    w, d = BRICK_SIZE[0], BRICK_SIZE[1]
    a = make_brick("brick_0", (-0.094, 0.029))
    b = make_brick("brick_1", (-0.094 + w + gap_m, 0.029 + d - 0.014))  # 14 mm overlap along y
    scene = Scene((make_apple("apple_0", (0.08, -0.02), 1.0), a, b))
    rng = np.random.default_rng(3)
    f = RgbdCamera().render(scene, rng)
    est = estimate_scene(f.rgb, f.depth_m, f.K, f.X_WC)
    bricks = est.of_kind("brick")
    assert len(bricks) == 2
    for o in bricks:
        e = min(np.linalg.norm(o.X_WO[:3, 3] - t.X_WO[:3, 3]) for t in (a, b))
        assert e < 3e-3, (o.id, e)
        assert np.all(np.abs(o.size / BRICK_SIZE - 1) < 0.05)


def test_weight_free_ignores_the_crate():
    rng = np.random.default_rng(21)
    scene = random_pick_scene(rng, crate=True)
    f = RgbdCamera().render(scene, rng)
    est = estimate_scene(f.rgb, f.depth_m, f.K, f.X_WC)
    assert len(est.of_kind("apple")) == 1 and len(est.of_kind("brick")) == 3  # walls are not bricks
    assert all(_pos_err(scene, o)[0] < 5e-3 for o in est.objects)


def test_dope_network_source_through_the_pipeline():
    rng = np.random.default_rng(13)
    scene = random_pick_scene(rng)
    f = RgbdCamera().render(scene, rng)
    kps = [
        project_cuboid(t.X_CO[:3, :3], t.X_CO[:3, 3], t.size, f.K)
        for t in f.truth()
        if t.kind == "brick"
    ]

    def network(rgb):  # stands in for a trained DOPE: maps of the true keypoints
        return synthesize_dope_maps(kps, rgb.shape[:2])

    est = estimate_scene(
        f.rgb, f.depth_m, f.K, f.X_WC, source=DopeNetworkSource(network, "brick", BRICK_SIZE)
    )
    assert len(est.of_kind("brick")) == 3
    for o in est.objects:
        assert _pos_err(scene, o)[0] < 4e-3


def test_bad_frames_give_reasons_not_exceptions():
    rng = np.random.default_rng(14)
    scene = random_pick_scene(rng)
    cam = RgbdCamera.scaled(0.5)
    f = cam.render(scene, rng)
    K, X = f.K, f.X_WC
    no_depth = estimate_scene(f.rgb, np.zeros_like(f.depth_m), K, X)
    assert not no_depth.success and "depth" in no_depth.reason
    shape = estimate_scene(f.rgb[:10], f.depth_m, K, X)
    assert not shape.success and "bad frame" in shape.reason
    empty = cam.render(
        random_pick_scene(rng, n_bricks=0).with_pose(
            "apple_0", np.diag([1.0, 1, 1, 1]) + np.array([[0, 0, 0, 3.0]] + [[0] * 4] * 3)
        ),
        rng,
    )
    none = estimate_scene(empty.rgb, empty.depth_m, K, X)
    assert not none.success and none.reason == "no objects detected"

    class Broken:
        def detect(self, rgb, depth_m, K, X_WC=None):
            raise RuntimeError("network crashed")

    singular = estimate_scene(f.rgb, f.depth_m, np.zeros((3, 3)), X)
    assert not singular.success and singular.reason
    crashed = estimate_scene(f.rgb, f.depth_m, K, X, source=Broken())
    assert not crashed.success and "network crashed" in crashed.reason
    # A detector with keypoints that fit no cuboid: the object fails with the PnP reason.
    from perception_worker.keypoints import KeypointDetection

    class Garbage:
        def detect(self, rgb, depth_m, K, X_WC=None):
            kp = np.random.default_rng(0).uniform(0, 300, (9, 2))
            return (KeypointDetection("brick", kp, np.ones(9), BRICK_SIZE, "garbage"),)

    g = estimate_scene(f.rgb, f.depth_m, K, X, source=Garbage())
    assert (
        not g.success
        and not g.objects[0].success
        and g.objects[0].reason.startswith(("PnP", "refinement"))
    )


def test_an_apple_detected_on_bare_table_is_rejected():
    # A false detection: keypoints of a CAD apple where there is only table. Refinement could
    # scale it onto the table plane; the shape test or the table check must refuse it.
    from perception_worker.keypoints import KeypointDetection
    from perception_worker.models import APPLE_CAD_SIZE
    from sim.scene import Scene

    rng = np.random.default_rng(15)
    f = RgbdCamera().render(Scene(()), rng)
    X_CW = np.linalg.inv(f.X_WC)
    for xy in ((0.05, 0.02), (-0.1, 0.08), (0.12, -0.06)):
        X_WO = np.eye(4)
        X_WO[:3, 3] = [xy[0], xy[1], 0.045]
        X_CO = X_CW @ X_WO
        kp = project_cuboid(X_CO[:3, :3], X_CO[:3, 3], APPLE_CAD_SIZE, f.K)

        class Fake:
            def detect(self, rgb, depth_m, K, X_WC=None, kp=kp):
                return (KeypointDetection("apple", kp, np.ones(9), APPLE_CAD_SIZE, "fake"),)

        est = estimate_scene(f.rgb, f.depth_m, f.K, f.X_WC, source=Fake())
        assert not est.success and not est.objects[0].success, est.objects[0].reason

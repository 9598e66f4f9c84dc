"""Push planning: obstacle choice, target search, swept area, outcome band, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from test_grasp_selection import obj, scene

from control_worker.grasp.selection import obstacles_from_scene, select_grasp
from control_worker.pick_planning import plan_pick, plan_push_job
from control_worker.push.planner import PushPlanner, PushPlannerParams, face_frame, footprint_points
from server.protocol import PickJobSpec, PushJobSpec, PushTarget, SceneEstimateMsg

BLOCKED = scene(
    (0.09, 0.0), (-0.09, 0.0), (0.0, 0.095)
)  # brick_0 and brick_1 equally close; brick_2 farther
FAST = PushPlannerParams(band_runs=3)


def test_face_frame_swaps_extents_on_odd_faces() -> None:
    size = np.array([0.062, 0.082, 0.056])
    assert face_frame(0.3, size, 0) == pytest.approx((0.3, 0.062, 0.082))
    assert face_frame(0.3, size, 1) == pytest.approx((0.3 + np.pi / 2, 0.082, 0.062))
    pts = footprint_points(np.zeros(2), 0.0, size, n=5)
    assert np.max(np.abs(pts[:, 0])) == pytest.approx(0.031) and np.max(
        np.abs(pts[:, 1])
    ) == pytest.approx(0.041)


def test_blocked_grasp_gets_a_push_of_the_closest_brick_that_frees_it() -> None:
    plan = plan_pick(BLOCKED, PickJobSpec(), params=FAST)
    assert plan.success and not plan.grasp.success and plan.push is not None
    push = plan.push
    geom = obstacles_from_scene(BLOCKED)
    d = {k: float(np.linalg.norm(geom.X_WO[k][:2, 3])) for k in ("brick_0", "brick_1", "brick_2")}
    # the seed's rule: the closest brick — here the two closest cannot free the grasp on their own
    # (each leaves the other blocking), so the planner moves on to the next closest that can
    planner = PushPlanner(PushPlannerParams(band_runs=0))
    sel = select_grasp(geom, "apple")
    helps = {
        k: any(c.grasp.success for c in planner.candidates(geom, "apple", k, -1.0)[0]) for k in d
    }
    assert not helps["brick_0"] and not helps["brick_1"] and helps["brick_2"]
    assert push.object_id == min((k for k in d if helps[k]), key=lambda k: d[k])
    assert planner.obstacle_order(geom, "apple", sel)[-1] == "brick_2"
    # the brick moves away from the apple, and at its target the grasp is feasible
    start, tgt = np.array([push.start.x, push.start.y]), np.array([push.target.x, push.target.y])
    assert np.linalg.norm(tgt) > np.linalg.norm(start)
    X = geom.X_WO[push.object_id].copy()
    X[:2, 3] = tgt
    assert select_grasp(geom.moved(push.object_id, X), "apple").success
    # everything an operator must see
    assert push.band is not None and push.band.runs == 3 and len(push.band.trajectories) == 3
    assert 0.0 <= push.band.success_fraction <= 1.0
    # the nominal slider poses and the pusher's path (sampled more finely), both from the start
    assert len(push.predicted) > 2
    assert len(push.pusher_path_W) > len(push.predicted)
    assert np.hypot(push.predicted[0].x - push.start.x, push.predicted[0].y - push.start.y) < 1e-3
    assert np.linalg.norm(np.subtract(push.pusher_path_W[0], push.pusher_start_W)) < 0.01
    end = push.predicted[-1]
    assert np.hypot(end.x - push.target.x, end.y - push.target.y) < 0.012
    assert push.expected_duration_s == pytest.approx(push.push_length_m / 0.005, rel=0.3)
    assert push.size_m == pytest.approx([0.082, 0.062])
    assert len(plan.grasp.candidates) > 0 and not any(c.feasible for c in plan.grasp.candidates)


def test_band_flags_a_push_that_grazes_an_object() -> None:
    # a brick right beside the pushed one's path: the nominal sweep is clear by 8 mm, noise is not
    # 4 runs cannot show a success fraction (Wilson, 95 %): the success bar is off, only the
    # graze flags (tests/test_band.py checks the interval rule)
    planner = PushPlanner(
        PushPlannerParams(
            band_runs=4,
            clearance_m=0.0005,
            pose_noise_xy_m=0.004,
            band_seed=1,
            min_band_success=0.0,
        )
    )
    geom = obstacles_from_scene(scene((0.10, 0.0), (0.18, 0.0634)))
    from control_worker.grasp.selection import GraspSelection
    from control_worker.push.planner import PushCandidate

    start = np.array([0.10, 0.0, 0.0])
    cand = PushCandidate(
        "brick_0",
        0,
        0.08,
        start,
        np.array([0.18, 0.0, 0.0]),
        np.array([0.059, 0.0]),
        GraspSelection("", (), None, None, False, ""),
        0.0,
        geom.size["brick_0"],
    )
    band = planner.outcome_band(geom, cand, [cand.target[:2]])
    assert len(band.trajectories) == 4
    assert band.collides_with == ["brick_1"]  # seeded: the noisy runs graze brick_1
    plan = planner._finish(geom, cand, partial=False)
    assert plan.flagged and plan.flag_reason == "outcome band touches brick_1"
    # the same push with brick_1 out of the way: nothing grazed, nothing flagged
    clear = obstacles_from_scene(scene((0.10, 0.0), (0.18, 0.20)))
    assert planner.outcome_band(clear, cand, [cand.target[:2]]).collides_with == []
    assert not planner._finish(clear, cand, partial=False).flagged


def test_no_push_can_help_and_bad_targets_end_with_reasons() -> None:
    boxed = scene((0.091, 0.0), (-0.091, 0.0), (0.0, 0.091), (0.0, -0.091))
    # partial pushes (that only free some room) disabled: no single push frees this apple
    strict = PushPlannerParams(band_runs=0, min_gain_m=1.0)
    plan = plan_pick(boxed, PickJobSpec(), params=strict)
    assert not plan.success and "no push can help" in plan.reason
    crated = SceneEstimateMsg(
        cell="c",
        stamp_s=0.0,
        success=True,
        objects=[
            obj("apple", "apple", 0.0, 0.0, 0.045, [0.09] * 3),
            obj("crate", "crate", 0.0, 0.0, 0.06, [0.13, 0.13, 0.12]),
        ],
    )
    boxed_in = plan_pick(crated, PickJobSpec(), params=FAST)
    assert not boxed_in.success and "no pushable object" in boxed_in.reason
    missing = plan_pick(BLOCKED, PickJobSpec(target="pear"), params=FAST)
    assert not missing.success and "not in the scene" in missing.reason
    grasp_only = plan_pick(BLOCKED, PickJobSpec(), params=FAST, plan_push=False)
    assert not grasp_only.success and grasp_only.push is None
    bad = plan_push_job(
        BLOCKED, PushJobSpec(object_id="apple", target=PushTarget(x=0.2, y=0)), params=FAST
    )
    assert not bad.success and "not a pushable" in bad.reason


def test_push_job_to_a_given_target() -> None:
    plan = plan_push_job(
        scene((0.15, 0.0)),
        PushJobSpec(object_id="brick_0", target=PushTarget(x=0.22, y=0.0)),
        params=FAST,
    )
    assert plan.success and plan.push_length_m == pytest.approx(0.07)
    # 5 mm behind the −x face (brick 82 mm along x)
    assert plan.pusher_start_W[0] == pytest.approx(0.15 - 0.041 - PushPlannerParams().standoff_m)

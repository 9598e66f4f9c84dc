"""Planning on wire messages: what the control worker and the in-process experiment both call.

``plan_pick`` turns a scene estimate into a ``PickPlanMsg``: the grasp selection for the target
fruit, and — when no grasp is feasible — the push that frees one (``push_planner``).
``plan_push_job`` plans an operator-requested push. Bad input (a target not in the scene, an
unreachable or too-wide fruit, a scene where no push helps) comes back as ``success=False``
with the reason, never as an exception.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import (
    GraspParams,
    obstacles_from_scene,
    pick_target,
    select_grasp,
)
from control_worker.push.planner import PushPlanner, PushPlannerParams
from server.protocol import (
    GraspPlanMsg,
    PickJobSpec,
    PickPlanMsg,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
)


def _planner(mc_runs: int | None, params: PushPlannerParams | None) -> PushPlanner:
    p = params or PushPlannerParams()
    if mc_runs is not None:
        p = replace(p, band_runs=max(0, int(mc_runs)))
    return PushPlanner(p)


def plan_pick(
    scene: SceneEstimateMsg,
    spec: PickJobSpec,
    mc_runs: int | None = None,
    params: PushPlannerParams | None = None,
    gripper: GripperModel | None = None,
    grasp: GraspParams | None = None,
    plan_push: bool = True,
) -> PickPlanMsg:
    """Grasp if one is feasible; otherwise the push that makes one feasible (or why none can).

    ``plan_push=False`` skips the push search (grasp-only runs)."""
    geom = obstacles_from_scene(scene)
    target = pick_target(geom, spec.target)
    if target is None:
        what = (
            "no fruit in the scene estimate"
            if spec.target == "auto"
            else f"target {spec.target!r} is not in the scene estimate"
        )
        empty = GraspPlanMsg(target_id=spec.target, candidates=[], success=False, reason=what)
        return PickPlanMsg(target_id=spec.target, grasp=empty, success=False, reason=what)
    sel = select_grasp(geom, target, gripper, grasp)
    if sel.success:
        return PickPlanMsg(target_id=target, grasp=sel.to_msg(), success=True)
    if not sel.candidates or not plan_push:
        # no candidates at all: the fruit itself is the problem (missing, too wide, unreachable)
        return PickPlanMsg(target_id=target, grasp=sel.to_msg(), success=False, reason=sel.reason)
    planner = _planner(mc_runs, params)
    if gripper is not None or grasp is not None:
        planner = PushPlanner(planner.p, gripper=gripper, grasp=grasp)
    push = planner.plan(geom, target, sel)
    if not push.success:
        return PickPlanMsg(
            target_id=target,
            grasp=sel.to_msg(),
            success=False,
            reason=f"{sel.reason}; {push.reason}",
        )
    return PickPlanMsg(
        target_id=target, grasp=sel.to_msg(), push=push.to_msg(), success=True, reason=push.reason
    )


def plan_push_job(
    scene: SceneEstimateMsg,
    spec: PushJobSpec,
    mc_runs: int | None = None,
    params: PushPlannerParams | None = None,
) -> PushPlanMsg:
    """Plan a push job from a scene estimate: the object to a target or along waypoints."""
    geom = obstacles_from_scene(scene)
    target = None if spec.target is None else np.array([spec.target.x, spec.target.y])
    wps = None if spec.waypoints_W is None else [np.asarray(w, float) for w in spec.waypoints_W]
    return _planner(mc_runs, params).plan_to(geom, spec.object_id, target, wps).to_msg()

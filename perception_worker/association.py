"""Object identities across scene estimates (data association).

Detectors name objects by detection order (``brick_0``, ``brick_1`` …), so two estimates of
the same table can swap names. ``associate`` keeps the names of a previous estimate: objects
of the same kind are matched by position with the Hungarian method
(``scipy.optimize.linear_sum_assignment``) inside a gate, matched ones keep their old id,
new ones get a fresh id of their kind. The worker moves a tracked slider's entry to its last
tracked pose before associating, so a job naming ``brick_2`` finds the brick it pushed.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from server.protocol import ObjectEstimateMsg, Pose2D, Pose3D, SceneEstimateMsg

GATE_M = 0.05  # farther than this from every previous object of its kind: a new object


def _xy(o: ObjectEstimateMsg) -> np.ndarray:
    return np.array(o.X_WO.p[:2], float)


def associate(
    prev: SceneEstimateMsg | None, new: SceneEstimateMsg, gate_m: float = GATE_M
) -> SceneEstimateMsg:
    """``new`` with its objects renamed to the ids of ``prev`` they match (see module doc)."""
    if prev is None:
        return new
    old = [o for o in prev.objects if o.success]
    ids: dict[int, str] = {}
    for kind in {o.kind for o in new.objects}:
        a = [i for i, o in enumerate(new.objects) if o.kind == kind and o.success]
        b = [o for o in old if o.kind == kind]
        if not a or not b:
            continue
        cost = np.array([[np.linalg.norm(_xy(new.objects[i]) - _xy(o)) for o in b] for i in a])
        rows, cols = linear_sum_assignment(np.where(cost <= gate_m, cost, 1e6))
        for r, c in zip(rows, cols, strict=True):
            if cost[r, c] <= gate_m:
                ids[a[r]] = b[c].id
    taken = set(ids.values()) | {o.id for o in prev.objects}
    out = []
    for i, o in enumerate(new.objects):
        name = ids.get(i)
        if name is None:
            n = 0
            while f"{o.kind}_{n}" in taken:
                n += 1
            name = f"{o.kind}_{n}"
            taken.add(name)
        out.append(o.model_copy(update={"id": name}))
    return new.model_copy(update={"objects": out})


def moved(scene: SceneEstimateMsg, object_id: str, pose: Pose2D) -> SceneEstimateMsg:
    """``scene`` with one object moved to a tracked planar pose (its height kept)."""
    out = []
    for o in scene.objects:
        if o.id == object_id:
            h = o.X_WO.p[2]
            q = [float(np.cos(pose.theta / 2)), 0.0, 0.0, float(np.sin(pose.theta / 2))]
            o = o.model_copy(update={"X_WO": Pose3D(p=[pose.x, pose.y, h], q_wxyz=q)})
        out.append(o)
    return scene.model_copy(update={"objects": out})

"""Perception results on the wire: the perception engineer's dataclasses → ``SceneEstimateMsg``."""

from __future__ import annotations

from typing import get_args

import numpy as np
from scipy.spatial.transform import Rotation

from perception_worker.scene_estimate import SceneEstimate
from server.protocol import ObjectEstimateMsg, ObjectKind, Pose3D, SceneEstimateMsg

KINDS = frozenset(get_args(ObjectKind))


def pose3d(X: np.ndarray) -> Pose3D:
    """The wire pose (position, quaternion w, x, y, z) of a 4×4 homogeneous transform."""
    X = np.asarray(X, float)
    q = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
    return Pose3D(p=[float(v) for v in X[:3, 3]], q_wxyz=[float(v) for v in q])


def scene_to_msg(
    est: SceneEstimate, cell: str, stamp: float, X_WC: np.ndarray | None = None
) -> SceneEstimateMsg:
    """Every estimated object (failed ones keep ``success=False`` and their reason)."""
    objects = []
    for o in est.objects:
        if o.kind not in KINDS:
            continue  # a detector class the wire contract does not know
        ok = (
            bool(o.success)
            and bool(np.all(np.isfinite(o.X_WO)))
            and bool(np.all(np.isfinite(o.size)))
        )
        X = np.asarray(o.X_WO, float) if ok else np.eye(4)
        size = [float(v) for v in o.size] if ok else [0.0, 0.0, 0.0]
        conf = float(o.confidence) if np.isfinite(o.confidence) else 0.0
        objects.append(
            ObjectEstimateMsg(
                id=o.id,
                kind=o.kind,  # type: ignore[arg-type]
                X_WO=pose3d(X),
                size_m=size,
                confidence=min(max(conf, 0.0), 1.0),
                success=ok,
                reason=o.reason if ok or o.reason else "non-finite estimate",
                refined=bool(o.refined),
            )
        )
    return SceneEstimateMsg(
        cell=cell,
        stamp_s=float(stamp),
        objects=objects,
        success=bool(est.success),
        reason=est.reason,
        X_WC=None if X_WC is None else pose3d(X_WC),
    )

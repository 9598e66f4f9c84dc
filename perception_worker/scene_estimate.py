"""One scene estimate: keypoints → PnP (CAD cuboid) → depth refinement → world-frame poses.

This is the perception step of the seed's pick pipeline (§4): every detected apple and juice
brick gets a pose X_WO in the world (z up, table z = 0) and its estimated real dimensions.
Which keypoint source runs is a parameter: the simulated DOPE detector (needs the frame's
ground truth), a trained DOPE network through ``DopeNetworkSource``, or the weight-free
detectors (images only, the default). Bad frames give ``success=False`` with a reason.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from perception_worker.keypoints import KeypointDetection, KeypointSource, WeightFreeDetector
from perception_worker.models import ObjectModel, default_models
from perception_worker.pnp import solve_cuboid_pnp
from perception_worker.refine import DEFAULT_REFINE, RefineParams, refine_pose


@dataclass(frozen=True, eq=False)
class ObjectEstimate:
    id: str
    kind: str
    X_WO: np.ndarray  # 4 × 4, world frame
    size: np.ndarray  # (3,) estimated real extents, m (CAD size when not refined)
    confidence: float  # mean keypoint score
    success: bool
    reason: str
    refined: bool
    residual: float  # depth RMS after refinement (m); NaN when not refined
    X_CO: np.ndarray = field(repr=False, default_factory=lambda: np.eye(4))
    X_CO_pnp: np.ndarray = field(repr=False, default_factory=lambda: np.eye(4))  # before refinement
    truth_id: str | None = None
    reprojection_px: float = float("nan")


@dataclass(frozen=True, eq=False)
class SceneEstimate:
    objects: tuple[ObjectEstimate, ...]  # successful and failed, failed ones with their reason
    success: bool
    reason: str
    timings: dict[str, float]  # seconds: detect, pnp, refine, total

    def of_kind(self, kind: str) -> tuple[ObjectEstimate, ...]:
        return tuple(o for o in self.objects if o.kind == kind and o.success)


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t
    return X


def estimate_scene(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    X_WC: np.ndarray,
    *,
    source: KeypointSource | None = None,
    models: Mapping[str, ObjectModel] | None = None,
    refine: bool = True,
    refine_params: RefineParams = DEFAULT_REFINE,
    table_z: float | None = 0.0,
    table_tolerance_m: float = 0.015,
) -> SceneEstimate:
    """World-frame poses and sizes of the objects in one RGB-D frame; never raises on bad data.

    ``table_z``: height of the support plane in the world (the cell's calibration); a refined
    object that would sink more than ``table_tolerance_m`` into it is rejected as a wrong match.
    None disables the check.
    """
    t_all = time.perf_counter()
    timings = {"detect": 0.0, "pnp": 0.0, "refine": 0.0, "total": 0.0}
    models = default_models() if models is None else models
    try:
        rgb = np.asarray(rgb)
        depth = np.asarray(depth_m, dtype=float)
        K = np.asarray(K, float)
        X_WC = np.asarray(X_WC, float)
        if (
            depth.ndim != 2
            or rgb.shape[:2] != depth.shape
            or K.shape != (3, 3)
            or X_WC.shape != (4, 4)
        ):
            raise ValueError("rgb H × W × 3, depth H × W, K 3 × 3 and X_WC 4 × 4 expected")
    except (ValueError, TypeError) as exc:
        return SceneEstimate((), False, f"bad frame: {exc}", timings)
    if not np.any(np.isfinite(depth) & (depth > 0)):
        return SceneEstimate((), False, "no valid depth in the frame", timings)
    src = WeightFreeDetector() if source is None else source
    t = time.perf_counter()
    try:
        dets = src.detect(rgb, depth, K, X_WC)
    except Exception as exc:  # a keypoint source must not take the worker down
        return SceneEstimate(
            (), False, f"keypoint source failed: {type(exc).__name__}: {exc}", timings
        )
    timings["detect"] = time.perf_counter() - t
    counts: dict[str, int] = {}
    out = []
    for det in dets:
        try:
            out.append(
                _estimate_object(
                    det,
                    counts,
                    depth,
                    K,
                    X_WC,
                    models,
                    refine,
                    refine_params,
                    table_z,
                    table_tolerance_m,
                    timings,
                )
            )
        except Exception as exc:  # one bad detection must not take the frame (or the worker) down
            out.append(
                ObjectEstimate(
                    f"{det.kind}_?",
                    det.kind,
                    np.full((4, 4), np.nan),
                    np.full(3, np.nan),
                    0.0,
                    False,
                    f"internal error: {type(exc).__name__}: {exc}",
                    False,
                    float("nan"),
                )
            )
    timings["total"] = time.perf_counter() - t_all
    ok = any(o.success for o in out)
    reason = (
        "ok"
        if ok
        else (
            "no objects detected"
            if not out
            else "no object estimated: " + "; ".join(o.reason for o in out[:3])
        )
    )
    return SceneEstimate(tuple(out), ok, reason, timings)


def _estimate_object(
    det: KeypointDetection,
    counts: dict[str, int],
    depth: np.ndarray,
    K: np.ndarray,
    X_WC: np.ndarray,
    models: Mapping[str, ObjectModel],
    refine: bool,
    refine_params: RefineParams,
    table_z: float | None,
    table_tolerance_m: float,
    timings: dict[str, float],
) -> ObjectEstimate:
    """PnP → refinement → world frame for one detection (see ``estimate_scene``)."""
    n = counts.get(det.kind, 0)
    counts[det.kind] = n + 1
    oid = f"{det.kind}_{n}"
    conf = float(np.mean(det.scores))
    t = time.perf_counter()
    pnp = solve_cuboid_pnp(det.keypoints_px, det.cuboid_size, K)
    timings["pnp"] += time.perf_counter() - t
    X_CO = _pose(pnp.R_CO, pnp.t_CO)

    def estimate(
        X_CO_: np.ndarray, size: np.ndarray, ok: bool, reason: str, refined: bool, residual: float
    ) -> ObjectEstimate:
        return ObjectEstimate(
            oid,
            det.kind,
            X_WC @ X_CO_,
            size,
            conf,
            ok,
            reason,
            refined,
            residual,
            X_CO_,
            X_CO,
            det.truth_id,
            pnp.reprojection_px,
        )

    cad = models.get(det.kind)
    if not pnp.success:
        return estimate(X_CO, det.cuboid_size, False, f"PnP: {pnp.reason}", False, float("nan"))
    if not refine or cad is None:
        reason = (
            "ok (PnP only)" if cad is not None else f"ok (PnP only: no CAD mesh for {det.kind})"
        )
        return estimate(X_CO, det.cuboid_size, True, reason, False, float("nan"))
    t = time.perf_counter()
    ref = refine_pose(depth, K, pnp.R_CO, pnp.t_CO, cad, refine_params)
    timings["refine"] += time.perf_counter() - t
    X_ref = _pose(ref.R_CO, ref.t_CO)
    if ref.success and table_z is not None:
        X_WO_ref = X_WC @ X_ref
        z_min = float(np.min((cad.vertices * ref.mu) @ X_WO_ref[2, :3] + X_WO_ref[2, 3]))
        if z_min < table_z - table_tolerance_m:
            ref = replace(
                ref,
                success=False,
                reason=(
                    f"refined {det.kind} would sink {(table_z - z_min) * 1000:.0f} mm"
                    " into the table"
                ),
            )
    if ref.success:
        return estimate(X_ref, ref.size, True, "ok", True, ref.residual_m)
    # Without a trustworthy refinement the PnP pose is off by the unknown scale: report it, flagged.
    return estimate(
        X_CO, det.cuboid_size, False, f"refinement: {ref.reason}", False, ref.residual_m
    )

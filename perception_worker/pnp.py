"""Cuboid PnP as DOPE's ROS node does it, returning the object's pose in the camera frame.

``SOLVEPNP_ITERATIVE`` with ≥ 6 valid keypoints, ``SOLVEPNP_P3P`` on the first four valid
ones with 4–5, no distortion (rectified input), and DOPE's flip when the solution lies
behind the camera (z < 0: negate the location and rotate 180° about the location axis).
Unlike DOPE we work in metres throughout (its cuboids are in cm and it divides by 100).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception_worker.cuboid import cuboid_points, project_points

MAX_REPROJECTION_PX = 12.0  # a larger mean residual means the keypoints do not fit the cuboid


@dataclass(frozen=True, eq=False)
class PnpResult:
    success: bool
    reason: str
    R_CO: np.ndarray  # 3 × 3
    t_CO: np.ndarray  # (3,), m
    reprojection_px: float  # mean over the valid keypoints
    n_points: int
    method: str


def _fail(reason: str, n: int, method: str = "") -> PnpResult:
    return PnpResult(False, reason, np.eye(3), np.full(3, np.nan), float("nan"), n, method)


def _rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    rvec = np.asarray(axis, float) / np.linalg.norm(axis) * angle
    R, _ = cv2.Rodrigues(rvec.reshape(3, 1))
    return R


def flip_behind_camera(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DOPE's fix for a solution behind the camera: negate the location and rotate the
    orientation 180° about the location axis (identity when z ≥ 0)."""
    t = np.asarray(t, float).reshape(3)
    if t[2] >= 0:
        return np.asarray(R, float), t
    return _rot_about(t, np.pi) @ R, -t


def solve_cuboid_pnp(
    keypoints_px: np.ndarray,
    size: np.ndarray,
    K: np.ndarray,
    *,
    max_reprojection_px: float = MAX_REPROJECTION_PX,
) -> PnpResult:
    """Pose of a cuboid of extents ``size`` (m) from its 9 DOPE keypoints (NaN = missing)."""
    kp = np.asarray(keypoints_px, dtype=float).reshape(-1, 2)
    K = np.asarray(K, dtype=float)
    if kp.shape[0] != 9 or K.shape != (3, 3) or not np.all(np.isfinite(K)):
        return _fail("expected 9 keypoints and a finite 3 × 3 K", 0)
    size = np.asarray(size, dtype=float).reshape(3)
    if not np.all(size > 0):
        return _fail("cuboid size must be positive", 0)
    obj = cuboid_points(size)
    valid = np.all(np.isfinite(kp), axis=1)
    n = int(valid.sum())
    if n < 4:
        return _fail(f"only {n} valid keypoints (PnP needs at least 4)", n)
    if n >= 6:
        flag, method, sel = cv2.SOLVEPNP_ITERATIVE, "ITERATIVE", np.flatnonzero(valid)
    else:
        flag, method, sel = cv2.SOLVEPNP_P3P, "P3P", np.flatnonzero(valid)[:4]
    img = kp[sel]
    if np.ptp(img[:, 0]) < 1.0 and np.ptp(img[:, 1]) < 1.0:
        return _fail("degenerate keypoints (all within one pixel)", n, method)
    try:
        ok, rvec, tvec = cv2.solvePnP(
            obj[sel].astype(np.float64), img.astype(np.float64), K, np.zeros(4), flags=flag
        )
    except cv2.error as exc:  # OpenCV raises on degenerate configurations
        return _fail(f"solvePnP failed: {str(exc).splitlines()[-1][:80]}", n, method)
    if not ok or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return _fail("solvePnP found no solution", n, method)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    R, t = flip_behind_camera(R, t)
    p_C = obj @ R.T + t
    if np.any(p_C[:, 2] <= 1e-6):
        return _fail("cuboid crosses the camera plane", n, method)
    err = float(np.mean(np.linalg.norm(project_points(p_C[valid], K) - kp[valid], axis=1)))
    if not np.isfinite(err) or err > max_reprojection_px:
        return PnpResult(
            False,
            f"reprojection error {err:.1f} px above {max_reprojection_px} px",
            R,
            t,
            err,
            n,
            method,
        )
    return PnpResult(True, "ok", R, t, err, n, method)

"""DOPE's 3-D bounding cuboid: 8 corners + centroid in DOPE's keypoint order.

DOPE (Tremblay et al. 2018, ``Cuboid3d``) lists the vertices, in the object's axes, as
FrontTopRight, FrontTopLeft, FrontBottomLeft, FrontBottomRight, RearTopRight, RearTopLeft,
RearBottomLeft, RearBottomRight, Center, with x = ±w/2 (right/left), y = ∓h/2 (top/bottom,
"top" is −y because its object axes follow OpenCV, y down) and z = ±d/2 (front/rear).
Every keypoint source and the PnP solver use this one definition, so the order cannot drift.
"""

from __future__ import annotations

import numpy as np

N_KEYPOINTS = 9
CENTER = 8

# Signs of (x, y, z) per vertex, in DOPE order; the centroid is (0, 0, 0).
_SIGNS = np.array(
    [
        [+1, -1, +1],  # 0 FrontTopRight
        [-1, -1, +1],  # 1 FrontTopLeft
        [-1, +1, +1],  # 2 FrontBottomLeft
        [+1, +1, +1],  # 3 FrontBottomRight
        [+1, -1, -1],  # 4 RearTopRight
        [-1, -1, -1],  # 5 RearTopLeft
        [-1, +1, -1],  # 6 RearBottomLeft
        [+1, +1, -1],  # 7 RearBottomRight
        [0, 0, 0],  # 8 Center
    ],
    dtype=float,
)


def cuboid_points(size: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
    """The 9 DOPE keypoints (9 × 3, object frame, metres) of a cuboid of extents ``size``."""
    s = np.asarray(size, dtype=float).reshape(3)
    c = np.zeros(3) if center is None else np.asarray(center, dtype=float).reshape(3)
    return c + 0.5 * _SIGNS * s


def project_points(p_C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection (OpenCV convention, no distortion) of N × 3 camera-frame points."""
    p = np.asarray(p_C, dtype=float).reshape(-1, 3)
    uvw = p @ np.asarray(K, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[:, :2] / uvw[:, 2:3]


def project_cuboid(
    R_CO: np.ndarray, t_CO: np.ndarray, size: np.ndarray, K: np.ndarray
) -> np.ndarray:
    """Image keypoints (9 × 2, px) of the cuboid ``size`` posed at (R_CO, t_CO)."""
    p_C = cuboid_points(size) @ np.asarray(R_CO, float).T + np.asarray(t_CO, float).reshape(3)
    return project_points(p_C, K)

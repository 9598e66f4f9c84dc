"""Table-aligned footprint of a box from its points: centre, yaw, side lengths and height.

Used by the weight-free box detector and by the slider tracker. Points are expressed in a
table frame (x, y in the plane, z = height above it). PCA or minimal oriented boxes of a
partial view are unreliable (reference/perception.md §4.2); a box's top face, seen from above,
is a filled rectangle of the footprint, so the yaw comes from ``cv2.minAreaRect`` of the
top-face points and the extents from robust percentiles along that yaw (flying pixels at the
edges have intermediate heights and are dropped by the height band).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, eq=False)
class Footprint:
    center_xy: np.ndarray  # (2,) in the table frame, m
    yaw: float  # direction of the first side, rad, in (−π/2, π/2]
    dims: np.ndarray  # (2,) side lengths along yaw and across it, m
    height: float  # top-face height above the table, m
    n_top: int


def wrap_half_turn(a: float) -> float:
    """An angle modulo π into (−π/2, π/2]."""
    return float(-((-a + np.pi / 2) % np.pi) + np.pi / 2)


def top_face(
    z: np.ndarray, top_band_m: float = 0.008, top_height_m: float | None = None
) -> np.ndarray:
    """Mask of the points at the top-face height: ``top_height_m`` when known (the slider
    tracker knows its box), else the 98th percentile of the heights, within ``top_band_m``."""
    h = float(np.percentile(z, 98)) if top_height_m is None else float(top_height_m)
    return np.abs(z - h) < top_band_m


def fit_footprint(
    xy: np.ndarray,
    z: np.ndarray,
    *,
    top_band_m: float = 0.008,
    top_height_m: float | None = None,
    percentile: float = 0.5,
) -> Footprint | None:
    """Footprint from N points (xy N × 2, heights z N) at their ``top_face``; None if too few
    top-face points."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    z = np.asarray(z, float).reshape(-1)
    if len(z) < 10:
        return None
    top = top_face(z, top_band_m, top_height_m)
    if top.sum() < 10:
        return None
    pts = xy[top]
    (_, _), (_, _), _ = rect = cv2.minAreaRect(pts.astype(np.float32))
    corners = cv2.boxPoints(rect).astype(float)
    e = corners[1] - corners[0]
    yaw = wrap_half_turn(float(np.arctan2(e[1], e[0])))
    c, s = np.cos(yaw), np.sin(yaw)
    local = pts @ np.array([[c, -s], [s, c]])  # coordinates along (yaw, yaw + 90°)
    lo = np.percentile(local, percentile, axis=0)
    hi = np.percentile(local, 100 - percentile, axis=0)
    mid = 0.5 * (lo + hi)
    center = np.array([c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]])
    return Footprint(center, yaw, hi - lo, float(np.median(z[top])), int(top.sum()))

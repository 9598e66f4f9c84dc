"""Keypoint sources: anything that returns DOPE-ordered 9 × 2 image keypoints with scores.

Behind the one interface (``KeypointSource.detect``):

- ``decode_dope_maps`` / ``DopeNetworkSource``: DOPE's post-processing of its 9 belief and 16
  affinity maps (smoothing, peaks, 5 × 5 sub-pixel mean, the 0.4395 up-sampling offset, × 8,
  greedy assembly of corners to centroids by affinity direction), for a user's trained network
  — we cannot ship weights. ``synthesize_dope_maps`` builds maps from known keypoints (as
  DOPE's training targets), which is how the decoder is tested.
- ``SimulatedDopeDetector``: behaves as DOPE does on fruit in simulation — it sees the real
  object's image keypoints (with pixel noise) but knows only the CAD dimensions, so PnP puts a
  larger apple too close and a smaller one too far. It needs the frame's ground truth.
- ``RedFruitDetector``, ``BoxDetector`` and ``WeightFreeDetector``: weight-free sources for real
  images (HSV + depth + spheroid fit for a red fruit; table-plane RANSAC + clustering +
  table-aligned footprint for boxes), each emitting the keypoints of the cuboid it measured.

Every detection carries ``cuboid_size``, the CAD cuboid PnP must use.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.optimize import least_squares

from perception_worker.cuboid import CENTER, N_KEYPOINTS, project_cuboid
from perception_worker.footprint import fit_footprint, top_face
from perception_worker.models import APPLE_CAD_SIZE, BRICK_SIZE, ObjectModel, apple_model

# DOPE post-processing defaults (config_pose.yaml / detector.py).
DOPE_STRIDE = 8
DOPE_OFFSET = 0.4395  # OFFSET_DUE_TO_UPSAMPLING, in map pixels
DOPE_SIGMA = 3.0
DOPE_THRESH_MAP = 0.01
DOPE_THRESH_POINTS = 0.1
DOPE_THRESH_ANGLE = 0.5


@dataclass(frozen=True, eq=False)
class KeypointDetection:
    kind: str
    keypoints_px: np.ndarray  # 9 × 2, DOPE order, NaN where missing
    scores: np.ndarray  # (9,)
    cuboid_size: np.ndarray  # (3,) the CAD cuboid that PnP must use, m
    source: str
    truth_id: str | None = None  # set by the simulated detector only
    measured_size: np.ndarray | None = None  # weight-free sources measure the object


class KeypointSource(Protocol):
    def detect(
        self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, X_WC: np.ndarray | None = None
    ) -> tuple[KeypointDetection, ...]: ...


# ----------------------------------------------------------------------------- DOPE maps


def synthesize_dope_maps(
    keypoint_sets: Sequence[np.ndarray],
    image_shape: tuple[int, int],
    *,
    sigma_map: float = 1.0,
    affinity_radius: float = 2.0,
    stride: int = DOPE_STRIDE,
) -> tuple[np.ndarray, np.ndarray]:
    """Belief (9 × h × w) and affinity (16 × h × w) maps of objects with known keypoints.

    Like DOPE's training targets: a Gaussian per keypoint (max over instances) and, in a disc
    around each corner, the unit vector corner → centroid (averaged over instances, then
    renormalised). Keypoints are placed at map coordinates k/stride − 0.4395 so that DOPE's
    decoder, which adds the up-sampling offset back, returns them.
    """
    h, w = -(-image_shape[0] // stride), -(-image_shape[1] // stride)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    belief = np.zeros((N_KEYPOINTS, h, w))
    aff = np.zeros((2 * (N_KEYPOINTS - 1), h, w))
    count = np.zeros((N_KEYPOINTS - 1, h, w))
    for kp in keypoint_sets:
        m = np.asarray(kp, float).reshape(N_KEYPOINTS, 2) / stride - DOPE_OFFSET
        for j in range(N_KEYPOINTS):
            if np.all(np.isfinite(m[j])):
                g = np.exp(-((xx - m[j, 0]) ** 2 + (yy - m[j, 1]) ** 2) / (2 * sigma_map**2))
                belief[j] = np.maximum(belief[j], g)
        c = m[CENTER]
        for j in range(N_KEYPOINTS - 1):
            if not (np.all(np.isfinite(m[j])) and np.all(np.isfinite(c))):
                continue
            v = c - m[j]
            nv = np.linalg.norm(v)
            if nv < 1e-9:
                continue
            disc = (xx - m[j, 0]) ** 2 + (yy - m[j, 1]) ** 2 <= affinity_radius**2
            aff[2 * j][disc] += v[0] / nv
            aff[2 * j + 1][disc] += v[1] / nv
            count[j][disc] += 1
    for j in range(N_KEYPOINTS - 1):
        n = np.hypot(aff[2 * j], aff[2 * j + 1])
        nz = n > 0
        aff[2 * j][nz] /= n[nz]
        aff[2 * j + 1][nz] /= n[nz]
    return belief, aff


def _peaks(
    belief_map: np.ndarray, sigma: float, thresh: float
) -> list[tuple[float, float, float, int, int]]:
    """DOPE's peaks of one map: (x, y, score, row, col).

    x, y are sub-pixel in map px, offset included.
    """
    sm = gaussian_filter(belief_map, sigma=sigma)
    p = np.pad(sm, 1, mode="constant", constant_values=-np.inf)
    c = p[1:-1, 1:-1]
    is_peak = (
        (c >= p[:-2, 1:-1])
        & (c >= p[2:, 1:-1])
        & (c >= p[1:-1, :-2])
        & (c >= p[1:-1, 2:])
        & (c > thresh)
    )
    out = []
    H, W = belief_map.shape
    for r, q in zip(*np.nonzero(is_peak), strict=True):
        r0, r1, q0, q1 = max(r - 2, 0), min(r + 3, H), max(q - 2, 0), min(q + 3, W)
        win = belief_map[r0:r1, q0:q1]
        wsum = win.sum()
        if wsum <= 0:
            continue
        yy, xx = np.mgrid[r0:r1, q0:q1]
        x_sub = float((win * xx).sum() / wsum) + DOPE_OFFSET
        y_sub = float((win * yy).sum() / wsum) + DOPE_OFFSET
        out.append((x_sub, y_sub, float(belief_map[r, q]), int(r), int(q)))
    return out


def decode_dope_maps(
    belief: np.ndarray,
    affinity: np.ndarray,
    *,
    sigma: float = DOPE_SIGMA,
    thresh_map: float = DOPE_THRESH_MAP,
    thresh_points: float = DOPE_THRESH_POINTS,
    thresh_angle: float = DOPE_THRESH_ANGLE,
    stride: int = DOPE_STRIDE,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Objects decoded from DOPE maps: a list of (keypoints 9 × 2 image px, scores 9)."""
    belief = np.asarray(belief, float)
    affinity = np.asarray(affinity, float)
    if (
        belief.ndim != 3
        or belief.shape[0] != N_KEYPOINTS
        or affinity.shape != (2 * (N_KEYPOINTS - 1), *belief.shape[1:])
    ):
        raise ValueError("expected belief 9 × h × w and affinity 16 × h × w")
    peaks = [_peaks(belief[j], sigma, thresh_map) for j in range(N_KEYPOINTS)]
    centers = [(x, y, s) for x, y, s, _, _ in peaks[CENTER] if s > thresh_points]
    objs = []
    for x, y, s in centers:
        kp = np.full((N_KEYPOINTS, 2), np.nan)
        sc = np.zeros(N_KEYPOINTS)
        kp[CENTER], sc[CENTER] = (x, y), s
        objs.append((kp, sc, np.full(N_KEYPOINTS, np.inf), np.full(N_KEYPOINTS, np.inf)))
    for j in range(N_KEYPOINTS - 1):
        for x, y, s, r, q in peaks[j]:
            if s <= thresh_points:
                continue
            va = (
                np.array([affinity[2 * j, r, q], affinity[2 * j + 1, r, q]]) * 10
            )  # at the integer peak
            na = np.linalg.norm(va)
            if na < 1e-9:
                continue
            va /= na
            best, best_ang, best_dist = -1, np.inf, np.inf
            for k, (kp, _, _, _) in enumerate(objs):
                vc = kp[CENTER] - (x, y)
                dist = float(np.linalg.norm(vc))
                if dist < 1e-9:
                    continue
                ang = float(np.linalg.norm(vc / dist - va))
                if ang < thresh_angle and ang < best_ang:
                    best, best_ang, best_dist = k, ang, dist
            if best < 0:
                continue
            kp, sc, angs, dists = objs[best]
            if np.isinf(angs[j]) or (best_ang < angs[j] and best_dist < dists[j]):
                kp[j], sc[j], angs[j], dists[j] = (x, y), s, best_ang, best_dist
    return [(kp * stride, sc) for kp, sc, _, _ in objs]


class DopeNetworkSource:
    """A trained DOPE network behind the keypoint interface.

    ``network(rgb) -> (belief, affinity)``.
    """

    def __init__(
        self,
        network: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        kind: str,
        cuboid_size: np.ndarray,
        min_points: int = 4,
    ) -> None:
        self.network, self.kind, self.cuboid_size, self.min_points = (
            network,
            kind,
            np.asarray(cuboid_size, float),
            min_points,
        )

    def detect(self, rgb, depth_m, K, X_WC=None) -> tuple[KeypointDetection, ...]:
        belief, aff = self.network(rgb)
        out = []
        for kp, sc in decode_dope_maps(belief, aff):
            if np.all(np.isfinite(kp), axis=1).sum() >= self.min_points:
                out.append(KeypointDetection(self.kind, kp, sc, self.cuboid_size, "dope"))
        return tuple(out)


# ----------------------------------------------------------------------------- simulated DOPE


@dataclass(frozen=True, eq=False)
class TruthObject:
    """Ground truth of one object in a frame (what only a simulator knows)."""

    id: str
    kind: str
    X_CO: np.ndarray
    size: np.ndarray  # real extents, m
    visible_px: int


@dataclass
class SimulatedDopeDetector:
    """DOPE as it behaves on fruit: true image keypoints + noise, CAD dimensions for PnP."""

    truth: Sequence[TruthObject]
    cad_sizes: Mapping[str, np.ndarray] = field(
        default_factory=lambda: {"apple": APPLE_CAD_SIZE, "brick": BRICK_SIZE}
    )
    pixel_sigma: float = 1.5
    min_visible_px: int = 150  # DOPE misses objects that are mostly hidden
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def detect(self, rgb, depth_m, K, X_WC=None) -> tuple[KeypointDetection, ...]:
        H, W = np.asarray(depth_m).shape[:2]
        out = []
        for t in self.truth:
            if (
                t.kind not in self.cad_sizes
                or t.visible_px < self.min_visible_px
                or t.X_CO[2, 3] <= 0
            ):
                continue
            kp = project_cuboid(t.X_CO[:3, :3], t.X_CO[:3, 3], t.size, K)
            kp = kp + self.rng.normal(0.0, self.pixel_sigma, kp.shape)
            inside = (kp[:, 0] >= 0) & (kp[:, 0] < W) & (kp[:, 1] >= 0) & (kp[:, 1] < H)
            kp[~inside] = np.nan
            if inside.sum() < 4:
                continue
            out.append(
                KeypointDetection(
                    t.kind,
                    kp,
                    inside.astype(float),
                    np.asarray(self.cad_sizes[t.kind], float),
                    "sim_dope",
                    t.id,
                )
            )
        return tuple(out)


# ----------------------------------------------------------------------------- weight-free


def backproject(
    depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N × 3) of valid depth pixels, and their flat pixel indices."""
    d = np.asarray(depth_m, float)
    H, W = d.shape
    vv, uu = np.mgrid[0:H:stride, 0:W:stride]
    z = d[vv, uu]
    ok = np.isfinite(z) & (z > 0)
    if mask is not None:
        ok &= mask[vv, uu]
    u, v, z = uu[ok].astype(float), vv[ok].astype(float), z[ok]
    Ki = np.linalg.inv(K)
    pts = np.stack([u, v, np.ones_like(u)], axis=1) @ Ki.T * z[:, None]
    return pts, (vv[ok] * W + uu[ok])


def red_mask(rgb: np.ndarray) -> np.ndarray:
    """Red pixels (HSV, red wraps at H = 180), opened with a 5 × 5 kernel."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2HSV)
    m = cv2.bitwise_or(
        cv2.inRange(hsv, (0, 120, 60), (10, 255, 255)),
        cv2.inRange(hsv, (170, 120, 60), (180, 255, 255)),
    )
    return np.asarray(cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))) > 0


def _up_in_camera(X_WC: np.ndarray | None) -> np.ndarray:
    # World z seen from the camera; without X_WC assume the camera looks straight down.
    return (
        np.array([0.0, 0.0, -1.0])
        if X_WC is None
        else np.asarray(X_WC, float)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    )


def _frame_from_up(up: np.ndarray) -> np.ndarray:
    """R_CO with object z along ``up`` and object x as close as possible to camera x."""
    z = up / np.linalg.norm(up)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _sphere_residual(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.linalg.norm(q - x[:3], axis=1) - x[3]


@dataclass(frozen=True)
class RedFruitDetector:
    """HSV segmentation + depth + spheroid fit, emitting DOPE-like keypoints of the CAD fruit.

    The direction of the fruit comes from a robust fit of a spheroid with the CAD's aspect
    (symmetry axis along the table normal) to the blob's depth points; its apparent size from
    the blob's area: the CAD model is placed along that ray at the distance where its rendered
    silhouette covers as many pixels as the blob. That is what DOPE + PnP does with a fruit of
    unknown size (right image, wrong scale), so the depth refinement downstream recovers the
    real size and distance. ``measured_size`` is the spheroid fit's own size estimate.
    """

    model: ObjectModel = field(default_factory=apple_model)
    kind: str = "apple"
    min_area_px: int = 300
    depth_gate_m: float = 0.05
    erode_px: int = 3

    def detect(self, rgb, depth_m, K, X_WC=None) -> tuple[KeypointDetection, ...]:
        from perception_worker.refine import silhouette_px

        mask = red_mask(rgb)
        shape = np.asarray(depth_m).shape[:2]
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            mask.astype(np.uint8), connectivity=8
        )
        R_CO = _frame_from_up(_up_in_camera(X_WC))
        cad = self.model.size
        a_cad, c_cad = 0.25 * (cad[0] + cad[1]), 0.5 * cad[2]
        k = a_cad / c_cad  # stretch of the vertical axis that turns the spheroid into a sphere
        out = []
        for lab in range(1, n):
            area = int(stats[lab, cv2.CC_STAT_AREA])
            if area < self.min_area_px:
                continue
            blob = (labels == lab).astype(np.uint8)
            if self.erode_px:
                blob = cv2.erode(blob, np.ones((2 * self.erode_px + 1,) * 2, np.uint8))
            pts, _ = backproject(depth_m, K, blob > 0)
            if len(pts) < 30:
                continue
            pts = pts[np.abs(pts[:, 2] - np.median(pts[:, 2])) < self.depth_gate_m]
            if len(pts) < 30:
                continue
            if len(pts) > 2000:  # a few thousand points pin a sphere; more only cost time
                pts = pts[np.linspace(0, len(pts) - 1, 2000).astype(int)]
            q = pts @ R_CO  # object-aligned axes (z up)
            q[:, 2] *= k
            # Algebraic sphere fit |q|² = 2 c·q + (r² − |c|²), then a robust geometric fit.
            A = np.column_stack([2 * q, np.ones(len(q))])
            sol, *_ = np.linalg.lstsq(A, (q**2).sum(axis=1), rcond=None)
            c0 = sol[:3]
            r0 = float(np.sqrt(max(sol[3] + c0 @ c0, 1e-8)))
            fit = least_squares(
                _sphere_residual, np.r_[c0, r0], args=(q,), loss="soft_l1", f_scale=0.003
            )
            c_q, r = fit.x[:3].copy(), float(fit.x[3])
            if not (np.all(np.isfinite(fit.x)) and 0.01 < r < 0.2):
                continue
            c_q[2] /= k
            center = R_CO @ c_q
            ray = center / np.linalg.norm(center)
            # Distance at which the CAD silhouette has the blob's area (area ∝ 1/z², twice).
            t = center * (a_cad / r)
            for _ in range(2):
                a_model = silhouette_px(self.model, R_CO, t, K, shape)
                if a_model == 0:
                    break
                t = t * np.sqrt(a_model / area)
            t = ray * np.linalg.norm(t)
            kp = project_cuboid(R_CO, t, cad, K)
            out.append(
                KeypointDetection(
                    self.kind,
                    kp,
                    np.ones(N_KEYPOINTS),
                    cad.copy(),
                    "hsv_spheroid",
                    None,
                    cad * (r / a_cad),
                )
            )
        return tuple(out)


@dataclass(frozen=True)
class BoxDetector:
    """Table-plane RANSAC + connected regions above it + table-aligned footprint, for boxes.

    The plane comes from Open3D's RANSAC on a subsampled cloud (normal turned toward the
    camera); pixels 1–30 cm above it (minus ``exclude``, e.g. the fruit's pixels) are split
    into connected image regions (as fast as DBSCAN on the cloud); each region's footprint must
    match the box's CAD size. A region that does not is split again in the table plane
    (``split_cell_m`` grid): seen obliquely, one box's side face joins the image region of a
    box a centimetre behind it, while on the table their footprints stay apart. What still does
    not match is dropped: no detection is better than a wrong box.
    """

    cad_size: np.ndarray = field(default_factory=lambda: BRICK_SIZE.copy())
    kind: str = "brick"
    plane_stride: int = 4
    plane_dist_m: float = 0.006
    plane_iterations: int = 200
    min_height_m: float = 0.01
    max_height_m: float = 0.30
    min_region_px: int = 150
    size_tolerance: float = 0.25  # relative
    split_cell_m: float = 0.003  # table-plane grid of the second split (finest)
    split_bridge_m: float = 0.030  # widest join of two box tops the second split breaks

    def detect(
        self, rgb, depth_m, K, X_WC=None, exclude: np.ndarray | None = None
    ) -> tuple[KeypointDetection, ...]:
        import open3d as o3d

        depth = np.asarray(depth_m, float)
        pts, _ = backproject(depth, K, None, self.plane_stride)
        if len(pts) < 100:
            return ()
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(0)  # Open3D's RANSAC is random: keep runs reproducible
        plane, _ = pc.segment_plane(self.plane_dist_m, 3, self.plane_iterations)
        n, d0 = np.asarray(plane[:3], float), float(plane[3])
        nn = float(np.linalg.norm(n))
        n, d0 = n / nn, d0 / nn
        if d0 < 0:  # orient the normal toward the camera (the origin is above the table)
            n, d0 = -n, -d0
        H, W = depth.shape
        vv, uu = np.mgrid[0:H, 0:W]
        rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1).astype(float) @ np.linalg.inv(K).T
        valid = np.isfinite(depth) & (depth > 0)
        P = rays * np.where(valid, depth, 0.0)[..., None]
        hgt = P @ n + d0
        above = valid & (hgt > self.min_height_m) & (hgt < self.max_height_m)
        if exclude is not None:
            above &= ~np.asarray(exclude, bool)
        above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(above, connectivity=8)
        R_CT = _frame_from_up(n)  # table frame axes in the camera frame
        origin = -d0 * n  # the foot of the camera centre on the plane
        out = []
        for lab in range(1, n_lab):
            if stats[lab, cv2.CC_STAT_AREA] < self.min_region_px:
                continue
            m = labels == lab
            local = (P[m] - origin) @ R_CT
            h = hgt[m]
            det = self._box(local, h, R_CT, origin, K)
            if det is not None:
                out.append(det)
                continue
            for part in self._split_in_plane(local[:, :2], h):
                if len(part) >= self.min_region_px and (
                    det := self._box(local[part], h[part], R_CT, origin, K)
                ):
                    out.append(det)
        return tuple(out)

    def _box(
        self,
        local: np.ndarray,
        hgt: np.ndarray,
        R_CT: np.ndarray,
        origin: np.ndarray,
        K: np.ndarray,
    ) -> KeypointDetection | None:
        """The box whose footprint the points (table frame, heights) are; None if no CAD match."""
        fp = fit_footprint(local[:, :2], hgt)
        if fp is None:
            return None
        model_xy = self.cad_size[:2]
        dims = fp.dims
        swap = abs(dims[0] - model_xy[1]) + abs(dims[1] - model_xy[0]) < abs(
            dims[0] - model_xy[0]
        ) + abs(dims[1] - model_xy[1])
        yaw = fp.yaw + (np.pi / 2 if swap else 0.0)
        dims_o = dims[::-1] if swap else dims
        size = np.array([dims_o[0], dims_o[1], fp.height])
        if np.any(np.abs(size / self.cad_size - 1) > self.size_tolerance):
            return None  # merged or partial region
        c, s = np.cos(yaw), np.sin(yaw)
        R_TO = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        R_CO = R_CT @ R_TO
        center = origin + R_CT @ np.array([fp.center_xy[0], fp.center_xy[1], fp.height / 2])
        kp = project_cuboid(R_CO, center, size, K)
        return KeypointDetection(
            self.kind, kp, np.ones(N_KEYPOINTS), self.cad_size.copy(), "plane_footprint", None, size
        )

    def _split_in_plane(self, xy: np.ndarray, hgt: np.ndarray) -> list[np.ndarray]:
        """Indices of the points of each box top in the region; fewer than two: no split.

        The table-plane occupancy of the points at the region's top height (side faces, lower,
        bridge neighbours) is eroded until bridges up to ``split_bridge_m`` wide break (boxes
        whose corners almost touch), leaving one core per box; each top point goes to the
        nearest core. The cells are coarse enough for several points each (15 per 3 mm cell at
        640 × 480), so a box top has no holes for the erosion to widen.
        """
        top = np.nonzero(top_face(hgt))[0]
        if len(top) < 2 * self.min_region_px:
            return []
        cell = self.split_cell_m
        for _ in range(3):  # coarser cells for a coarser image: ~8 points per occupied cell
            ij = np.floor((xy[top] - xy[top].min(axis=0)) / cell).astype(int)
            grid = np.zeros(tuple(ij.max(axis=0) + 1), np.uint8)
            grid[ij[:, 0], ij[:, 1]] = 1
            per_cell = len(top) / int(grid.sum())
            if per_cell >= 6.0:
                break
            cell *= float(np.sqrt(8.0 / per_cell))
        r = max(1, round(self.split_bridge_m / (2 * cell)))
        cores = cv2.erode(
            grid, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        )
        n, lab = cv2.connectedComponents(cores, connectivity=4)
        if n <= 2:
            return []
        # distance of every cell to each core; a point joins the core nearest its cell
        dist = np.stack(
            [
                cv2.distanceTransform((lab != k).astype(np.uint8), cv2.DIST_L2, 3)
                for k in range(1, n)
            ]
        )
        which = np.argmin(dist[:, ij[:, 0], ij[:, 1]], axis=0)
        return [top[which == k] for k in range(n - 1)]


@dataclass(frozen=True)
class WeightFreeDetector:
    """Red fruit first, then boxes among the remaining (non-red) points."""

    fruit: RedFruitDetector = field(default_factory=RedFruitDetector)
    box: BoxDetector = field(default_factory=BoxDetector)

    def detect(self, rgb, depth_m, K, X_WC=None) -> tuple[KeypointDetection, ...]:
        red = cv2.dilate(red_mask(rgb).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        return self.fruit.detect(rgb, depth_m, K, X_WC) + self.box.detect(
            rgb, depth_m, K, X_WC, exclude=red
        )

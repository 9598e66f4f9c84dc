"""Slider tracking for the pushing loop: the planar pose (x, y, θ) of a brick in the world.

The seed tracks the pushed juice brick with ViSP's depth model-based tracker and reduces it to
(x, y, yaw) on the table (reference/perception.md §4.3). Here, per frame:

- **marker** (when the box carries an ArUco/AprilTag and it is decoded): corners from
  ``cv2.aruco.ArucoDetector``, pose from ``solvePnP(SOLVEPNP_IPPE_SQUARE)``; the marker's
  yaw gives θ, and (x, y) comes from the ray through the marker centre cut with the plane of the
  top face (the slider's height is known), which removes the marker PnP's depth error;
- **depth footprint** otherwise: the depth pixels in a window around the previous pose whose
  world height is the box's known height, cut along depth steps and gated by the top face's
  colour (when an RGB image is given), the connected region overlapping the previous footprint,
  and a table-aligned rectangle fitted to it (``fit_footprint``); a side shortened by an
  occluder is completed from the known size. A rectangle's yaw is known only modulo π (π/2
  for a square footprint), so θ is unwrapped against the previous frame.

The table is the world plane z = 0 (the cell's calibration); the caller gives X_WC per frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from perception_worker.footprint import fit_footprint, top_face, wrap_half_turn


@dataclass(frozen=True)
class MarkerSpec:
    dictionary: int = cv2.aruco.DICT_4X4_50
    marker_id: int = 0
    length_m: float = 0.04  # black square side
    offset_xy: tuple[float, float] = (0.0, 0.0)  # marker centre in the box's top face, m


@dataclass(frozen=True)
class TrackerParams:
    roi_margin_m: float = 0.02  # search window beyond the previous footprint (per side)
    top_band_m: float = 0.008
    max_dim_error: float = 0.25  # relative; a worse footprint means occlusion or a lost box
    edge_jump_m: float = (
        0.004  # a depth step between neighbouring pixels larger than this is an edge
    )
    colour_tol: int = 60  # 8-bit levels per channel from the top face's median colour
    occlusion_tol_m: float = 0.003  # a side shorter than the box by more than this is partly hidden
    max_step_m: float = 0.05  # largest plausible motion between two frames
    min_points: int = 40


@dataclass(frozen=True, eq=False)
class SliderPose:
    success: bool
    reason: str
    x: float  # m, world
    y: float
    theta: float  # rad, unwrapped
    source: str  # "marker" | "depth" | ""
    n_points: int
    seconds: float

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])


def _unwrap(theta: float, prev: float, period: float) -> float:
    return float(theta + period * np.round((prev - theta) / period))


class SliderTracker:
    """Tracks one box of extents ``size`` (a, b, h) from an initial planar pose."""

    def __init__(
        self,
        size: np.ndarray,
        initial_pose: np.ndarray,
        *,
        marker: MarkerSpec | None = None,
        params: TrackerParams | None = None,
    ) -> None:
        self.size = np.asarray(size, float).reshape(3)
        self.pose = np.asarray(initial_pose, float).reshape(3).copy()
        self.marker = marker
        self.params = TrackerParams() if params is None else params
        self._square = abs(self.size[0] - self.size[1]) < 0.1 * max(self.size[0], self.size[1])
        if marker is not None:
            p = cv2.aruco.DetectorParameters()
            p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            self._aruco = cv2.aruco.ArucoDetector(
                cv2.aruco.getPredefinedDictionary(marker.dictionary), p
            )

    def update(
        self, depth_m: np.ndarray | None, rgb: np.ndarray | None, K: np.ndarray, X_WC: np.ndarray
    ) -> SliderPose:
        """One frame; on failure the pose is kept and ``success`` is False with the reason."""
        t0 = time.perf_counter()
        try:
            return self._update(depth_m, rgb, np.asarray(K, float), np.asarray(X_WC, float), t0)
        except (np.linalg.LinAlgError, ValueError, IndexError, cv2.error) as exc:  # malformed frame
            return self._result(False, f"bad frame: {type(exc).__name__}: {exc}", "", 0, t0)

    def _update(
        self,
        depth_m: np.ndarray | None,
        rgb: np.ndarray | None,
        K: np.ndarray,
        X_WC: np.ndarray,
        t0: float,
    ) -> SliderPose:
        if K.shape != (3, 3) or X_WC.shape != (4, 4):
            raise ValueError("K must be 3 × 3 and X_WC 4 × 4")
        reasons = []
        if self.marker is not None and rgb is not None:
            res = self._from_marker(np.asarray(rgb), K, X_WC)
            if isinstance(res, str):
                reasons.append(res)
            else:
                return self._accept(res, "marker", 4, t0)
        if depth_m is not None:
            res2 = self._from_depth(np.asarray(depth_m, float), rgb, K, X_WC)
            if isinstance(res2, str):
                reasons.append(res2)
            else:
                return self._accept(res2[0], "depth", res2[1], t0)
        else:
            reasons.append("no depth image")
        return self._result(False, "; ".join(reasons), "", 0, t0)

    def _accept(self, pose: np.ndarray, source: str, n: int, t0: float) -> SliderPose:
        if np.hypot(*(pose[:2] - self.pose[:2])) > self.params.max_step_m:
            jump = np.hypot(*(pose[:2] - self.pose[:2])) * 1000
            return self._result(False, f"{source}: jump of {jump:.0f} mm rejected", source, n, t0)
        self.pose = np.asarray(pose, float)
        return self._result(True, "ok", source, n, t0)

    def _result(self, ok: bool, reason: str, source: str, n: int, t0: float) -> SliderPose:
        x, y, th = (float(v) for v in self.pose)
        return SliderPose(ok, reason, x, y, th, source, n, time.perf_counter() - t0)

    # ------------------------------------------------------------------ depth footprint

    def _from_depth(
        self, depth: np.ndarray, rgb: np.ndarray | None, K: np.ndarray, X_WC: np.ndarray
    ) -> tuple[np.ndarray, int] | str:
        a, b, h = self.size
        x, y, th = self.pose
        r = 0.5 * np.hypot(a, b) + self.params.roi_margin_m
        # Window: the projection of a cylinder around the previous pose, table to top face.
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([x + r * np.cos(ang), y + r * np.sin(ang)], axis=1)
        pts_W = np.vstack([np.c_[ring, np.zeros(16)], np.c_[ring, np.full(16, h)]])
        X_CW = np.linalg.inv(X_WC)
        p_C = pts_W @ X_CW[:3, :3].T + X_CW[:3, 3]
        if np.any(p_C[:, 2] <= 0.01):
            return "depth: slider not in front of the camera"
        uv = (p_C @ K.T)[:, :2] / p_C[:, 2:3]
        H, W = depth.shape
        u0, v0 = np.floor(uv.min(axis=0)).astype(int)
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int)
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
        if u1 <= u0 or v1 <= v0:
            return "depth: slider out of view"
        z = depth[v0 : v1 + 1, u0 : u1 + 1]
        ok = np.isfinite(z) & (z > 0)
        if ok.sum() < self.params.min_points:
            return "depth: no valid depth around the slider"
        zc = np.where(ok, z, 0.0)
        Ki = np.linalg.inv(K)
        uu = np.arange(u0, u1 + 1, dtype=float)[None, :]
        vv = np.arange(v0, v1 + 1, dtype=float)[:, None]
        # Normalised rays K⁻¹ [u, v, 1] and their world heights, as 2-D arrays (no N × 3 copies).
        rx = Ki[0, 0] * uu + Ki[0, 1] * vv + Ki[0, 2]
        ry = Ki[1, 1] * vv + Ki[1, 0] * uu + Ki[1, 2]
        rz = Ki[2, 0] * uu + Ki[2, 1] * vv + Ki[2, 2]
        Rw, pw = X_WC[:3, :3], X_WC[:3, 3]
        zw = zc * (Rw[2, 0] * rx + Rw[2, 1] * ry + Rw[2, 2] * rz) + pw[2]
        band = ok & top_face(zw, self.params.top_band_m, h)
        # Depth steps separate the top face from whatever touches it in the image (the apple's
        # flank and other boxes cross the same height band): cut the band along them.
        jt = self.params.edge_jump_m
        step_u = np.abs(np.diff(zc, axis=1)) > jt
        step_v = np.abs(np.diff(zc, axis=0)) > jt
        cut = band.copy()
        cut[:, 1:] &= ~step_u
        cut[:, :-1] &= ~step_u
        cut[1:, :] &= ~step_v
        cut[:-1, :] &= ~step_v
        if band.sum() < self.params.min_points:
            return "depth: top face not found"
        # World x, y only where the height is right; then the connected top-face region that
        # overlaps the previous footprint the most.
        zb = zc[band]
        ray_b = np.stack([rx[band], ry[band], rz[band]], axis=1) * zb[:, None]
        q = ray_b @ Rw.T + pw
        c, s_ = np.cos(th), np.sin(th)
        dx, dy = q[:, 0] - x, q[:, 1] - y
        m = self.params.roi_margin_m
        lu, lv = c * dx + s_ * dy, -s_ * dx + c * dy
        in_prev_b = (np.abs(lu) < a / 2 + m) & (np.abs(lv) < b / 2 + m)
        if rgb is not None and np.ndim(rgb) == 3:
            # Appearance gate: the top face's colour, read in the middle of the previous footprint,
            # separates it from touching surfaces of another colour at the same height and depth
            # (the apple's flank right behind a brick's edge) and from mixed edge pixels. The gate
            # widens with the face's own colour spread (a print, a marker), down to none.
            col = np.asarray(rgb)[v0 : v1 + 1, u0 : u1 + 1][band].astype(np.float32)
            core = (np.abs(lu) < 0.3 * a) & (np.abs(lv) < 0.3 * b)
            if core.sum() >= 20:
                dist = np.max(np.abs(col - np.median(col[core], axis=0)), axis=1)
                tol = max(float(self.params.colour_tol), 1.5 * float(np.percentile(dist[core], 95)))
                same = dist <= tol
                in_prev_b &= same
                rr, cc = np.nonzero(band)
                cut[rr[~same], cc[~same]] = False
        n_lab, labels = cv2.connectedComponents(cut.astype(np.uint8), connectivity=4)
        lab_b = labels[band]
        overlap = np.bincount(lab_b[in_prev_b], minlength=n_lab)
        overlap[0] = 0
        best = int(np.argmax(overlap))
        # The pusher rod seen across the top face cuts it in pieces: keep every piece lying
        # mostly inside the previous footprint itself, not its search margin (a neighbour or an
        # occluder beside the face lies in the margin).
        sizes = np.bincount(lab_b, minlength=n_lab)
        in_box_b = in_prev_b & (np.abs(lu) < a / 2) & (np.abs(lv) < b / 2)
        inside = np.bincount(lab_b[in_box_b], minlength=n_lab)
        keep = inside >= 0.5 * np.maximum(sizes, 1)
        keep[best], keep[0] = True, False
        # The chosen region, grown back by the pixels the cut removed along its border.
        region = cv2.dilate(keep[labels].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        near = region[band] & in_prev_b
        if near.sum() < self.params.min_points:
            return "depth: top face not found"
        q = q[near]
        fp = fit_footprint(q[:, :2], q[:, 2], top_band_m=self.params.top_band_m, top_height_m=h)
        if fp is None:
            return "depth: top face not found"
        # Which side is a? Match the measured side lengths to (a, b).
        d = fp.dims
        swap = abs(d[0] - b) + abs(d[1] - a) < abs(d[0] - a) + abs(d[1] - b)
        dims = d[::-1] if swap else d
        if np.any(np.abs(dims / self.size[:2] - 1) > self.params.max_dim_error):
            return (
                f"depth: footprint {dims[0] * 1000:.0f} × {dims[1] * 1000:.0f} mm"
                " does not match the slider (occluded?)"
            )
        yaw = wrap_half_turn(fp.yaw + (np.pi / 2 if swap else 0.0))
        theta = _unwrap(yaw, th, np.pi / 2 if self._square else np.pi)
        center = fp.center_xy.copy()
        # A side hidden (by the pusher, a neighbour) shortens the top face: the box's known size
        # puts the centre half a side from the visible edge; the edge is the one that keeps the
        # centre nearest the previous pose (the slider moves millimetres per frame).
        for k in range(2):
            e = np.array([np.cos(yaw + k * np.pi / 2), np.sin(yaw + k * np.pi / 2)])
            short = self.size[k] - dims[k]
            if short > self.params.occlusion_tol_m:
                c_e = float(center @ e)
                cands = (c_e - dims[k] / 2 + self.size[k] / 2, c_e + dims[k] / 2 - self.size[k] / 2)
                prev_e = float(np.array([x, y]) @ e)
                best = min(cands, key=lambda v: abs(v - prev_e))
                center = center + (best - c_e) * e
        return np.array([center[0], center[1], theta]), fp.n_top

    # ------------------------------------------------------------------ marker

    def _from_marker(self, rgb: np.ndarray, K: np.ndarray, X_WC: np.ndarray) -> np.ndarray | str:
        assert self.marker is not None
        gray = (
            cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2GRAY)
            if rgb.ndim == 3
            else rgb
        )
        corners, ids, _ = self._aruco.detectMarkers(gray)
        if ids is None or self.marker.marker_id not in ids.ravel():
            return "marker: not detected"
        c = np.asarray(
            corners[int(np.flatnonzero(ids.ravel() == self.marker.marker_id)[0])], float
        ).reshape(4, 2)
        L = self.marker.length_m
        obj = np.array(
            [[-L / 2, L / 2, 0], [L / 2, L / 2, 0], [L / 2, -L / 2, 0], [-L / 2, -L / 2, 0]], float
        )
        ok, rvec, _ = cv2.solvePnP(obj, c, K, np.zeros(4), flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            return "marker: pose not solvable"
        R_CM, _ = cv2.Rodrigues(rvec)
        R_WM = X_WC[:3, :3] @ R_CM
        if R_WM[2, 2] < 0.8:  # the marker lies on the top face: its normal must point up
            return "marker: not on a horizontal face"
        yaw = float(np.arctan2(R_WM[1, 0], R_WM[0, 0]))
        # Centre: the ray through the marker's image centre (diagonals' intersection) ∩ top plane.
        p0, p1, p2, p3 = c
        A = np.column_stack([p2 - p0, p1 - p3])
        s = np.linalg.solve(A, p1 - p0)[0] if abs(np.linalg.det(A)) > 1e-9 else 0.5
        ctr = p0 + s * (p2 - p0)
        ray_W = X_WC[:3, :3] @ (np.linalg.inv(K) @ np.array([ctr[0], ctr[1], 1.0]))
        o = X_WC[:3, 3]
        if abs(ray_W[2]) < 1e-6:
            return "marker: viewing ray parallel to the table"
        lam = (self.size[2] - o[2]) / ray_W[2]
        m = o + lam * ray_W
        off = np.asarray(self.marker.offset_xy, float)
        cy, sy = np.cos(yaw), np.sin(yaw)
        xy = m[:2] - np.array([cy * off[0] - sy * off[1], sy * off[0] + cy * off[1]])
        return np.array([xy[0], xy[1], _unwrap(yaw, self.pose[2], 2 * np.pi)])


# ---------------------------------------------------------------------------------------------
# A track: one slider over a stream of stamped frames (loss, quality, re-acquisition)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TrackEstimate:
    """One frame's estimate of a tracked slider, stamped with the frame's capture time."""

    object_id: str
    success: bool
    lost: bool
    reason: str
    pose: np.ndarray  # (x, y, θ) in W; the last good pose when ``success`` is False
    capture_s: float  # the frame's capture stamp (cell clock)
    quality: float  # fraction of the expected top-face pixels the fit used (0 … 1)
    seconds: float  # tracker time on this frame
    source: str


class SliderTrack:
    """Tracks one slider (``object_id``) frame by frame with ``SliderTracker``.

    The track is *lost* after ``lost_after`` frames in a row without a fit (the pusher or a
    neighbour hides the top face, the slider left the window); ``reacquire`` restarts it from
    a scene estimate, taking the candidate of the same size nearest the last good pose."""

    def __init__(
        self,
        object_id: str,
        size: np.ndarray,
        initial_pose: np.ndarray,
        *,
        lost_after: int = 3,
        reacquire_gate_m: float = 0.06,
        params: TrackerParams | None = None,
    ) -> None:
        self.object_id = object_id
        self.size = np.asarray(size, float).reshape(3)
        self.lost_after = int(lost_after)
        self.reacquire_gate_m = float(reacquire_gate_m)
        self.params = params
        self.tracker = SliderTracker(self.size, initial_pose, params=params)
        self.failures = 0

    @property
    def lost(self) -> bool:
        return self.failures >= self.lost_after

    def update(
        self,
        depth_m: np.ndarray | None,
        rgb: np.ndarray | None,
        K: np.ndarray,
        X_WC: np.ndarray,
        capture_s: float,
    ) -> TrackEstimate:
        r = self.tracker.update(depth_m, rgb, K, X_WC)
        self.failures = 0 if r.success else self.failures + 1
        q = 0.0
        if r.success:
            q = min(1.0, r.n_points / max(self._expected_points(K, X_WC), 1.0))
        reason = r.reason
        if self.lost:
            reason = f"lost after {self.failures} frames without a fit: {r.reason}"
        return TrackEstimate(
            self.object_id, bool(r.success), self.lost, reason, r.pose, float(capture_s),
            float(q), r.seconds, r.source,
        )  # fmt: skip

    def _expected_points(self, K: np.ndarray, X_WC: np.ndarray) -> float:
        """Top-face pixels a fully visible slider gives at its distance (area / pixel area)."""
        p = np.array([self.tracker.pose[0], self.tracker.pose[1], self.size[2]])
        z = float(np.linalg.norm(p - np.asarray(X_WC, float)[:3, 3]))
        f = float(np.sqrt(K[0, 0] * K[1, 1]))
        return float(self.size[0] * self.size[1] * (f / max(z, 1e-3)) ** 2)

    def reacquire(self, candidates: list[tuple[np.ndarray, np.ndarray]]) -> bool:
        """Restart from the candidate (planar pose, size) of this slider's size nearest the last
        good pose, within the gate; False (still lost) when none fits."""
        last = self.tracker.pose
        best, best_d = None, self.reacquire_gate_m
        for pose, size in candidates:
            size = np.asarray(size, float).reshape(3)
            dims_ok = np.allclose(np.sort(size[:2]), np.sort(self.size[:2]), rtol=0.25)
            d = float(np.hypot(pose[0] - last[0], pose[1] - last[1]))
            if dims_ok and d <= best_d:
                best, best_d = np.asarray(pose, float), d
        if best is None:
            return False
        theta = _unwrap(float(best[2]), float(last[2]), np.pi)
        self.tracker = SliderTracker(
            self.size, np.array([best[0], best[1], theta]), params=self.params
        )
        self.failures = 0
        return True


def reacquire_from_frame(
    track: SliderTrack, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, X_WC: np.ndarray
) -> bool:
    """Restart a lost ``track`` from a scene estimate of this frame (weight-free detectors):
    the brick of its size nearest its last good pose (``SliderTrack.reacquire``)."""
    from perception_worker.scene_estimate import estimate_scene

    est = estimate_scene(rgb, depth_m, K, X_WC)
    cands = []
    for o in est.objects:
        if o.success and o.kind == "brick":
            X = np.asarray(o.X_WO, float)
            cands.append((np.array([X[0, 3], X[1, 3], np.arctan2(X[1, 0], X[0, 0])]), o.size))
    return track.reacquire(cands)

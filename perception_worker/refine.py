"""Depth-based pose refinement of seed 001 §2.2 (Costanzo et al., CoDIT 2023).

DOPE cannot see scale: a bigger apple further away gives the same image. The refinement moves
the CAD model along its viewing ray and scales it (equations 1–2),

    p' = p̂ − σ p̂/‖p̂‖,     d' = μ(σ) d_CAD,   μ(σ) = ‖p'‖/‖p̂‖ = 1 − σ/‖p̂‖,

keeping the orientation, until its virtual depth map matches the measured one. Because
p' + R(μ x) = μ (p̂ + R x), that family is a uniform scaling about the optical centre: the
silhouette never changes and the virtual z-depth is exactly μ·z₀, with z₀ the depth rendered
at σ = 0. The cost J(μ) = mean (d − μ z₀)² is then a parabola with minimum
μ* = Σ d z₀ / Σ z₀², which needs a single render ("closed_form"; made robust by starting from
the median of d/z₀ and trimming pixels whose residual exceeds ``trim_m`` — occluders in front,
background behind, flying pixels). The seed's own variant ("search") minimises J(σ) with a
bounded 1-D search, rendering the moved and scaled model at every evaluation, over the pixel
set of the σ = 0 render after a one-shot outlier pass (the authors used a RANSAC pass).

Rendering: Open3D's RaycastingScene holds the CAD mesh once, in its own frame; each render
casts only the rays of the object's region of interest, transformed into the object frame (for
a model scaled by μ at μ p̂, ray s·d hits it where the ray (s/μ)·d hits the unscaled model —
casting from R^T(−p')/μ along R^T d/μ gives s directly). Rays have a unit camera-z component,
so the hit distance is z-depth. Reference code bugs not repeated: z-depth, not range, is
compared; invalid (0/NaN) pixels are excluded; the search tolerance is 0.1 mm, not the
authors' ``tol=0.1`` (which, with bounds, is an absolute tolerance of 10 cm in σ).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import open3d as o3d
from scipy.optimize import minimize_scalar

Method = Literal["closed_form", "search"]


@dataclass(frozen=True)
class RefineParams:
    method: Method = "closed_form"
    sigma_bound: float = 0.8  # the seed's bounds: σ ∈ [−0.8 z, 0.8 z]
    search_xatol_m: float = 1e-4
    trim_m: float = 0.01  # residual beyond which a pixel is an outlier (occluder, background)
    trim_iters: int = 5
    min_pixels: int = 30  # rendered pixels with valid measured depth
    min_inlier_fraction: float = 0.25
    max_residual_m: float = 0.01  # RMS over inliers; the authors' test (MSE ≤ 0.1 m²) never fails
    mu_range: tuple[float, float] = (0.2, 1.8)
    # The model must explain this fraction of the measured depth relief over its inlier pixels
    # (R²); a model pushed onto a background surface fits its depth level but not its shape.
    min_explained: float = 0.7
    min_relief_m: float = 0.002  # below this depth spread the shape test cannot judge
    roi_margin_px: int = 2
    max_rays: int = 4000  # ROI subsampled to about this many rays (μ* is a mean over them)


DEFAULT_REFINE = RefineParams()


@dataclass(frozen=True, eq=False)
class RefinedPose:
    success: bool
    reason: str
    R_CO: np.ndarray  # unchanged orientation
    t_CO: np.ndarray  # refined position p' (m); the input position when not successful
    t_CO_initial: np.ndarray
    sigma: float  # shift toward the camera along the ray (m), eq. 1
    mu: float  # scale factor, eq. 2
    size: np.ndarray  # estimated real dimensions μ d_CAD (m)
    size_cad: np.ndarray
    residual_m: float  # RMS of d − μ z₀ over inlier pixels
    n_pixels: int  # rendered pixels with valid measured depth
    n_inliers: int
    renders: int
    method: str
    seconds: float


MeshLike = Any  # o3d.geometry.TriangleMesh | o3d.t.geometry.TriangleMesh | (vertices, faces)


def mesh_arrays(mesh: MeshLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices V × 3 float, faces F × 3 int) from an Open3D mesh or a (V, F) pair."""
    if isinstance(mesh, o3d.geometry.TriangleMesh):
        return np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)
    if isinstance(mesh, o3d.t.geometry.TriangleMesh):
        return mesh.vertex.positions.numpy().astype(float), mesh.triangle.indices.numpy().astype(
            np.int64
        )
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):  # ObjectModel, SceneObject
        return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    v, f = mesh
    return np.asarray(v, float), np.asarray(f, np.int64)


class _SceneCache:
    """RaycastingScenes of CAD meshes in their own frames (the BVH is built once per mesh)."""

    def __init__(self, capacity: int = 16) -> None:
        self._d: OrderedDict[tuple, o3d.t.geometry.RaycastingScene] = OrderedDict()
        self._cap = capacity

    def get(self, V: np.ndarray, F: np.ndarray) -> o3d.t.geometry.RaycastingScene:
        V32 = np.ascontiguousarray(V, np.float32)
        F32 = np.ascontiguousarray(F, np.uint32)
        key = (V32.shape, F32.shape, hash(V32.tobytes()), hash(F32.tobytes()))
        sc = self._d.get(key)
        if sc is None:
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(V32, F32)  # type: ignore[call-overload]
            self._d[key] = sc
            if len(self._d) > self._cap:
                self._d.popitem(last=False)
        else:
            self._d.move_to_end(key)
        return sc


_CACHE = _SceneCache()


@dataclass(frozen=True, eq=False)
class _Roi:
    rows: np.ndarray  # pixel indices of the rays
    cols: np.ndarray
    dirs_C: np.ndarray  # N × 3, unit z component


def _roi(
    V: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    margin: int,
    max_rays: int,
) -> _Roi | str:
    p = V @ R.T + t
    if np.any(p[:, 2] <= 1e-4):
        return "object crosses the camera plane"
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    H, W = shape
    u0, u1 = int(np.floor(uv[:, 0].min())) - margin, int(np.ceil(uv[:, 0].max())) + margin
    v0, v1 = int(np.floor(uv[:, 1].min())) - margin, int(np.ceil(uv[:, 1].max())) + margin
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
    if u1 < u0 or v1 < v0:
        return "object out of view"
    step = max(1, int(np.ceil(np.sqrt((u1 - u0 + 1) * (v1 - v0 + 1) / max(max_rays, 1)))))
    vv, uu = np.mgrid[v0 : v1 + 1 : step, u0 : u1 + 1 : step]
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1).astype(float)
    d = pix @ np.linalg.inv(K).T
    return _Roi(vv.ravel(), uu.ravel(), d / d[:, 2:3])


def _render(
    scene: o3d.t.geometry.RaycastingScene, roi: _Roi, R: np.ndarray, p: np.ndarray, mu: float
) -> np.ndarray:
    """z-depth along the ROI rays of the model scaled by μ and placed at p (inf = miss)."""
    o = (R.T @ (-p)) / mu
    d = roi.dirs_C @ R / mu  # rows: R^T d / μ
    rays = np.empty((len(d), 6), np.float32)
    rays[:, :3] = o
    rays[:, 3:] = d
    ans = scene.cast_rays(o3d.core.Tensor(rays), nthreads=0)  # type: ignore[call-overload]
    return ans["t_hit"].numpy().astype(float)


def silhouette_px(
    mesh: MeshLike, R_CO: np.ndarray, t_CO: np.ndarray, K: np.ndarray, shape: tuple[int, int]
) -> int:
    """Number of image pixels the mesh covers at pose (R_CO, t_CO) (0 if out of view)."""
    V, F = mesh_arrays(mesh)
    R, t = np.asarray(R_CO, float), np.asarray(t_CO, float).reshape(3)
    roi = _roi(V, R, t, np.asarray(K, float), shape, 1, 1 << 30)
    if isinstance(roi, str):
        return 0
    return int(np.isfinite(_render(_CACHE.get(V, F), roi, R, t, 1.0)).sum())


def _robust_mu(d: np.ndarray, z0: np.ndarray, trim: float, iters: int) -> tuple[float, np.ndarray]:
    """Trimmed least squares for d ≈ μ z₀, started from the median ratio."""
    mu = float(np.median(d / z0))
    inl = np.abs(d - mu * z0) < trim
    for _ in range(iters):
        if inl.sum() < 3:
            break
        mu = float(np.dot(d[inl], z0[inl]) / np.dot(z0[inl], z0[inl]))
        new = np.abs(d - mu * z0) < trim
        if np.array_equal(new, inl):
            break
        inl = new
    return mu, inl


def refine_pose(
    depth_m: np.ndarray,
    K: np.ndarray,
    R_CO: np.ndarray,
    t_CO: np.ndarray,
    mesh: MeshLike,
    params: RefineParams | None = None,
) -> RefinedPose:
    """Refine a DOPE pose (camera frame) against a measured depth map; never raises on bad data.

    ``depth_m``: H × W metres, 0 or NaN where invalid, aligned to the colour camera of ``K``.
    ``mesh``: the CAD model in its object frame (Open3D mesh or (vertices, faces)).
    """
    t_start = time.perf_counter()
    params = DEFAULT_REFINE if params is None else params
    R = np.asarray(R_CO, float).reshape(3, 3)
    t0 = np.asarray(t_CO, float).reshape(3)
    V, F = mesh_arrays(mesh)
    size_cad = np.ptp(V, axis=0) if len(V) else np.zeros(3)

    def out(
        ok: bool,
        reason: str,
        mu: float = 1.0,
        res: float = float("nan"),
        n: int = 0,
        ni: int = 0,
        renders: int = 0,
    ) -> RefinedPose:
        mu_ = mu if ok else 1.0
        return RefinedPose(
            ok,
            reason,
            R,
            mu_ * t0 if ok else t0.copy(),
            t0.copy(),
            float(np.linalg.norm(t0) * (1 - mu_)),
            mu_,
            mu_ * size_cad,
            size_cad,
            res,
            n,
            ni,
            renders,
            params.method,
            time.perf_counter() - t_start,
        )

    depth = np.asarray(depth_m, dtype=float)
    K = np.asarray(K, float)
    if (
        depth.ndim != 2
        or K.shape != (3, 3)
        or not np.all(np.isfinite(K))
        or abs(np.linalg.det(K)) < 1e-9
    ):
        return out(False, "depth must be H × W and K a finite, invertible 3 × 3 matrix")
    if len(V) < 4 or len(F) < 1:
        return out(False, "the CAD mesh has no triangles")
    if not (
        np.all(np.isfinite(R))
        and np.allclose(R @ R.T, np.eye(3), atol=1e-5)
        and np.all(np.isfinite(t0))
    ):
        return out(False, "the initial pose is not a finite rigid transform")
    if t0[2] <= 0:
        return out(False, "the initial pose is behind the camera")
    roi = _roi(V, R, t0, K, depth.shape, params.roi_margin_px, params.max_rays)
    if isinstance(roi, str):
        return out(False, roi)
    scene = _CACHE.get(V, F)
    z0_all = _render(scene, roi, R, t0, 1.0)
    drawn = np.isfinite(z0_all)
    d_all = depth[roi.rows, roi.cols]
    use = drawn & np.isfinite(d_all) & (d_all > 0)
    n = int(use.sum())
    if not drawn.any():
        return out(False, "object out of view", renders=1)
    if n < params.min_pixels:
        return out(
            False,
            f"only {n} pixels with valid depth on the object (need {params.min_pixels})",
            n=n,
            renders=1,
        )
    d, z0 = d_all[use], z0_all[use]
    mu, inl = _robust_mu(d, z0, params.trim_m, params.trim_iters)
    renders = 1
    if params.method == "search":
        # The seed's 1-D search over σ, a render per evaluation, on the pixels kept by a
        # one-shot outlier pass around the median ratio (stand-in for the authors' RANSAC).
        mu_med = float(np.median(d / z0))
        keep = np.flatnonzero(use)[np.abs(d - mu_med * z0) < params.trim_m]
        sub = _Roi(roi.rows[keep], roi.cols[keep], roi.dirs_C[keep])
        d_keep = depth[sub.rows, sub.cols]
        norm_p = float(np.linalg.norm(t0))
        count = [0]

        def cost(sigma: float) -> float:
            m = 1.0 - sigma / norm_p
            p_new = t0 - sigma * t0 / norm_p
            z = _render(scene, sub, R, p_new, m)
            count[0] += 1
            z = np.where(np.isfinite(z), z, 0.0)
            return float(np.mean((d_keep - z) ** 2))

        if len(keep) >= 3:
            b = params.sigma_bound * t0[2]
            res = minimize_scalar(
                cost, bounds=(-b, b), method="bounded", options={"xatol": params.search_xatol_m}
            )
            mu = 1.0 - float(res.x) / norm_p
            inl = np.abs(d - mu * z0) < params.trim_m
        renders += count[0]
    ni = int(inl.sum())
    resid = float(np.sqrt(np.mean((d[inl] - mu * z0[inl]) ** 2))) if ni else float("nan")
    lo, hi = params.mu_range
    if ni < params.min_inlier_fraction * n or ni < 3:
        return out(
            False,
            f"only {ni} of {n} pixels agree with the model (occluded or wrong pose)",
            mu,
            resid,
            n,
            ni,
            renders,
        )
    if not lo <= mu <= hi:
        return out(False, f"scale μ = {mu:.3f} outside [{lo}, {hi}]", mu, resid, n, ni, renders)
    if ni >= 3:
        dd = d[inl]
        spread = float(np.sum((dd - dd.mean()) ** 2))
        if spread > ni * params.min_relief_m**2:
            explained = 1.0 - float(np.sum((dd - mu * z0[inl]) ** 2)) / spread
            if explained < params.min_explained:
                return out(
                    False,
                    f"the model explains only {explained:.0%} of the depth relief"
                    " (wrong object or place)",
                    mu,
                    resid,
                    n,
                    ni,
                    renders,
                )
    if not resid <= params.max_residual_m:
        return out(
            False,
            f"depth residual {resid * 1000:.1f} mm above {params.max_residual_m * 1000:.1f} mm",
            mu,
            resid,
            n,
            ni,
            renders,
        )
    return out(True, "ok", mu, resid, n, ni, renders)

"""Grasp selection (seed 001, Section 4.1, after [10]): pre-grasp poses on a sphere.

Candidates put the gripper origin on a sphere of radius ``sphere_radius_m`` centred at the
refined fruit position, approach axis z_G through the centre, sampled over azimuth and
elevation (elevation π/2 = from straight above); the closing axis y_G is horizontal. Each
candidate is checked along its approach path (pre-grasp → grasp, fingers open) against the
table, the crate walls and every other object (boxes as oriented boxes, fruit as spheres fitted
to their estimated extents) by signed distances of the gripper's surface points.

Choice criterion (stated once, here): among the feasible candidates, the largest clearance,
counted only up to ``enough_clearance_m`` (beyond that more room buys nothing), then the one
closest to vertical (highest elevation), then the lowest azimuth index (deterministic).

The obstacle model (``Obstacle``, ``obstacles_from_scene``, ``signed_distance``) is the one place
the pick code turns a scene estimate into geometry; the push planner reuses it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from control_worker.grasp.gripper import GripperModel
from server.protocol import GraspCandidateMsg, GraspPlanMsg, Pose3D, SceneEstimateMsg

Array = NDArray[np.float64]
FRUIT_KINDS = frozenset({"apple"})

# ---------------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------------


def X_from_pose3d(p: Pose3D) -> Array:
    """The 4×4 homogeneous transform of a wire pose (quaternion w, x, y, z)."""
    X = np.eye(4)
    X[:3, :3] = Rotation.from_quat(p.q_wxyz, scalar_first=True).as_matrix()
    X[:3, 3] = p.p
    return X


def pose3d_from_X(X: Array) -> Pose3D:
    """The wire pose (position, quaternion w, x, y, z) of a 4×4 homogeneous transform."""
    q = Rotation.from_matrix(X[:3, :3]).as_quat(scalar_first=True)
    return Pose3D(p=[float(v) for v in X[:3, 3]], q_wxyz=[float(v) for v in q])


def yaw_of(X: Array) -> float:
    """Rotation about world z of a body resting on the table."""
    return float(np.arctan2(X[1, 0], X[0, 0]))


# ---------------------------------------------------------------------------------------------
# Obstacles and signed distances
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Obstacle:
    """One piece of the scene's collision geometry.

    ``box``: oriented box with centre/orientation X_WO and half extents; ``sphere``: centre
    X_WO[:3, 3], radius ``half[0]``; ``table``: the half space z ≤ 0.
    """

    id: str
    shape: Literal["box", "sphere", "table"]
    X_WO: Array = field(default_factory=lambda: np.eye(4))
    half: Array = field(default_factory=lambda: np.zeros(3))


def signed_distance(ob: Obstacle, p_W: Array) -> Array:
    """Signed distance (m, negative inside) of points (N, 3) to the obstacle."""
    p = np.atleast_2d(p_W)
    if ob.shape == "table":
        return p[:, 2].copy()
    c = ob.X_WO[:3, 3]
    if ob.shape == "sphere":
        return np.linalg.norm(p - c, axis=1) - ob.half[0]
    q = (p - c) @ ob.X_WO[:3, :3]
    d = np.abs(q) - ob.half
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
    return outside + np.minimum(d.max(axis=1), 0.0)


@dataclass(frozen=True)
class SceneGeometry:
    """Obstacles of a scene estimate, with the fruit's fitted centre and size by id."""

    obstacles: tuple[Obstacle, ...]
    kinds: dict[str, str]
    X_WO: dict[str, Array]
    size: dict[str, Array]

    def without(self, *ids: str) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.obstacles if o.id.split("#")[0] not in ids)

    def moved(self, obj_id: str, X_WO: Array) -> SceneGeometry:
        """The same scene with one box or fruit moved to X_WO."""
        obs = tuple(replace(o, X_WO=X_WO) if o.id == obj_id else o for o in self.obstacles)
        return replace(self, obstacles=obs, X_WO={**self.X_WO, obj_id: X_WO})


def obstacles_from_scene(scene: SceneEstimateMsg, crate_wall_m: float = 0.008) -> SceneGeometry:
    """Collision geometry of every successfully estimated object, plus the table."""
    obs: list[Obstacle] = [Obstacle("table", "table")]
    kinds: dict[str, str] = {}
    poses: dict[str, Array] = {}
    sizes: dict[str, Array] = {}
    for o in scene.objects:
        if not o.success:
            continue
        X = X_from_pose3d(o.X_WO)
        size = np.asarray(o.size_m, dtype=float)
        kinds[o.id], poses[o.id], sizes[o.id] = o.kind, X, size
        if o.kind in FRUIT_KINDS:
            # a sphere enclosing the fitted extents: conservative for a roughly round fruit
            obs.append(Obstacle(o.id, "sphere", X, np.array([size.max() / 2, 0, 0])))
        elif o.kind == "crate":
            obs.extend(_crate_walls(o.id, X, size, crate_wall_m))
        else:
            obs.append(Obstacle(o.id, "box", X, size / 2))
    return SceneGeometry(tuple(obs), kinds, poses, sizes)


def _crate_walls(cid: str, X: Array, size: Array, t: float) -> list[Obstacle]:
    """Four walls of an open crate whose box (frame at its centre) has the given extents."""
    walls = []
    L, W, H = size
    for k, (dx, dy, hx, hy) in enumerate(
        [
            ((L - t) / 2, 0, t / 2, W / 2),
            (-(L - t) / 2, 0, t / 2, W / 2),
            (0, (W - t) / 2, L / 2, t / 2),
            (0, -(W - t) / 2, L / 2, t / 2),
        ]
    ):
        Xw = X.copy()
        Xw[:3, 3] = X[:3, 3] + X[:3, :3] @ np.array([dx, dy, 0.0])
        walls.append(Obstacle(f"{cid}#wall{k}", "box", Xw, np.array([hx, hy, H / 2])))
    return walls


def clearance(points_W: Array, obstacles: Sequence[Obstacle]) -> tuple[float, dict[str, float]]:
    """Smallest signed distance of the points to any obstacle, and the smallest per obstacle id."""
    per: dict[str, float] = {}
    for ob in obstacles:
        name = ob.id.split("#")[0]
        d = float(signed_distance(ob, points_W).min())
        per[name] = min(per.get(name, np.inf), d)
    return (min(per.values()) if per else float("inf")), per


# ---------------------------------------------------------------------------------------------
# Grasp selection
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspParams:
    sphere_radius_m: float = 0.12  # pre-grasp distance from the fruit centre
    n_azimuth: int = 12
    elevations_rad: tuple[float, ...] = tuple(np.deg2rad([90.0, 75.0, 60.0, 45.0, 30.0]))
    n_path: int = 7  # poses checked along the approach (pre-grasp … grasp)
    min_clearance_m: float = 0.004  # a candidate needs this much room everywhere
    enough_clearance_m: float = 0.01  # clearance beyond this does not rank a candidate higher
    workspace_lo_W: tuple[float, float, float] = (-0.6, -0.6, 0.0)  # reachable TCP box
    workspace_hi_W: tuple[float, float, float] = (0.6, 0.6, 0.6)


@dataclass(frozen=True)
class GraspCandidate:
    X_WG: Array
    azimuth_rad: float
    elevation_rad: float
    feasible: bool
    clearance_m: float
    blocked_by: tuple[str, ...]
    reason: str
    per_object: dict[str, float] = field(
        default_factory=dict, compare=False
    )  # clearance to each obstacle

    def to_msg(self) -> GraspCandidateMsg:
        return GraspCandidateMsg(
            X_WG=pose3d_from_X(self.X_WG),
            azimuth_rad=self.azimuth_rad,
            elevation_rad=self.elevation_rad,
            feasible=self.feasible,
            clearance_m=float(self.clearance_m) if math.isfinite(self.clearance_m) else None,
            blocked_by=list(self.blocked_by),
            reason=self.reason,
        )


@dataclass(frozen=True)
class GraspSelection:
    target_id: str
    candidates: tuple[GraspCandidate, ...]
    chosen: int | None
    width_m: float | None
    success: bool
    reason: str

    @property
    def best(self) -> GraspCandidate | None:
        return None if self.chosen is None else self.candidates[self.chosen]

    @property
    def blockers(self) -> tuple[str, ...]:
        """Objects that block at least one candidate, most often first."""
        counts: dict[str, int] = {}
        for c in self.candidates:
            for b in c.blocked_by:
                counts[b] = counts.get(b, 0) + 1
        return tuple(sorted(counts, key=lambda k: -counts[k]))

    def to_msg(self) -> GraspPlanMsg:
        return GraspPlanMsg(
            target_id=self.target_id,
            candidates=[c.to_msg() for c in self.candidates],
            chosen=self.chosen,
            width_m=self.width_m,
            success=self.success,
            reason=self.reason,
        )


def candidate_frame(center_W: Array, azimuth: float, elevation: float, distance: float) -> Array:
    """X_WG with origin `distance` from the centre along (az, el), z_G pointing at the centre."""
    d = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    z = -d
    y = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])  # horizontal closing axis
    x = np.cross(y, z)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, y, z])
    X[:3, 3] = center_W + distance * d
    return X


def approach_points_W(
    gripper: GripperModel, X_WG_grasp: Array, opening: float, pre_distance: float, n_path: int
) -> Array:
    """Gripper surface points over the straight approach from the pre-grasp to the grasp pose."""
    pts_G = gripper.points_G(opening)
    R, p = X_WG_grasp[:3, :3], X_WG_grasp[:3, 3]
    z = R[:, 2]
    offsets = np.linspace(pre_distance, 0.0, max(2, n_path))
    return np.concatenate([pts_G @ R.T + (p - s * z) for s in offsets])


def select_grasp(
    geometry: SceneGeometry,
    target_id: str,
    gripper: GripperModel | None = None,
    params: GraspParams | None = None,
) -> GraspSelection:
    """Sample, check and choose a grasp of fruit `target_id` (see the module docstring)."""
    gripper = gripper or GripperModel()
    params = params or GraspParams()
    if target_id not in geometry.X_WO:
        return GraspSelection(
            target_id, (), None, None, False, f"target {target_id!r} is not in the scene estimate"
        )
    c = geometry.X_WO[target_id][:3, 3]
    size = geometry.size[target_id]
    lo, hi = np.asarray(params.workspace_lo_W), np.asarray(params.workspace_hi_W)
    if np.any(c < lo) or np.any(c > hi):
        return GraspSelection(
            target_id,
            (),
            None,
            None,
            False,
            f"target {target_id!r} at {np.round(c, 3).tolist()} m"
            " is outside the reachable workspace",
        )
    # fruit is nearly round: the width across the fingers is its largest horizontal extent
    width = float(max(size[0], size[1]))
    opening = gripper.opening_for(width)
    if opening > gripper.max_opening_m:
        return GraspSelection(
            target_id,
            (),
            None,
            width,
            False,
            f"target {target_id!r} is {width * 1e3:.0f} mm wide;"
            f" the gripper opens {gripper.max_opening_m * 1e3:.0f} mm",
        )
    obstacles = geometry.without(target_id)
    cands: list[GraspCandidate] = []
    for el in params.elevations_rad:
        for k in range(params.n_azimuth):
            az = 2 * np.pi * k / params.n_azimuth
            X_pre = candidate_frame(c, az, el, params.sphere_radius_m)
            X_grasp = X_pre.copy()
            X_grasp[:3, 3] = c
            pre_p = X_pre[:3, 3]
            if np.any(pre_p < lo) or np.any(pre_p > hi):
                cands.append(
                    GraspCandidate(
                        X_pre, az, float(el), False, -np.inf, (), "pre-grasp outside the workspace"
                    )
                )
                continue
            pts = approach_points_W(
                gripper, X_grasp, opening, params.sphere_radius_m, params.n_path
            )
            clr, per = clearance(pts, obstacles)
            blocked = tuple(sorted(k2 for k2, d in per.items() if d < params.min_clearance_m))
            ok = clr >= params.min_clearance_m
            reason = "" if ok else "collides with " + ", ".join(blocked)
            cands.append(GraspCandidate(X_pre, az, float(el), ok, clr, blocked, reason, per))
    feasible = [i for i, cd in enumerate(cands) if cd.feasible]
    if not feasible:
        blockers = sorted({b for cd in cands for b in cd.blocked_by})
        return GraspSelection(
            target_id,
            tuple(cands),
            None,
            width,
            False,
            "no collision-free grasp; blocked by "
            + (", ".join(blockers) if blockers else "the workspace"),
        )
    cap = params.enough_clearance_m
    best = max(
        feasible,
        key=lambda i: (round(min(cands[i].clearance_m, cap), 4), cands[i].elevation_rad, -i),
    )
    return GraspSelection(target_id, tuple(cands), best, width, True, "")


def reselect_with_moved(
    base: GraspSelection,
    geometry: SceneGeometry,
    moved_id: str,
    gripper: GripperModel | None = None,
    params: GraspParams | None = None,
) -> GraspSelection:
    """``select_grasp`` after one obstacle moved (``geometry`` has it at its new pose), reusing
    the clearances to every other obstacle from ``base``: only the moved one is re-checked,
    and only for candidates the others leave open. Same result, a fraction of the cost."""
    gripper = gripper or GripperModel()
    params = params or GraspParams()
    if base.width_m is None or not base.candidates:
        return base
    opening = gripper.opening_for(base.width_m)
    moved_obs = [o for o in geometry.obstacles if o.id.split("#")[0] == moved_id]
    # a candidate can only become feasible, or raise the best clearance, if the others leave it
    # more room than that; the rest keep their old clearance to the moved obstacle
    bar = min(params.min_clearance_m, max(c.clearance_m for c in base.candidates))
    out: list[GraspCandidate] = []
    for cd in base.candidates:
        others = {k: v for k, v in cd.per_object.items() if k != moved_id}
        if not cd.per_object:  # outside the workspace: unchanged
            out.append(cd)
            continue
        rest = min(others.values(), default=np.inf)
        if rest <= bar:
            d_m = cd.per_object.get(moved_id, np.inf)
        else:
            X_grasp = cd.X_WG.copy()
            X_grasp[:3, 3] = cd.X_WG[:3, 3] + params.sphere_radius_m * cd.X_WG[:3, 2]
            pts = approach_points_W(
                gripper, X_grasp, opening, params.sphere_radius_m, params.n_path
            )
            d_m, _ = clearance(pts, moved_obs)
        per = {**others, moved_id: d_m}
        clr = min(per.values())
        blocked = tuple(sorted(k for k, d in per.items() if d < params.min_clearance_m))
        ok = clr >= params.min_clearance_m
        out.append(
            replace(
                cd,
                feasible=ok,
                clearance_m=clr,
                blocked_by=blocked,
                reason="" if ok else "collides with " + ", ".join(blocked),
                per_object=per,
            )
        )
    feasible = [i for i, cd in enumerate(out) if cd.feasible]
    if not feasible:
        blockers = sorted({b for cd in out for b in cd.blocked_by})
        return GraspSelection(
            base.target_id,
            tuple(out),
            None,
            base.width_m,
            False,
            "no collision-free grasp; blocked by " + (", ".join(blockers) or "the workspace"),
        )
    cap = params.enough_clearance_m
    best = max(
        feasible, key=lambda i: (round(min(out[i].clearance_m, cap), 4), out[i].elevation_rad, -i)
    )
    return GraspSelection(base.target_id, tuple(out), best, base.width_m, True, "")


def pick_target(geometry: SceneGeometry, requested: str) -> str | None:
    """The fruit to pick: `requested`, or for 'auto' the first fruit in the estimate."""
    if requested != "auto":
        return requested if requested in geometry.kinds else None
    fruit = [k for k, v in geometry.kinds.items() if v in FRUIT_KINDS]
    return fruit[0] if fruit else None

"""Table-top scenes of the seed's setting: red apples, juice bricks, the table, a crate.

World frame W: z up, the table top is the plane z = 0. Each object's frame O sits at the
centre of its mesh's bounding box with z up, so ``X_WO[:3, 3]`` is the object's centre and
its height above the table is ``size[2] / 2``.

``random_pick_scene`` is the layout of section 6 of seed 001: one red apple at a fixed place,
three juice bricks whose 2-D positions are drawn from a Gaussian around the apple, inside a
0.30 m (x) × 0.24 m (y) rectangle centred on it, without collisions (enclosing circles
r_apple = 0.04 m, r_juice = 0.05 m, and — since the real apple can be larger than that
circle and a brick's corner sticks out of its circle — the true footprints too), with the
bricks' orientations kept fixed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from perception_worker.models import APPLE_CAD_SIZE, BRICK_SIZE, apple_mesh, box_mesh

Kind = Literal["apple", "brick", "crate"]

R_APPLE = 0.04  # m, seed section 6
R_JUICE = 0.05  # m
LAYOUT_RECT = (0.30, 0.24)  # m, x × y, centred on the apple
APPLE_SCALE_RANGE = (0.8, 1.25)  # real apple / CAD apple
BRICK_SIGMA = (0.07, 0.06)  # m, std of the brick positions around the apple (not in the seed)
TABLE_EXTENT = (1.2, 0.8)  # m

ALBEDO = {
    "apple": (0.72, 0.07, 0.06),
    "brick": (0.86, 0.84, 0.78),
    "crate": (0.50, 0.36, 0.22),
    "table": (0.55, 0.52, 0.48),
}


@dataclass(frozen=True)
class Marker:
    """A square ArUco/AprilTag marker on an object's top face, centred, aligned with O."""

    dictionary: int  # a cv2.aruco.DICT_* constant
    marker_id: int
    length_m: float


@dataclass(frozen=True, eq=False)
class SceneObject:
    id: str
    kind: Kind
    X_WO: np.ndarray  # 4 × 4
    size: np.ndarray  # (3,) AABB extents in O, m
    vertices: np.ndarray  # V × 3 in O, m
    faces: np.ndarray  # F × 3
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)
    marker: Marker | None = None

    def __post_init__(self) -> None:
        for name, dtype in (
            ("X_WO", float),
            ("size", float),
            ("vertices", float),
            ("faces", np.int64),
        ):
            a = np.array(getattr(self, name), dtype=dtype)
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        if self.X_WO.shape != (4, 4):
            raise ValueError(f"{self.id}: X_WO must be 4 × 4")

    def vertices_W(self) -> np.ndarray:
        return self.vertices @ self.X_WO[:3, :3].T + self.X_WO[:3, 3]

    def with_pose(self, X_WO: np.ndarray) -> SceneObject:
        return replace(self, X_WO=np.asarray(X_WO, float))


@dataclass(frozen=True, eq=False)
class Scene:
    objects: tuple[SceneObject, ...]
    table_extent: tuple[float, float] = TABLE_EXTENT  # the table is z = 0, centred at the origin
    crate: SceneObject | None = None
    ids: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        ids = tuple(o.id for o in self.objects)
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate object ids: {ids}")
        object.__setattr__(self, "ids", ids)

    def __getitem__(self, obj_id: str) -> SceneObject:
        for o in self.objects:
            if o.id == obj_id:
                return o
        raise KeyError(obj_id)

    def of_kind(self, kind: str) -> tuple[SceneObject, ...]:
        return tuple(o for o in self.objects if o.kind == kind)

    def with_pose(self, obj_id: str, X_WO: np.ndarray) -> Scene:
        """The same scene with one object moved (pushes change brick poses)."""
        self[obj_id]  # raises KeyError for an unknown id
        objs = tuple(o.with_pose(X_WO) if o.id == obj_id else o for o in self.objects)
        return replace(self, objects=objs)

    def bodies(self) -> tuple[SceneObject, ...]:
        """Everything to render besides the table (the objects, then the crate)."""
        return self.objects + ((self.crate,) if self.crate is not None else ())


def planar_pose(x: float, y: float, theta: float, z: float = 0.0) -> np.ndarray:
    """X_WO of a frame at (x, y, z) rotated by θ about world z."""
    c, s = np.cos(theta), np.sin(theta)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    X[:3, 3] = (x, y, z)
    return X


def make_apple(
    obj_id: str,
    xy: Sequence[float] | np.ndarray,
    scale: float | np.ndarray,
    yaw: float = 0.0,
    cad_size: np.ndarray = APPLE_CAD_SIZE,
) -> SceneObject:
    """A red apple = the CAD apple scaled by ``scale`` (a scalar, or per axis for an apple whose
    proportions differ from the CAD's), resting on the table."""
    v, f = apple_mesh(size=cad_size)
    scale = np.asarray(scale, float)
    size = np.asarray(cad_size, float) * scale
    return SceneObject(
        obj_id,
        "apple",
        planar_pose(xy[0], xy[1], yaw, size[2] / 2),
        size,
        v * scale,
        f,
        ALBEDO["apple"],
    )


def make_brick(
    obj_id: str,
    xy: Sequence[float] | np.ndarray,
    yaw: float = 0.0,
    size: np.ndarray = BRICK_SIZE,
    marker: Marker | None = None,
) -> SceneObject:
    """A brick of ``size`` resting on the table at ``xy`` with ``yaw``."""
    v, f = box_mesh(size)
    size = np.asarray(size, float)
    return SceneObject(
        obj_id,
        "brick",
        planar_pose(xy[0], xy[1], yaw, size[2] / 2),
        size,
        v,
        f,
        ALBEDO["brick"],
        marker,
    )


def make_crate(
    center_xy: Sequence[float] | np.ndarray,
    inner: tuple[float, float] = (0.42, 0.36),
    height: float = 0.06,
    wall: float = 0.012,
) -> SceneObject:
    """An open crate: four walls standing on the table around ``center_xy``."""
    W, L = inner
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    for cx, cy, sx, sy in (
        (0.0, (L + wall) / 2, W + 2 * wall, wall),
        (0.0, -(L + wall) / 2, W + 2 * wall, wall),
        ((W + wall) / 2, 0.0, wall, L),
        (-(W + wall) / 2, 0.0, wall, L),
    ):
        v, f = box_mesh(np.array([sx, sy, height]))
        faces.append(f + int(sum(len(x) for x in verts)))
        verts.append(v + [cx, cy, 0.0])
    v = np.vstack(verts)
    size = np.ptp(v, axis=0)
    return SceneObject(
        "crate",
        "crate",
        planar_pose(center_xy[0], center_xy[1], 0.0, height / 2),
        size,
        v,
        np.vstack(faces),
        ALBEDO["crate"],
    )


def _footprint_corners(xy: np.ndarray, yaw: float, size: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    hx, hy = size[0] / 2, size[1] / 2
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return local @ np.array([[c, s], [-s, c]]) + xy


def _rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals (4 × 2 corners each)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def _circle_rect_distance(c: np.ndarray, xy: np.ndarray, yaw: float, size: np.ndarray) -> float:
    cs, sn = np.cos(yaw), np.sin(yaw)
    d = np.array([[cs, sn], [-sn, cs]]) @ (c - xy)
    q = np.abs(d) - size[:2] / 2
    return float(np.linalg.norm(np.maximum(q, 0.0)) + min(max(q[0], q[1]), 0.0))


def random_pick_scene(
    rng: np.random.Generator,
    *,
    apple_xy: Sequence[float] | np.ndarray = (0.0, 0.0),
    apple_scale: float | None = None,
    n_bricks: int = 3,
    brick_yaws: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    brick_size: np.ndarray = BRICK_SIZE,
    sigma_xy: Sequence[float] | np.ndarray = BRICK_SIGMA,
    rect: Sequence[float] | np.ndarray = LAYOUT_RECT,
    crate: bool = False,
    shape_jitter: float = 0.0,
    max_tries: int = 10_000,
) -> Scene:
    """A random cluttered scene as in section 6 of seed 001 (apple fixed, bricks around it).

    ``apple_scale`` defaults to a uniform draw in [0.8, 1.25] of the CAD apple.
    ``shape_jitter`` > 0 also stretches each axis of the apple by a factor drawn uniformly in
    [1 − j, 1 + j], so the real apple is no longer an exactly scaled CAD apple.
    """
    if n_bricks < 0 or len(brick_yaws) < n_bricks:
        raise ValueError(f"need {n_bricks} brick yaws, got {len(brick_yaws)}")
    s = float(rng.uniform(*APPLE_SCALE_RANGE)) if apple_scale is None else float(apple_scale)
    a_xy = np.asarray(apple_xy, float)
    yaw = float(rng.uniform(-np.pi, np.pi))
    axes = s * (1.0 + rng.uniform(-shape_jitter, shape_jitter, 3)) if shape_jitter > 0 else s
    apple = make_apple("apple_0", a_xy, axes, yaw=yaw)
    r_apple = max(R_APPLE, 0.5 * max(apple.size[0], apple.size[1]))
    placed: list[tuple[np.ndarray, float]] = []
    tries = 0
    while len(placed) < n_bricks:
        tries += 1
        if tries > max_tries:
            raise RuntimeError(
                f"could not place {n_bricks} bricks without overlap in {max_tries} draws"
            )
        yaw = float(brick_yaws[len(placed)])
        xy = a_xy + rng.normal(0.0, 1.0, 2) * np.asarray(sigma_xy, float)
        if np.any(np.abs(xy - a_xy) > np.asarray(rect, float) / 2):
            continue
        if (
            np.linalg.norm(xy - a_xy) < R_APPLE + R_JUICE
            or _circle_rect_distance(a_xy, xy, yaw, brick_size) < r_apple
        ):
            continue
        corners = _footprint_corners(xy, yaw, brick_size)
        if any(
            np.linalg.norm(xy - q) < 2 * R_JUICE
            or _rects_overlap(corners, _footprint_corners(q, qy, brick_size))
            for q, qy in placed
        ):
            continue
        placed.append((xy, yaw))
    bricks = tuple(
        make_brick(f"brick_{i}", xy, yaw, brick_size) for i, (xy, yaw) in enumerate(placed)
    )
    return Scene((apple, *bricks), crate=make_crate(a_xy) if crate else None)

"""What the dashboard draws in 3D: the table and estimated objects, a plan, the live push, and
the meso-scale assembly (scaled up). Every function takes viser's ``SceneApi`` and wire
messages from ``server.protocol``; names are scene-tree paths so a redraw replaces a node.

Geometry helpers are pure (numpy) and tested on their own.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import viser

from server import protocol as P

# Colours (RGB) in one place.
FRUIT = (200, 40, 40)
FRUIT_SELECTED = (255, 215, 0)
BRICK = (150, 110, 80)
CRATE = (120, 120, 140)
OBSTACLE = (255, 140, 0)
FEASIBLE = (40, 190, 70)
BLOCKED = (220, 40, 40)
PUSHER = (255, 160, 0)
PREDICTED = (30, 120, 255)
BAND = (150, 150, 170)
BAND_FINAL = (90, 60, 200)  # where each Monte-Carlo run ends: the slider's footprint
GHOST = (30, 200, 255)
ESTIMATE = (255, 60, 200)
REFERENCE = (60, 220, 120)
TABLE = (235, 232, 225)
TRUTH = (0, 200, 200)  # the simulator's true footprints (optional overlay, sim cells only)

PUSHER_Z_M = 0.02  # height at which the pusher path is drawn above the table


@dataclass(frozen=True)
class SceneStyle:
    """Drawing parameters that are not colours."""

    camera_fov_rad: float = math.radians(60.0)  # vertical FoV when the cell does not say
    camera_aspect: float = 4.0 / 3.0
    table_margin_m: float = 0.15
    table_min_m: float = 0.6
    meso_scale: float = 100.0  # meso parts are ~2 mm: drawn 100x larger beside the table
    # Shadow maps of the default lights: off, because a browser without a GPU renders WebGL in
    # software on the page's main thread, and a shadowed frame there delays the E-STOP's click
    # by seconds on a loaded machine (`pushpick bench estop-browser --shadows`).
    shadows: bool = False


def wxyz_from_theta(theta: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``theta`` about world z."""
    return (math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0))


def yaw_of(q_wxyz: Sequence[float]) -> float:
    """Rotation about z of a quaternion (w, x, y, z): the planar heading of an object."""
    w, x, y, z = q_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def table_extent(
    objects: Sequence[P.ObjectEstimateMsg], margin: float, minimum: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """(centre xy, size xy) of a table rectangle that holds every object with ``margin``."""
    if not objects:
        return (0.0, 0.0), (minimum, minimum)
    pts = np.array([o.X_WO.p[:2] for o in objects])
    half = np.array([max(o.size_m[:2]) / 2.0 for o in objects])
    lo = (pts - half[:, None]).min(axis=0) - margin
    hi = (pts + half[:, None]).max(axis=0) + margin
    size = np.maximum(hi - lo, minimum)
    c = (lo + hi) / 2.0
    return (float(c[0]), float(c[1])), (float(size[0]), float(size[1]))


def camera_for(
    center: tuple[float, float], size: tuple[float, float]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of a viewer camera that frames a table of ``size`` at ``center``:
    from the front (−y), above, slightly to the right."""
    d = max(size)
    cx, cy = center
    return (cx + 0.2 * d, cy - 1.1 * d, 0.95 * d), (cx, cy, 0.0)


def rot_wxyz(q: Sequence[float]) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def depth_to_points(
    depth_m: np.ndarray,
    K: np.ndarray,
    X_WC: P.Pose3D,
    stride: int = 4,
    rgb: np.ndarray | None = None,
    max_depth_m: float = 5.0,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Back-project every ``stride``-th pixel of a depth image (OpenCV camera frame C, metres)
    into the world: (N, 3) points p_W and their (N, 3) uint8 colours (None without ``rgb``).
    Pixels without a valid depth are dropped."""
    d = depth_m[::stride, ::stride].astype(float)
    v, u = np.mgrid[0 : depth_m.shape[0] : stride, 0 : depth_m.shape[1] : stride]
    ok = np.isfinite(d) & (d > 0) & (d < max_depth_m)
    z = d[ok]
    x = (u[ok] - K[0, 2]) * z / K[0, 0]
    y = (v[ok] - K[1, 2]) * z / K[1, 1]
    p_C = np.column_stack([x, y, z])
    p_W = p_C @ rot_wxyz(X_WC.q_wxyz).T + np.asarray(X_WC.p, float)
    cols = rgb[::stride, ::stride][ok].astype(np.uint8) if rgb is not None else None
    return p_W, cols


def fov_from_K(K: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """(vertical field of view in rad, aspect) of a pinhole camera."""
    return 2.0 * math.atan2(height / 2.0, float(K[1, 1])), width / float(height)


def polyline_3d(xy: Sequence[Sequence[float]], z: float) -> np.ndarray:
    """(N, 3) points at height ``z`` from planar (x, y) points."""
    a = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.column_stack([a, np.full(len(a), z)])


def segments(points: np.ndarray) -> np.ndarray:
    """(N-1, 2, 3) consecutive segments of an (N, 3) polyline."""
    return np.stack([points[:-1], points[1:]], axis=1)


def footprint_segments(
    poses: Sequence[tuple[float, float, float]], size_xy: Sequence[float], z: float
) -> np.ndarray:
    """(4N, 2, 3) outline segments of a slider's rectangular footprint (``size_xy`` along its
    own x and y axes) at each planar pose (x, y, θ) in W, drawn at height ``z``."""
    hx, hy = float(size_xy[0]) / 2.0, float(size_xy[1]) / 2.0
    corners_S = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    out = np.empty((4 * len(poses), 2, 3))
    for k, (x, y, th) in enumerate(poses):
        c, s = math.cos(th), math.sin(th)
        p_W = corners_S @ np.array([[c, s], [-s, c]]) + (x, y)
        pts = polyline_3d(p_W, z)
        out[4 * k : 4 * k + 4] = np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)
    return out


def v3(a: Sequence[float]) -> tuple[float, float, float]:
    """A 3-tuple of floats, as viser takes positions."""
    return (float(a[0]), float(a[1]), float(a[2]))


def q4(a: Sequence[float]) -> tuple[float, float, float, float]:
    """A 4-tuple of floats, as viser takes quaternions (w, x, y, z)."""
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]))


def object_label(o: P.ObjectEstimateMsg) -> str:
    """The label of an estimated object: id, confidence and, if it failed, why."""
    return f"{o.id} {o.confidence:.2f}" + ("" if o.success else f" (failed: {o.reason})")


class SceneView:
    """The 3D scene of one dashboard (shared by every browser)."""

    def __init__(
        self,
        scene: viser.SceneApi,
        style: SceneStyle | None = None,
        on_object_click: Callable[[str, int], None] | None = None,
    ) -> None:
        self.scene = scene
        self.style = style or SceneStyle()
        self._on_click = on_object_click
        self._objects: dict[str, Any] = {}  # id -> handle
        self._kinds: dict[str, P.ObjectEstimateMsg] = {}
        self._selected: str | None = None
        self._scene_key: tuple = ()
        self._live: tuple[Any, ...] = ()
        self._live_size: tuple[float, float, float] | None = None
        scene.set_up_direction("+z")
        scene.configure_default_lights(True, cast_shadow=self.style.shadows)
        scene.add_grid(
            "/grid",
            width=2.0,
            height=2.0,
            cell_size=0.1,
            section_size=0.5,
            position=(0.0, 0.0, -0.002),
        )
        scene.add_frame("/world", axes_length=0.1, axes_radius=0.004)

    # -- perception ---------------------------------------------------------------------------
    def show_scene(self, est: P.SceneEstimateMsg) -> bool:
        """Draw the table, objects (with labels) and camera of ``est``; False if nothing changed."""
        key = tuple(
            (o.id, tuple(o.X_WO.p), tuple(o.X_WO.q_wxyz), o.confidence) for o in est.objects
        )
        if key == self._scene_key:
            return False
        self._scene_key = key
        st = self.style
        (cx, cy), (sx, sy) = table_extent(est.objects, st.table_margin_m, st.table_min_m)
        self.scene.add_box(
            "/table",
            color=TABLE,
            dimensions=(sx, sy, 0.01),
            position=(cx, cy, -0.005),
            receive_shadow=True,
            cast_shadow=False,
        )
        seen = set()
        for o in est.objects:
            seen.add(o.id)
            name = f"/objects/{o.id}"
            h: Any
            if o.kind == "apple":
                h = self.scene.add_icosphere(
                    name,
                    radius=max(o.size_m) / 2.0,
                    color=self._fruit_color(o.id),
                    subdivisions=3,
                    position=v3(o.X_WO.p),
                    wxyz=q4(o.X_WO.q_wxyz),
                )
                if self._on_click is not None:
                    h.on_click(self._clicked(o.id))
            else:
                h = self.scene.add_box(
                    name,
                    color=BRICK if o.kind == "brick" else CRATE,
                    dimensions=v3(o.size_m),
                    position=v3(o.X_WO.p),
                    wxyz=q4(o.X_WO.q_wxyz),
                    opacity=None if o.success else 0.5,
                )
            self.scene.add_label(
                f"{name}/label",
                object_label(o),
                position=(0.0, 0.0, o.size_m[2] / 2.0 + 0.03),
                anchor="bottom-center",
                font_screen_scale=0.8,
            )
            self._objects[o.id] = h
            self._kinds[o.id] = o
        for gone in set(self._objects) - seen:
            self.scene.remove_by_name(f"/objects/{gone}")
            self._objects.pop(gone)
            self._kinds.pop(gone)
        if est.X_WC is not None:
            self.scene.add_camera_frustum(
                "/camera",
                fov=st.camera_fov_rad,
                aspect=st.camera_aspect,
                scale=0.05,
                color=(110, 110, 120),
                position=v3(est.X_WC.p),
                wxyz=q4(est.X_WC.q_wxyz),
                thickness=0.003,
            )
        return True

    def show_points(self, points_W: np.ndarray | None, colors: np.ndarray | None = None) -> None:
        """The depth point cloud in W (None hides it)."""
        if points_W is None or len(points_W) == 0:
            self.scene.remove_by_name("/depth")
            return
        self.scene.add_point_cloud(
            "/depth",
            points=points_W.astype(np.float32),
            colors=colors if colors is not None else (90, 90, 255),
            point_size=0.004,
        )

    def set_intrinsics(self, fov_rad: float, aspect: float) -> None:
        """Draw the frustum with the cell's real intrinsics from now on."""
        self.style = replace(self.style, camera_fov_rad=fov_rad, camera_aspect=aspect)
        self._scene_key = ()  # redraw with the new frustum

    def fruit_ids(self) -> list[str]:
        return sorted(i for i, o in self._kinds.items() if o.kind == "apple")

    def object(self, ident: str) -> P.ObjectEstimateMsg | None:
        return self._kinds.get(ident)

    def _fruit_color(self, ident: str) -> tuple[int, int, int]:
        return FRUIT_SELECTED if ident == self._selected else FRUIT

    def _clicked(self, ident: str) -> Callable[[viser.SceneNodePointerEvent], None]:
        def cb(ev: viser.SceneNodePointerEvent) -> None:
            assert self._on_click is not None
            self._on_click(ident, ev.client_id)  # enqueue only (viser's thread pool)

        return cb

    def select(self, ident: str | None) -> None:
        """Highlight fruit ``ident`` (None: no highlight)."""
        self._selected = ident
        for i, h in self._objects.items():
            if self._kinds[i].kind == "apple":
                h.color = self._fruit_color(i)

    @property
    def selected(self) -> str | None:
        return self._selected

    # -- plans ---------------------------------------------------------------------------------
    def clear_plan(self) -> None:
        self.scene.remove_by_name("/plan")

    def show_plan(self, plan: Any) -> None:
        """Draw a pick, push or assembly plan (the wire models of ``server.protocol``)."""
        self.clear_plan()
        if isinstance(plan, P.PickPlanMsg):
            self._grasps(plan.grasp)
            if plan.push is not None:
                self._push(plan.push)
        elif isinstance(plan, P.PushPlanMsg):
            self._push(plan)
        elif isinstance(plan, P.GraspPlanMsg):
            self._grasps(plan)

    def _grasps(self, g: P.GraspPlanMsg) -> None:
        target = self._kinds.get(g.target_id)
        if not g.candidates:
            return
        c_W = np.array(target.X_WO.p) if target else np.array(g.candidates[0].X_WG.p)
        pts = np.array([[c.X_WG.p, c_W] for c in g.candidates], dtype=float)
        cols = np.array(
            [[FEASIBLE if c.feasible else BLOCKED] * 2 for c in g.candidates], dtype=np.uint8
        )
        self.scene.add_line_segments("/plan/grasps", points=pts, colors=cols, thickness=0.002)
        for k, c in enumerate(g.candidates):
            self.scene.add_icosphere(
                f"/plan/grasp_tips/{k}",
                radius=0.004 if k != g.chosen else 0.012,
                color=FEASIBLE if c.feasible else BLOCKED,
                position=v3(c.X_WG.p),
            )

    def _push(self, push: P.PushPlanMsg) -> None:
        o = self._kinds.get(push.object_id)
        size = o.size_m if o else [0.08, 0.08, 0.05]
        z = size[2] / 2.0
        if o is not None:  # the obstacle chosen for pushing, outlined
            self.scene.add_box(
                "/plan/obstacle",
                color=OBSTACLE,
                dimensions=v3([s + 0.01 for s in size]),
                wireframe=True,
                position=v3(o.X_WO.p),
                wxyz=q4(o.X_WO.q_wxyz),
            )
        if len(push.pusher_path_W) >= 2:
            self.scene.add_spline_catmull_rom(
                "/plan/pusher_path",
                points=polyline_3d(push.pusher_path_W, PUSHER_Z_M),
                color=PUSHER,
                thickness=0.006,
            )
        if len(push.predicted) >= 2:
            self.scene.add_spline_catmull_rom(
                "/plan/predicted",
                points=polyline_3d([(p.x, p.y) for p in push.predicted], 0.003),
                color=PREDICTED,
                thickness=0.008,
            )
        if push.band is not None and push.band.trajectories:
            segs = [
                segments(polyline_3d([(p.x, p.y) for p in tr], 0.002))
                for tr in push.band.trajectories
                if len(tr) >= 2
            ]
            if segs:
                self.scene.add_line_segments(
                    "/plan/band", points=np.concatenate(segs), colors=BAND, thickness=0.0015
                )
            # The spread of the outcome: every run's final footprint, not only a percentage.
            finals = [(tr[-1].x, tr[-1].y, tr[-1].theta) for tr in push.band.trajectories if tr]
            if finals:
                self.scene.add_line_segments(
                    "/plan/band_finals",
                    points=footprint_segments(finals, push.size_m or size[:2], 0.004),
                    colors=BAND_FINAL,
                    thickness=0.0015,
                )
        t = push.target
        self.scene.add_box(
            "/plan/target",
            color=GHOST,
            dimensions=v3(size),
            opacity=0.35,
            position=(t.x, t.y, z),
            wxyz=wxyz_from_theta(t.theta),
            cast_shadow=False,
        )

    # -- live execution --------------------------------------------------------------------------
    def show_live(self, tel: P.TelemetryMsg, size_m: Sequence[float] | None) -> None:
        """The slider's estimated pose and its reference (from one telemetry period). The two
        boxes are created once per size and then only moved: re-creating nodes at the control
        rate would flood every browser."""
        size = v3(size_m) if size_m else (0.08, 0.08, 0.05)
        x, y, th = tel.x[:3]
        xr, yr, thr = tel.x_ref[:3]
        if self._live_size != size:
            self._live_size = size
            self._live = (
                self.scene.add_box(
                    "/live/estimate", color=ESTIMATE, dimensions=size, wireframe=True
                ),
                self.scene.add_box(
                    "/live/reference",
                    color=REFERENCE,
                    dimensions=size,
                    opacity=0.3,
                    cast_shadow=False,
                ),
            )
        for h, (px, py, pth) in zip(self._live, ((x, y, th), (xr, yr, thr)), strict=True):
            if px is None or py is None:
                continue  # not measured this period: the box stays where it was
            h.position = (px, py, size[2] / 2.0)
            # A push with a free heading has no θ reference: the box takes the estimate's.
            heading = pth if pth is not None else th
            h.wxyz = wxyz_from_theta(heading if heading is not None else 0.0)

    # -- the simulator's truth (optional overlay) ----------------------------------------------
    def show_truth(self, truth: P.SimTruthMsg | None) -> int:
        """Outline every object's true footprint (``sim/truth``) on the table, beside the
        estimated ones, and the pusher tip; None removes the overlay. Returns the outlines drawn."""
        if truth is None:
            self.scene.remove_by_name("/truth")
            return 0
        segs = []
        for oid, pose in sorted(truth.objects.items()):
            size = truth.sizes_m.get(oid)
            if size is None:
                continue
            segs.append(footprint_segments([(pose.x, pose.y, pose.theta)], size[:2], 0.003))
        if segs:
            self.scene.add_line_segments(
                "/truth/footprints", points=np.concatenate(segs), colors=TRUTH, thickness=0.002
            )
        else:
            self.scene.remove_by_name("/truth/footprints")
        if truth.p_WP is not None:
            self.scene.add_icosphere(
                "/truth/pusher",
                radius=0.006,
                color=TRUTH,
                position=(truth.p_WP[0], truth.p_WP[1], 0.005),
            )
        else:
            self.scene.remove_by_name("/truth/pusher")
        return len(segs)

    def clear_live(self) -> None:
        self.scene.remove_by_name("/live")
        self._live_size = None

    # -- meso-scale --------------------------------------------------------------------------------
    def show_meso(
        self, plan: dict[str, Any], step: int, origin: Sequence[float] = (0.0, -0.75, 0.0)
    ) -> int:
        """Peg, slot walls and probes of an assembly plan after ``step`` pushes (0: the start),
        drawn ``meso_scale`` times larger beside the table. Returns the number of pushes."""
        geo = meso_geometry(plan)
        s = self.style.meso_scale
        root = "/meso"
        self.scene.add_frame(root, show_axes=False, position=v3(origin))
        if len(geo.walls_m):
            self.scene.add_line_segments(
                f"{root}/slot",
                points=np.column_stack(
                    [geo.walls_m.reshape(-1, 2) * s, np.full(len(geo.walls_m) * 2, 0.01)]
                ).reshape(-1, 2, 3),
                colors=(70, 70, 80),
                thickness=0.006,
            )
        w, h = geo.part_m
        if geo.goal is not None:
            self.scene.add_box(
                f"{root}/goal",
                color=GHOST,
                dimensions=(w * s, h * s, 0.01),
                opacity=0.3,
                position=(geo.goal[0] * s, geo.goal[1] * s, 0.005),
                wxyz=wxyz_from_theta(geo.goal[2]),
                cast_shadow=False,
            )
        k = int(np.clip(step, 0, len(geo.poses) - 1)) if geo.poses else 0
        if geo.poses:
            x, y, th = geo.poses[k]
            self.scene.add_box(
                f"{root}/peg",
                color=(230, 190, 60),
                dimensions=(w * s, h * s, 0.02),
                position=(x * s, y * s, 0.01),
                wxyz=wxyz_from_theta(th),
            )
            path = np.array([[px * s, py * s, 0.021] for px, py, _ in geo.poses[: k + 1]])
            if len(path) >= 2:
                self.scene.add_line_segments(
                    f"{root}/path", points=segments(path), colors=PUSHER, thickness=0.003
                )
            else:
                self.scene.remove_by_name(f"{root}/path")
        self.scene.remove_by_name(f"{root}/probes")
        if 1 <= k <= len(geo.steps):
            st = geo.steps[k - 1]  # the push that led to pose k
            for j, ((x0, y0), (x1, y1)) in enumerate(
                zip(st.dtp_start_m, st.dtp_end_m, strict=True)
            ):
                self.scene.add_cylinder(
                    f"{root}/probes/dtp{j}",
                    radius=0.004,
                    height=0.05,
                    color=(60, 60, 60),
                    position=(x1 * s, y1 * s, 0.025),
                )
                self.scene.add_line_segments(
                    f"{root}/probes/dtp{j}_travel",
                    points=np.array([[[x0 * s, y0 * s, 0.025], [x1 * s, y1 * s, 0.025]]]),
                    colors=(60, 60, 60),
                    thickness=0.002,
                )
            if st.stp_m is not None:
                self.scene.add_cylinder(
                    f"{root}/probes/stp",
                    radius=0.004,
                    height=0.05,
                    color=(160, 40, 160),
                    position=(st.stp_m[0] * s, st.stp_m[1] * s, 0.025),
                )
        return len(geo.steps)

    def clear_meso(self) -> None:
        self.scene.remove_by_name("/meso")


@dataclass(frozen=True)
class MesoStep:
    """One push of an assembly plan, as drawn (SI, world frame of the meso task)."""

    primitive: str
    phase: str
    dtp_start_m: tuple[tuple[float, float], ...]  # dual-tip probe tips at the start of the push
    dtp_end_m: tuple[tuple[float, float], ...]  # … and at its end
    stp_m: tuple[float, float] | None  # the held single-tip probe, if any


@dataclass(frozen=True)
class MesoGeometry:
    part_m: tuple[float, float]  # extent along the part's x (width) and y (length) axes
    walls_m: np.ndarray  # (K, 2, 2) slot wall segments
    poses: tuple[tuple[float, float, float], ...]  # start, then the predicted X_WP after each push
    goal: tuple[float, float, float] | None
    steps: tuple[MesoStep, ...]


def _xyt(d: Any) -> tuple[float, float, float] | None:
    if not isinstance(d, dict):
        return None
    return float(d["x_m"]), float(d["y_m"]), float(d["theta_rad"])


def _pts(v: Any) -> tuple[tuple[float, float], ...]:
    return tuple((float(p[0]), float(p[1])) for p in (v or ()))


def meso_geometry(plan: dict[str, Any]) -> MesoGeometry:
    """The drawable geometry of the meso planner's ``MesoPlan.as_dict()`` (SI units)."""
    part = plan.get("part") or {}
    walls = np.array(
        ((plan.get("slot") or {}).get("walls_m")) or np.zeros((0, 2, 2)), dtype=float
    ).reshape(-1, 2, 2)
    steps, poses = [], []
    start = _xyt(plan.get("start_X_WP"))
    if start is not None:
        poses.append(start)
    for st in plan.get("steps") or ():
        pr = st.get("probes") or {}
        stp = pr.get("stp_m")
        steps.append(
            MesoStep(
                str(st.get("primitive", "")),
                str(st.get("phase", "")),
                _pts(pr.get("dtp_tips_start_m")),
                _pts(pr.get("dtp_tips_end_m")),
                None if stp is None else (float(stp[0]), float(stp[1])),
            )
        )
        pose = _xyt(st.get("predicted_X_WP"))
        if pose is not None:
            poses.append(pose)
    return MesoGeometry(
        (float(part.get("width_m", 0.0)), float(part.get("length_m", 0.0))),
        walls,
        tuple(poses),
        _xyt(plan.get("goal_X_WP")),
        tuple(steps),
    )

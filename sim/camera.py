"""A simulated RGB-D camera (RealSense D435-like) rendered with Open3D's RaycastingScene.

Rays go through OpenCV pixel centres (pixel (u, v) looks along K⁻¹ [u, v, 1]) with a unit
camera-z component, so ``t_hit`` is z-depth, as RealSense aligned depth is (Open3D's own
``create_rays_pinhole`` is half a pixel off; reference/perception.md §3.2). Colour: per-object
albedo with Lambert shading and Gaussian pixel noise; markers are painted on top faces.
Depth noise (``DepthNoise``): σ growing with z², flying pixels at depth edges, holes at
grazing incidence and at random, and the sensor's 1 mm quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.scene import ALBEDO, Scene, SceneObject

# D435 colour intrinsics at 640 × 480 used by the seed authors (reference/perception.md §2.2).
D435_K = np.array(
    [
        [610.59326171875, 0.0, 317.7075500488281],
        [0.0, 610.605712890625, 238.1421356201172],
        [0.0, 0.0, 1.0],
    ]
)
WIDTH, HEIGHT = 640, 480
# The cell's camera stream (``cell/camera``, the push loop's slider tracker) as a scale of the
# sensor: 320 × 240. At 192 × 144 the tracked position's p95 error was 2.0–2.3 mm, which made the
# straight push's sticking and sliding families trade places (docs/control.md); at 320 × 240 it
# is 0.5–0.7 mm, for about 6.6 ms of ray casting per frame instead of 2.7 ms.
STREAM_SCALE = 0.5


def _cast(
    meshes: list[tuple[np.ndarray, np.ndarray]], rays: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast ``rays`` (…, 6: origin, direction) at the triangle ``meshes`` (vertices, faces; the
    geometry id is the index in the list): hit distance, geometry id, primitive normal."""
    import open3d as o3d  # here: a second to import, and only ray casting needs it

    rc = o3d.t.geometry.RaycastingScene()
    for v, f in meshes:
        rc.add_triangles(v, f)  # type: ignore[call-overload]
    ans = rc.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))  # type: ignore[call-overload]
    t = ans["t_hit"].numpy()
    return t, ans["geometry_ids"].numpy().astype(np.int32), ans["primitive_normals"].numpy()


def look_at(
    eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (1.0, 0.0, 0.0)
) -> np.ndarray:
    """X_WC of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``.

    ``up`` is the world direction that should appear at the top of the image.
    """
    eye, target, up_ = np.asarray(eye, float), np.asarray(target, float), np.asarray(up, float)
    z = target - eye
    z /= np.linalg.norm(z)
    y = -(up_ - np.dot(up_, z) * z)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("up is parallel to the viewing direction")
    y /= np.linalg.norm(y)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    X[:3, 3] = eye
    return X


def wrist_pose(
    target: tuple[float, float, float] = (0.0, 0.0, 0.0), height: float = 0.50, back: float = 0.16
) -> np.ndarray:
    """The default observation pose: wrist camera 0.5 m above the table, tilted ~18° forward."""
    t = np.asarray(target, float)
    return look_at(t + np.array([-back, 0.0, height]), t)


@dataclass(frozen=True)
class DepthNoise:
    sigma_z2: float = 0.0035  # σ = sigma_z2 · z² (m⁻¹): ~0.9 mm at 0.5 m, like a D435 at 640 × 480
    hole_prob: float = 0.01  # random dropouts
    grazing_cos: float = 0.12  # no return when |cos(incidence)| is below this
    edge_jump_m: float = 0.015  # a depth step larger than this is an edge
    flying_prob: float = 0.5  # probability that an edge pixel is a flying pixel
    quantum_m: float = 0.001  # z16 at 1 mm per unit
    rgb_sigma: float = 2.5  # colour noise, in 8-bit levels

    @staticmethod
    def none() -> DepthNoise:
        return DepthNoise(0.0, 0.0, 0.0, 0.015, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame with its ground truth (poses, sizes, instance masks)."""

    rgb: np.ndarray  # H × W × 3 uint8
    depth_m: np.ndarray  # H × W float32, 0 = invalid
    K: np.ndarray
    X_WC: np.ndarray
    object_ids: tuple[str, ...]
    kinds: tuple[str, ...]
    X_WO: tuple[np.ndarray, ...]
    sizes: tuple[np.ndarray, ...]
    instance: np.ndarray  # H × W int16: index into object_ids, −1 = table/crate/background
    depth_true_m: np.ndarray  # noise-free z-depth, 0 where nothing is hit

    def index(self, obj_id: str) -> int:
        return self.object_ids.index(obj_id)

    def mask(self, obj_id: str) -> np.ndarray:
        return self.instance == self.index(obj_id)

    def X_CO(self, obj_id: str) -> np.ndarray:
        return np.linalg.inv(self.X_WC) @ self.X_WO[self.index(obj_id)]

    def truth(self) -> tuple:
        """Ground truth in the form the simulated DOPE detector takes."""
        from perception_worker.keypoints import TruthObject

        return tuple(
            TruthObject(i, k, self.X_CO(i), s, int(np.count_nonzero(self.instance == n)))
            for n, (i, k, s) in enumerate(zip(self.object_ids, self.kinds, self.sizes, strict=True))
        )


PUSHER_SIZE = (0.012, 0.012, 0.25)  # m: the pusher rod (x, y, height), dark steel
PUSHER_TIP_Z = 0.005  # m: the rod's tip above the table while pushing


def pusher_body(p_WP: tuple[float, float] | np.ndarray) -> SceneObject:
    """The pusher rod standing at ``p_WP`` (its tip 5 mm above the table), to render with the
    scene: a tracker sees it touching the pushed face and hiding part of the top."""
    from perception_worker.models import box_mesh
    from sim.scene import planar_pose

    size = np.asarray(PUSHER_SIZE, float)
    v, f = box_mesh(size)
    X = planar_pose(float(p_WP[0]), float(p_WP[1]), 0.0, PUSHER_TIP_Z + size[2] / 2)
    return SceneObject("pusher", "crate", X, size, v, f, (0.18, 0.18, 0.2))


def _marker_bitmap(obj: SceneObject) -> np.ndarray | None:
    if obj.marker is None:
        return None
    import cv2

    d = cv2.aruco.getPredefinedDictionary(obj.marker.dictionary)
    return cv2.aruco.generateImageMarker(d, obj.marker.marker_id, 240, borderBits=1)


_TABLE_FACES = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
_LIGHT = (np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])).astype(np.float32)


@dataclass(frozen=True, eq=False)
class _Background:
    """The bare table seen by one camera pose: ray hits, shading and noise-free colour."""

    key: tuple[bytes, tuple[float, ...]]
    table_v: np.ndarray
    t: np.ndarray
    gid: np.ndarray
    cos_in: np.ndarray
    shade: np.ndarray
    img: np.ndarray


class RgbdCamera:
    """A pinhole RGB-D camera; ``X_WC`` is settable (it rides on the wrist)."""

    def __init__(
        self,
        K: np.ndarray = D435_K,
        width: int = WIDTH,
        height: int = HEIGHT,
        X_WC: np.ndarray | None = None,
        noise: DepthNoise = DepthNoise(),
        z_max: float = 3.0,
    ) -> None:
        self.K = np.array(K, float)
        self.width, self.height = int(width), int(height)
        self.noise = noise
        self.z_max = float(z_max)
        self.X_WC = wrist_pose() if X_WC is None else X_WC
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)
        d = pix @ np.linalg.inv(self.K).T
        self._dirs_C = d / d[..., 2:3]  # unit camera-z component: t_hit is z-depth
        self._inv_norm = (1.0 / np.linalg.norm(self._dirs_C, axis=-1)).astype(np.float32)
        self._rays_key = b""
        self._rays = np.zeros((0, 6), np.float32)
        self._bg: _Background | None = None

    def _rays_W(self) -> np.ndarray:
        """World rays (H × W × 6, float32) of the current pose, cached while X_WC is unchanged."""
        key = self._X_WC.tobytes()
        if key != self._rays_key:
            R, p = self._X_WC[:3, :3], self._X_WC[:3, 3]
            dirs_W = self._dirs_C @ R.T
            self._rays = np.concatenate([np.broadcast_to(p, dirs_W.shape), dirs_W], axis=-1).astype(
                np.float32
            )
            self._rays_key = key
        return self._rays

    @property
    def X_WC(self) -> np.ndarray:
        return self._X_WC

    @X_WC.setter
    def X_WC(self, X: np.ndarray) -> None:
        X = np.array(X, float)
        if X.shape != (4, 4) or not np.allclose(X[:3, :3] @ X[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("X_WC must be a rigid 4 × 4 transform")
        self._X_WC = X

    @staticmethod
    def scaled(factor: float, **kw) -> RgbdCamera:
        """A smaller (or larger) image of the same field of view (fast tests)."""
        K = D435_K.copy()
        K[:2] *= factor
        return RgbdCamera(K, round(WIDTH * factor), round(HEIGHT * factor), **kw)

    def render(
        self,
        scene: Scene,
        rng: np.random.Generator | None = None,
        extra: tuple[SceneObject, ...] = (),
    ) -> Frame:
        """Render ``scene`` and the ``extra`` bodies (the pusher: no instance id); with ``rng``
        None the frame is noise-free.

        Only the rays that can hit a body are cast (the pixels inside the image boxes of the
        bodies' projected vertices); every other pixel sees the bare table, which is cast once
        per camera pose and table (``_background``). The frame equals a full cast."""
        bodies = scene.bodies() + tuple(extra)
        bg = self._background(scene.table_extent)
        meshes = [(bg.table_v, _TABLE_FACES)]
        meshes += [(b.vertices_W().astype(np.float32), b.faces.astype(np.uint32)) for b in bodies]
        p = self.X_WC[:3, 3]
        rays = self._rays_W()
        dirs_W = rays[..., 3:]
        idx = self._body_pixels(bodies)
        t_s, gid_s, n_s = _cast(meshes, rays.reshape(-1, 6)[idx])
        t = bg.t.copy()
        gid = bg.gid.copy()
        t.reshape(-1)[idx] = t_s
        gid.reshape(-1)[idx] = gid_s
        hit = np.isfinite(t) & (t < self.z_max)
        z_true = np.where(hit, t, 0.0).astype(np.float32)
        # Geometry 0 is the table, 1.. are bodies; only scene.objects get instance ids.
        instance = np.where(hit & (gid >= 1) & (gid <= len(scene.objects)), gid - 1, -1).astype(
            np.int16
        )

        # Colour: albedo × (ambient + Lambert) with the light above and behind the camera,
        # computed for the cast pixels; the others keep the bare table's.
        palette = np.array(
            [(0.0, 0.0, 0.0), ALBEDO["table"], *(b.albedo for b in bodies)], np.float32
        )
        hit_s = hit.reshape(-1)[idx]
        d_s = dirs_W.reshape(-1, 3)[idx]
        cos_s = np.abs(np.einsum("ij,ij->i", n_s, d_s)) * self._inv_norm.reshape(-1)[idx]
        shade_s = 0.35 + 0.65 * np.clip(np.abs(n_s @ _LIGHT), 0.0, 1.0)
        cos_in = bg.cos_in.copy()
        shade = bg.shade.copy()
        img = bg.img.copy()
        cos_in.reshape(-1)[idx] = np.where(hit_s, cos_s, 0.0)
        shade.reshape(-1)[idx] = np.where(hit_s, shade_s, 0.35)
        img.reshape(-1, 3)[idx] = (
            palette[np.where(hit_s, gid_s + 1, 0)] * shade.reshape(-1)[idx, None]
        )
        for k, b in enumerate(bodies):
            bmp = _marker_bitmap(b)
            if bmp is None:
                continue
            self._paint_marker(img, b, bmp, hit & (gid == k + 1), p, dirs_W, t, shade)
        rng_ = rng
        img *= 255.0
        if rng_ is not None and self.noise.rgb_sigma > 0:
            img += rng_.standard_normal(img.shape, dtype=np.float32) * np.float32(
                self.noise.rgb_sigma
            )
        rgb = np.clip(np.rint(img), 0, 255).astype(np.uint8)

        depth = z_true.copy() if rng_ is None else self._noisy_depth(z_true, cos_in, hit, rng_)
        return Frame(
            rgb,
            depth,
            self.K.copy(),
            self.X_WC.copy(),
            scene.ids,
            tuple(o.kind for o in scene.objects),
            tuple(o.X_WO.copy() for o in scene.objects),
            tuple(o.size.copy() for o in scene.objects),
            instance,
            z_true,
        )

    def _background(self, table_extent: tuple[float, float]) -> _Background:
        """The bare table as this camera sees it (cached for one pose and table)."""
        key = (self._X_WC.tobytes(), tuple(float(v) for v in table_extent))
        if self._bg is not None and self._bg.key == key:
            return self._bg
        tx, ty = key[1]
        corners = [[-tx / 2, -ty / 2], [tx / 2, -ty / 2], [tx / 2, ty / 2], [-tx / 2, ty / 2]]
        table_v = np.array([[x, y, 0.0] for x, y in corners], np.float32)
        rays = self._rays_W()
        t, gid, n_W = _cast([(table_v, _TABLE_FACES)], rays)
        hit = np.isfinite(t) & (t < self.z_max)
        cos_in = np.abs(np.einsum("ijk,ijk->ij", n_W, rays[..., 3:])) * self._inv_norm
        shade = 0.35 + 0.65 * np.clip(np.abs(n_W @ _LIGHT), 0.0, 1.0)
        albedo = np.where(hit[..., None], np.asarray(ALBEDO["table"], np.float32), 0.0)
        self._bg = _Background(
            key,
            table_v,
            t,
            gid,
            np.where(hit, cos_in, 0.0).astype(np.float32),
            np.where(hit, shade, 0.35).astype(np.float32),
            (albedo * np.where(hit, shade, 0.35)[..., None]).astype(np.float32),
        )
        return self._bg

    def _body_pixels(self, bodies: tuple[SceneObject, ...]) -> np.ndarray:
        """Flat indices of the pixels whose rays can hit a body: the union of each body's image
        box (its vertices projected, a pixel of margin); every pixel if a body reaches behind
        the camera (its projection is then not bounded by its vertices')."""
        H, W = self.height, self.width
        mask = np.zeros((H, W), bool)
        X_CW = np.linalg.inv(self._X_WC)
        for b in bodies:
            v_C = b.vertices_W() @ X_CW[:3, :3].T + X_CW[:3, 3]
            if v_C.shape[0] == 0:
                continue
            if np.min(v_C[:, 2]) <= 1e-3:
                return np.arange(H * W)
            uv = v_C[:, :2] / v_C[:, 2:3] @ self.K[:2, :2].T + self.K[:2, 2]
            u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
            u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
            mask[max(v0, 0) : min(v1, H), max(u0, 0) : min(u1, W)] = True
        return np.flatnonzero(mask)

    @staticmethod
    def _paint_marker(img, b: SceneObject, bmp, sel, p, dirs_W, t, shade) -> None:
        assert b.marker is not None
        L = b.marker.length_m
        X_OW = np.linalg.inv(b.X_WO)
        pts_W = p + dirs_W[sel] * t[sel, None]
        q = pts_W @ X_OW[:3, :3].T + X_OW[:3, 3]
        on_top = np.abs(q[:, 2] - b.size[2] / 2) < 1e-4
        # A white quiet zone of a quarter marker around the black border.
        quiet = on_top & (np.abs(q[:, 0]) < 0.75 * L) & (np.abs(q[:, 1]) < 0.75 * L)
        inside = on_top & (np.abs(q[:, 0]) < L / 2) & (np.abs(q[:, 1]) < L / 2)
        n = bmp.shape[0]
        col = np.clip(((q[:, 0] + L / 2) / L * n).astype(int), 0, n - 1)
        row = np.clip(((L / 2 - q[:, 1]) / L * n).astype(int), 0, n - 1)
        val = np.where(inside, bmp[row, col] / 255.0, 1.0)
        idx = np.flatnonzero(sel)
        rr, cc = np.unravel_index(idx[quiet], sel.shape)
        img[rr, cc] = (0.05 + 0.9 * val[quiet])[:, None] * shade[rr, cc, None]

    def _noisy_depth(
        self, z: np.ndarray, cos_in: np.ndarray, hit: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        nz = self.noise
        out = z.astype(np.float32)
        H, W = out.shape
        # Flying pixels: at a depth step, a pixel takes a value between the two surfaces
        # (its own and the 4-neighbour that differs most). Only pixels beside a step can be
        # one, so the neighbours are compared there alone.
        u = rng.random((3, H, W), dtype=np.float32)
        step_v = np.abs(np.diff(out, axis=0)) > nz.edge_jump_m
        step_u = np.abs(np.diff(out, axis=1)) > nz.edge_jump_m
        near = np.zeros((H, W), bool)
        near[1:] |= step_v
        near[:-1] |= step_v
        near[:, 1:] |= step_u
        near[:, :-1] |= step_u
        rr, cc = np.nonzero(near & hit & (u[0] < nz.flying_prob))
        own = out[rr, cc]
        jump = np.zeros_like(own)
        other = own.copy()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):  # the image border repeats itself
            nb = out[np.clip(rr + dr, 0, H - 1), np.clip(cc + dc, 0, W - 1)]
            j = np.abs(nb - own)
            bigger = j > jump
            jump = np.where(bigger, j, jump)
            other = np.where(bigger, nb, other)
        edge = (jump > nz.edge_jump_m) & (other > 0)
        w = u[1, rr[edge], cc[edge]]
        out[rr[edge], cc[edge]] = (1 - w) * own[edge] + w * other[edge]
        out += rng.standard_normal((H, W), dtype=np.float32) * np.float32(nz.sigma_z2) * out * out
        holes = (u[2] < nz.hole_prob) | (cos_in < nz.grazing_cos)
        out[~hit | holes] = 0.0
        if nz.quantum_m > 0:
            out = np.rint(out / nz.quantum_m) * np.float32(nz.quantum_m)
        return out.astype(np.float32)

"""The CAD models the perception worker knows: a generic red apple and the juice brick.

The seed (section 2.1) trains DOPE on one generic apple CAD and on the exact juice-brick CAD;
real apples are scaled versions of the generic one. The apple here is procedural (lobed body,
stem dimple and calyx, not a sphere) with the extents of the authors' CAD apple
(97.56 × 85.39 × 95.90 mm in its own y-up axes, reference/perception.md §2.2), re-expressed
with the symmetry axis along object z (world up when the apple rests on the table):
x = 97.56 mm, y = 95.90 mm, z = 85.39 mm. The brick has Table 4's footprint a × b =
0.062 × 0.082 m and a height of 0.056 m, which gives Table 4's 0.287 kg at water density.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

APPLE_CAD_SIZE = np.array([0.09756, 0.09590, 0.08539])
BRICK_SIZE = np.array([0.062, 0.082, 0.056])


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A CAD model in its object frame O (origin at the AABB centre, z up on the table)."""

    kind: str
    vertices: np.ndarray  # V × 3, m
    faces: np.ndarray  # F × 3, int
    symmetric: bool = False  # continuous symmetry about object z (ADD-S applies)
    size: np.ndarray = field(init=False)  # AABB extents, m

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=float)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        v.flags.writeable = False
        f.flags.writeable = False
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "size", np.ptp(v, axis=0))

    def scaled(self, s: float | np.ndarray) -> ObjectModel:
        """The same shape scaled about its centre (a real apple is a scaled CAD apple)."""
        return ObjectModel(
            self.kind, self.vertices * np.asarray(s, float), self.faces, self.symmetric
        )


def box_mesh(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed box (8 vertices, 12 outward-facing triangles) centred at the origin."""
    s = 0.5 * np.asarray(size, float).reshape(3)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],  # x-
            [4, 6, 7],
            [4, 7, 5],  # x+
            [0, 4, 5],
            [0, 5, 1],  # y-
            [2, 3, 7],
            [2, 7, 6],  # y+
            [0, 2, 6],
            [0, 6, 4],  # z-
            [1, 5, 7],
            [1, 7, 3],  # z+
        ],
        dtype=np.int64,
    )
    return v, f


def apple_mesh(
    n_theta: int = 28, n_phi: int = 40, size: np.ndarray = APPLE_CAD_SIZE
) -> tuple[np.ndarray, np.ndarray]:
    """A watertight procedural apple (symmetry axis z) rescaled to the AABB extents ``size``.

    Radius as a function of polar angle θ and azimuth φ: five shallow lobes (cos 5φ), a body
    wider at the shoulders than at the calyx, a stem dimple at the top and a calyx dimple at
    the bottom, so that neither a sphere nor an ellipsoid fits it exactly.
    """
    theta = np.linspace(0.0, np.pi, n_theta + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    T, P = np.meshgrid(theta, phi, indexing="ij")

    def radius(t: np.ndarray, p: np.ndarray) -> np.ndarray:
        lobes = 0.035 * np.cos(5 * p) * np.sin(t) ** 2
        shoulders = 0.06 * np.cos(t) * np.sin(t)
        stem = -0.28 * np.exp(-((t / 0.42) ** 2))
        calyx = -0.14 * np.exp(-(((np.pi - t) / 0.38) ** 2))
        return 1.0 + lobes + shoulders + stem + calyx

    r = radius(T, P)
    ring = np.stack(
        [r * np.sin(T) * np.cos(P), r * np.sin(T) * np.sin(P), 0.9 * r * np.cos(T)], axis=-1
    )
    top = np.array([[0.0, 0.0, 0.9 * float(radius(np.array(0.0), np.array(0.0)))]])
    bottom = np.array([[0.0, 0.0, -0.9 * float(radius(np.array(np.pi), np.array(0.0)))]])
    v = np.vstack([ring.reshape(-1, 3), top, bottom])
    i_top, i_bot = len(v) - 2, len(v) - 1
    faces = []
    nt = len(theta)
    for i in range(nt - 1):
        for j in range(n_phi):
            a = i * n_phi + j
            b = i * n_phi + (j + 1) % n_phi
            c = (i + 1) * n_phi + j
            d = (i + 1) * n_phi + (j + 1) % n_phi
            faces += [[a, c, d], [a, d, b]]
    for j in range(n_phi):
        faces.append([i_top, j, (j + 1) % n_phi])
        last = (nt - 1) * n_phi
        faces.append([i_bot, last + (j + 1) % n_phi, last + j])
    f = np.array(faces, dtype=np.int64)
    # Rescale the AABB exactly to the CAD extents, centred at the origin.
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - 0.5 * (lo + hi)) / (hi - lo) * np.asarray(size, float)
    return v, f


def apple_model() -> ObjectModel:
    """The CAD apple, rotationally symmetric about its axis."""
    v, f = apple_mesh()
    return ObjectModel("apple", v, f, symmetric=True)


def brick_model(size: np.ndarray = BRICK_SIZE) -> ObjectModel:
    """A box model of ``size`` (m), not symmetric."""
    v, f = box_mesh(size)
    return ObjectModel("brick", v, f, symmetric=False)


def default_models() -> dict[str, ObjectModel]:
    """The CAD models by kind, as the perception worker uses them (the seed's two networks)."""
    return {"apple": apple_model(), "brick": brick_model()}

"""Geometry and limits of the seed's end effector (seed 001, Section 5 set-up).

A Weiss WSG 32 class parallel gripper with SUNTouch force/tactile fingertips; the right finger
carries an ABS pushing extension whose tip is the pusher of the pushing MPC.

Gripper frame G (Drake monogram names): origin at the TCP, midway between the two fingertip
pads; z_G is the approach axis (pointing into the object), y_G the closing axis (the fingers
move along ±y_G), x_G = y_G × z_G. The fingertip pads end ``pad_length_m / 2`` beyond the TCP
along z_G; the pushing extension protrudes further from the right finger (−y_G side).

The collision model is a set of oriented boxes (palm, wrist, two fingers, the extension),
sampled as surface points so clearances to boxes/spheres/the table are signed distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GripperModel:
    """Dimensions in m, force in N. Defaults: WSG 32 (68 mm stroke, 45 N) with tactile fingers."""

    stroke_m: float = 0.068  # WSG 32 jaw travel (both jaws together)
    min_opening_m: float = (
        0.075  # fingers on outward-offset jaws: opening 0.075 … 0.143 m (apples 8–12 cm)
    )
    max_force_n: float = 45.0  # WSG 32 nominal maximum grip force
    min_force_n: float = 2.0  # lowest force the force loop regulates reliably
    finger_width_m: float = 0.035  # along x_G (SUNTouch-sensorized finger)
    finger_thickness_m: float = 0.020  # along y_G (tactile sensor + finger body)
    finger_length_m: float = 0.085  # along z_G, from the palm to the fingertip
    pad_length_m: float = 0.025  # tactile pad length along z_G at the fingertip
    palm_size_m: tuple[float, float, float] = (0.050, 0.150, 0.060)  # x, y, z of the WSG body
    wrist_size_m: tuple[float, float, float] = (0.070, 0.070, 0.120)  # flange + camera bracket
    extension_length_m: float = (
        0.036  # beyond the right fingertip: long enough that the fingers clear a
    )
    # 56 mm brick while the tip pushes at 25 mm, short enough for vertical grasps of an 8 cm apple
    extension_radius_m: float = 0.006  # half-width of the extension's square section
    open_margin_m: float = 0.008  # per side, between an open finger and the fruit
    point_spacing_m: float = 0.012  # surface sampling of the collision model

    @property
    def max_opening_m(self) -> float:
        return self.min_opening_m + self.stroke_m

    def opening_for(self, width_m: float) -> float:
        """Pre-grasp opening for an object `width_m` wide along y_G (may exceed the stroke)."""
        return max(self.min_opening_m, width_m + 2.0 * self.open_margin_m)

    def boxes_G(self, opening_m: float) -> list[tuple[str, Array, Array]]:
        """(part name, centre p_GB, half extents) of each box of the gripper, axes aligned to G."""
        tip = self.pad_length_m / 2.0
        t, L = self.finger_thickness_m, self.finger_length_m
        y_f = opening_m / 2.0 + t / 2.0
        finger_half = np.array([self.finger_width_m / 2, t / 2, L / 2])
        palm = np.asarray(self.palm_size_m, dtype=float)
        wrist = np.asarray(self.wrist_size_m, dtype=float)
        z_palm = tip - L - palm[2] / 2
        z_wrist = z_palm - palm[2] / 2 - wrist[2] / 2
        r, e = self.extension_radius_m, self.extension_length_m
        return [
            ("finger_left", np.array([0.0, y_f, tip - L / 2]), finger_half),
            ("finger_right", np.array([0.0, -y_f, tip - L / 2]), finger_half),
            ("extension", np.array([0.0, -y_f, tip + e / 2]), np.array([r, r, e / 2])),
            ("palm", np.array([0.0, 0.0, z_palm]), palm / 2),
            ("wrist", np.array([0.0, 0.0, z_wrist]), wrist / 2),
        ]

    def points_G(self, opening_m: float) -> Array:
        """Surface points (N, 3) of the collision model in G at the given opening."""
        return _points_G(self, round(float(opening_m), 5))

    def pusher_tip_G(self, opening_m: float) -> Array:
        """Position of the extension's tip in G (the pusher contact point of the MPC)."""
        y_f = opening_m / 2.0 + self.finger_thickness_m / 2.0
        return np.array([0.0, -y_f, self.pad_length_m / 2 + self.extension_length_m])


def box_surface_points(half: Array, spacing: float) -> Array:
    """Points on the six faces of a box centred at the origin (grid with the given spacing).

    Read-only and shared between calls with the same box: the sim's collision check asks for
    every brick's points at every tick."""
    return _box_surface_points(tuple(float(h) for h in np.asarray(half, dtype=float)), spacing)


@lru_cache(maxsize=256)
def _box_surface_points(half: tuple[float, ...], spacing: float) -> Array:
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        nu = max(2, int(np.ceil(2 * half[u] / spacing)) + 1)
        nv = max(2, int(np.ceil(2 * half[v] / spacing)) + 1)
        gu, gv = np.meshgrid(np.linspace(-half[u], half[u], nu), np.linspace(-half[v], half[v], nv))
        for sign in (-1.0, 1.0):
            p = np.zeros((gu.size, 3))
            p[:, axis] = sign * half[axis]
            p[:, u], p[:, v] = gu.ravel(), gv.ravel()
            pts.append(p)
    out: Array = np.unique(np.round(np.concatenate(pts), 9), axis=0)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _points_G(model: GripperModel, opening_m: float) -> Array:
    parts = [
        c + box_surface_points(h, model.point_spacing_m) for _, c, h in model.boxes_G(opening_m)
    ]
    out = np.concatenate(parts)
    out.setflags(write=False)
    return out

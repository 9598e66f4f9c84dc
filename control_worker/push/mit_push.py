"""Replay of real MIT Push recordings through the quasi-static pusher–slider model.

For each recording (``tip_pose``, ``object_pose`` rows ``[t, x, y, θ]``, world frame) we
start from the object's first recorded pose and predict its motion from the recorded probe
trajectory alone:

* the contact is found geometrically at every sub-step: the probe (a disc of radius
  ``probe_radius``) is tested against the face of the rectangle it is in front of (any
  side); a disc overlapping the face pushes it;
* the face is rotated onto the model's pushed face (p_x = −a/2, the face-local sizes
  swapped for the ±y faces), and the probe's motion becomes the velocity input
  u = [overlap / dt, tangential velocity] of ``control_worker.push.pusher_slider`` — so the model
  moves the object just enough to stop the overlap (quasi-static), and nothing moves while
  the probe is away;
* errors: the final position and orientation errors, also relative to the object's actual
  displacement, against the naive baseline "the object stays where it was".

``fit`` adjusts μ_p (and c) to minimise the mean squared final pose error over the files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control_worker.push.pusher_slider import PusherSlider, rectangle_mean_distance, rot_WS

Array = NDArray[np.float64]

# Setup of the recordings (../shared/data/mit_push/README.md)
RECT1 = (0.090, 0.090)  # m
PROBE_RADIUS = 0.00475  # m


@dataclass(frozen=True)
class Recording:
    name: str
    t: Array  # common time base (s, from 0)
    tip: Array  # (N, 2) probe centre in W
    obj: Array  # (N, 3) object pose in W (θ unwrapped)


@dataclass(frozen=True)
class ReplayResult:
    name: str
    predicted: Array  # (N, 3)
    final_position_error_m: float
    final_orientation_error_rad: float
    actual_displacement_m: float
    actual_rotation_rad: float
    contact_fraction: float  # share of sub-steps with the probe pushing
    status: str
    reason: str

    @property
    def relative_position_error(self) -> float | None:
        d = self.actual_displacement_m
        return self.final_position_error_m / d if d > 1e-6 else None

    @property
    def relative_orientation_error(self) -> float | None:
        r = self.actual_rotation_rad
        return self.final_orientation_error_rad / r if r > 1e-4 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "file": self.name,
            "status": self.status,
            "reason": self.reason,
            "final_position_error_m": self.final_position_error_m,
            "final_orientation_error_rad": self.final_orientation_error_rad,
            "actual_displacement_m": self.actual_displacement_m,
            "actual_rotation_rad": self.actual_rotation_rad,
            "relative_position_error": self.relative_position_error,
            "relative_orientation_error": self.relative_orientation_error,
            "baseline_position_error_m": self.actual_displacement_m,
            "baseline_orientation_error_rad": self.actual_rotation_rad,
            "contact_fraction": self.contact_fraction,
        }


def load_recording(path: str | Path) -> Recording:
    """Read one MIT Push JSON file and put probe and object on the probe's time base.

    Raises ValueError with a one-line reason for anything that is not such a file.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: cannot read ({exc.__class__.__name__})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not JSON ({exc.msg} at line {exc.lineno})") from exc
    if not isinstance(data, dict) or "tip_pose" not in data or "object_pose" not in data:
        raise ValueError(f"{p}: not an MIT Push recording (needs tip_pose and object_pose)")
    try:
        tip = np.asarray(data["tip_pose"], dtype=float)
        obj = np.asarray(data["object_pose"], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: tip_pose/object_pose are not numeric tables") from exc
    if tip.ndim != 2 or obj.ndim != 2 or tip.shape[1] < 3 or obj.shape[1] < 4:
        raise ValueError(f"{p}: tip_pose needs rows [t,x,y,..], object_pose rows [t,x,y,θ]")
    tip = tip[np.argsort(tip[:, 0])]
    obj = obj[np.argsort(obj[:, 0])]
    t0, t1 = max(tip[0, 0], obj[0, 0]), min(tip[-1, 0], obj[-1, 0])
    if not t1 - t0 > 0.05:
        raise ValueError(f"{p}: probe and object streams do not overlap in time")
    keep = (tip[:, 0] >= t0) & (tip[:, 0] <= t1)
    t = tip[keep, 0]
    theta = np.unwrap(obj[:, 3])
    o = np.column_stack(
        [np.interp(t, obj[:, 0], obj[:, i]) for i in (1, 2)] + [np.interp(t, obj[:, 0], theta)]
    )
    return Recording(p.name, t - t[0], tip[keep, 1:3], o)


class _FaceModels:
    """The pusher–slider model seen from each of the four faces of an a × b rectangle."""

    def __init__(self, size: tuple[float, float], mu_p: float, c: float | None):
        a, b = size
        c_val = c if c is not None else rectangle_mean_distance(a, b)
        # ±x faces: depth a/2, length b; ±y faces: depth b/2, length a (c is a property of
        # the support area, the same for every face)
        self.x_faces = PusherSlider(a, b, mu_p, c=c_val)
        self.y_faces = PusherSlider(b, a, mu_p, c=c_val)
        self.half = (a / 2.0, b / 2.0)


def replay(
    rec: Recording,
    mu_p: float,
    c: float | None = None,
    size: tuple[float, float] = RECT1,
    probe_radius: float = PROBE_RADIUS,
    substeps: int = 2,
) -> ReplayResult:
    """Replay a recording's pusher motion through the quasi-static model; predicted poses."""
    faces = _FaceModels(size, mu_p, c)
    hx, hy = faces.half
    q = rec.obj[0].copy()
    pred = np.empty_like(rec.obj)
    pred[0] = q
    n_contact = n_total = 0
    # outward normal of each face and the rotation taking it onto the model's −x face
    normals = ((-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
    for k in range(len(rec.t) - 1):
        dt = (rec.t[k + 1] - rec.t[k]) / substeps
        if dt <= 0:
            pred[k + 1] = q
            continue
        for s in range(substeps):
            a0 = s / substeps
            a1 = (s + 1) / substeps
            p0 = rec.tip[k] * (1 - a0) + rec.tip[k + 1] * a0
            p1 = rec.tip[k] * (1 - a1) + rec.tip[k + 1] * a1
            R = rot_WS(q[2])
            r = R.T @ (p1 - q[:2])  # probe centre in the object frame, end of sub-step
            dr = R.T @ (p1 - p0)
            depth = (r[0] * -1 - hx, r[0] - hx, -r[1] - hy, r[1] - hy)
            f = int(np.argmax(depth))
            n_total += 1
            gap = depth[f] - probe_radius
            nx, ny = normals[f]
            # rotate the face onto −x: φ = π − atan2(n)
            phi = math.pi - math.atan2(ny, nx)
            cph, sph = math.cos(phi), math.sin(phi)
            rf = np.array([cph * r[0] - sph * r[1], sph * r[0] + cph * r[1]])
            drf = np.array([cph * dr[0] - sph * dr[1], sph * dr[0] + cph * dr[1]])
            model = faces.x_faces if f < 2 else faces.y_faces
            half_len = model.b / 2.0
            if gap >= 0.0 or abs(rf[1]) > half_len + probe_radius:
                continue  # probe away from the object: quasi-static, nothing moves
            n_contact += 1
            u = np.array([-gap / dt, drf[1] / dt])
            p_y = float(np.clip(rf[1], -half_len, half_len))
            xd = model.xdot(np.array([0.0, 0.0, 0.0, p_y]), u)
            # slider velocity from the face frame back to the object frame, then the world
            vb = np.array([cph * xd[0] + sph * xd[1], -sph * xd[0] + cph * xd[1]])
            v = R @ vb
            q = q + dt * np.array([v[0], v[1], xd[2]])
        pred[k + 1] = q
    actual = rec.obj[-1] - rec.obj[0]
    err = pred[-1] - rec.obj[-1]
    return ReplayResult(
        name=rec.name,
        predicted=pred,
        final_position_error_m=float(np.hypot(err[0], err[1])),
        final_orientation_error_rad=float(abs(math.atan2(math.sin(err[2]), math.cos(err[2])))),
        actual_displacement_m=float(np.hypot(actual[0], actual[1])),
        actual_rotation_rad=float(abs(actual[2])),
        contact_fraction=n_contact / max(n_total, 1),
        status="ok" if n_contact else "no_contact",
        reason="" if n_contact else "the probe never touched the object",
    )


def pose_loss(results: Sequence[ReplayResult], length: float) -> float:
    """Mean squared final pose error, orientation weighted by `length` (m)."""
    e = [
        r.final_position_error_m**2 + (length * r.final_orientation_error_rad) ** 2 for r in results
    ]
    return float(np.mean(e))


@dataclass(frozen=True)
class FitResult:
    mu_p: float
    c: float
    loss: float
    evaluations: int


def fit(
    recs: Sequence[Recording],
    mu_p0: float = 0.3,
    c0: float | None = None,
    fit_c: bool = True,
    size: tuple[float, float] = RECT1,
    probe_radius: float = PROBE_RADIUS,
    on_eval: Callable[[], None] | None = None,
) -> FitResult:
    """Fit μ_p (and c) by Nelder–Mead on the mean squared final pose error.

    ``on_eval`` is called after every loss evaluation (progress reporting)."""
    from scipy.optimize import minimize, minimize_scalar

    c_ref = c0 if c0 is not None else rectangle_mean_distance(*size)
    count = 0

    def loss(mu: float, c: float) -> float:
        nonlocal count
        count += 1
        if on_eval is not None:
            on_eval()
        if not (0.0 < mu < 2.0 and 0.2 * c_ref < c < 3.0 * c_ref):
            return 1e9
        return pose_loss([replay(r, mu, c, size, probe_radius) for r in recs], c_ref)

    if not fit_c:
        res1 = minimize_scalar(
            lambda m: loss(m, c_ref), bounds=(0.01, 1.5), method="bounded", options={"xatol": 1e-3}
        )
        return FitResult(float(res1.x), c_ref, float(res1.fun), count)
    res = minimize(
        lambda z: loss(z[0], z[1]),
        np.array([mu_p0, c_ref]),
        method="Nelder-Mead",
        options={
            "xatol": 1e-4,
            "fatol": 1e-9,
            "maxfev": 120,
            "initial_simplex": np.array(
                [[mu_p0, c_ref], [mu_p0 * 1.5, c_ref], [mu_p0, c_ref * 1.3]]
            ),
        },
    )
    return FitResult(float(res.x[0]), float(res.x[1]), float(res.fun), count)


def aggregate(results: Sequence[ReplayResult]) -> dict[str, Any]:
    """Medians and means over files, with the naive baseline (object stays still)."""

    def stats(vals: list[float | None]) -> dict[str, float | None]:
        v = np.array([x for x in vals if x is not None], dtype=float)
        if v.size == 0:
            return {"median": None, "mean": None}
        return {"median": float(np.median(v)), "mean": float(np.mean(v))}

    return {
        "files": len(results),
        "final_position_error_m": stats([r.final_position_error_m for r in results]),
        "final_orientation_error_rad": stats([r.final_orientation_error_rad for r in results]),
        "relative_position_error": stats([r.relative_position_error for r in results]),
        "relative_orientation_error": stats([r.relative_orientation_error for r in results]),
        "baseline_position_error_m": stats([r.actual_displacement_m for r in results]),
        "baseline_orientation_error_rad": stats([r.actual_rotation_rad for r in results]),
        "beats_baseline_position": int(
            sum(r.final_position_error_m < r.actual_displacement_m for r in results)
        ),
        "beats_baseline_orientation": int(
            sum(r.final_orientation_error_rad < r.actual_rotation_rad for r in results)
        ),
    }

"""Trajectory generation by frame switching (seed 001 §3.4, equations (12)–(14)).

Waypoints P_1 … P_N become the pose matrix X of (12): alternating pure translations and
pure rotations. Each row is tracked as a straight line (or an angular ramp) in a segment
frame F_I^ℓ that is re-anchored at the *measured* pose when the segment starts: for a
translation its x axis points from the slider's actual position to the target point, so
the controller always sees the straight line it was linearised about. With ``line_hold`` > 0
(our addition) a translation that starts within ``line_hold`` of its planned line follows
that line from the slider's projection instead, so it ends with the planned heading Θ.

References (in world coordinates, with the velocity in the reference's own frame):

* translation, (13): p*(t) = o + e_ψ · min(v (t − t0), L), θ* = ψ; ẋ* = [v, 0, 0, 0]
  until the end point, then 0;
* rotation, (14): p* = o, θ*(t) = θ_0 + sign(Δ) · min(α (t − t0), |Δ|); ẋ* = [0, 0, ±α, 0].

Segments switch on the state, not on the clock: a translation ends when the slider has
covered its length (to ``goal_tol``) with its lateral error within ``end_lateral_tol`` and
its heading error within ``end_heading_tol``; if it covered the length beyond them, its line
is extended by ``end_overshoot`` for the controller to correct, and a last segment that is
still beyond them there ends as ``goal_missed`` (an intermediate one hands over to the next,
which may still reach the goal). A rotation ends when the heading is within ``rot_tol`` of
its target; a segment that takes longer than ``timeout_factor`` × its nominal duration +
``timeout_slack`` is abandoned with status ``segment_timeout``.

Note on (12): the seed writes Θ_ℓ = Θ_{ℓ−1} + atan2(Δp_y, Δp_x); that is the absolute
heading only for two points. We use the absolute heading of each segment, unwrapped so
that each rotation takes the short way (the seed's example (16) is reproduced exactly).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Kind = Literal["translate", "rotate", "arc"]


def wrap_angle(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return float(math.atan2(math.sin(a), math.cos(a)))


def pose_matrix(
    waypoints: Sequence[Sequence[float]],
    start_xy: Sequence[float] = (0.0, 0.0),
    start_heading: float | None = None,
    min_turn: float = math.radians(10.0),
) -> Array:
    """The matrix X of (12): one row (x, y, Θ) per pure translation or pure rotation.

    ``start_heading``: the slider's heading; if given and it differs from the first
    segment's direction by more than ``min_turn``, X starts with a rotation in place.
    Turns smaller than ``min_turn`` are not split out: the controller absorbs them as a
    heading error of the next straight line (which is re-anchored at the measured pose).
    """
    pts = [np.asarray(start_xy, dtype=float)] + [np.asarray(p, dtype=float) for p in waypoints]
    if len(pts) < 2:
        raise ValueError("need at least one waypoint")
    rows: list[tuple[float, float, float]] = []
    heading = None if start_heading is None else float(start_heading)
    for i in range(1, len(pts)):
        delta = pts[i] - pts[i - 1]
        if float(np.hypot(*delta)) < 1e-9:
            raise ValueError(f"waypoint {i} coincides with the previous point")
        seg = math.atan2(delta[1], delta[0])
        if heading is None:
            heading = seg  # Θ_0: the first segment's direction (the seed's P_1 on the x axis)
        else:
            seg = heading + wrap_angle(seg - heading)  # unwrap: turn the short way
            if abs(seg - heading) > min_turn:
                rows.append((float(pts[i - 1][0]), float(pts[i - 1][1]), seg))  # pure rotation
            heading = seg
        rows.append((float(pts[i][0]), float(pts[i][1]), heading))  # pure translation
    return np.array(rows)


@dataclass(frozen=True)
class Segment:
    kind: Kind
    target: tuple[float, float, float]  # the row of X: (x, y, Θ) in the world (an arc: its end)
    # an arc only: its planned start pose (the tangent point on the previous line) and radius
    start: tuple[float, float, float] | None = None
    radius: float = 0.0


def fillet(
    corner: Sequence[float], heading_in: float, heading_out: float, radius: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """The arc of ``radius`` tangent to the line arriving at ``corner`` along ``heading_in``
    and the line leaving it along ``heading_out``: its start and end poses (x, y, θ) and its
    turn φ (signed, CCW > 0). The tangent points lie R·tan(|φ|/2) before and after the corner."""
    phi = wrap_angle(heading_out - heading_in)
    t = radius * math.tan(abs(phi) / 2.0)
    cx, cy = float(corner[0]), float(corner[1])
    start = (cx - t * math.cos(heading_in), cy - t * math.sin(heading_in), float(heading_in))
    end = (cx + t * math.cos(heading_out), cy + t * math.sin(heading_out), float(heading_out))
    return start, end, phi


def segments_from_pose_matrix(
    X: Array, start_xy: Sequence[float], turn_radius: float = 0.0
) -> list[Segment]:
    """Classify each row of X as a translation (position changes) or a rotation.

    ``turn_radius`` > 0: a rotation between two translations becomes an arc of that radius
    tangent to both lines (the first line ends at the arc's start, the second continues from
    its end), shrunk to fit when the lines are short: a point pusher cannot turn a slider in
    place, while sticking at an offset contact it moves it along an arc of radius c²/|p_y|
    (docs/control.md)."""
    out: list[Segment] = []
    prev = np.asarray(start_xy, dtype=float)
    for row in np.asarray(X, dtype=float):
        moved = float(np.hypot(row[0] - prev[0], row[1] - prev[1])) > 1e-9
        out.append(Segment("translate" if moved else "rotate", (row[0], row[1], row[2])))
        prev = row[:2]
    if turn_radius <= 0.0:
        return out
    # where each segment starts (an arc's end moves the next line's start)
    starts = [tuple(float(c) for c in start_xy)] + [s.target[:2] for s in out[:-1]]
    for i in range(1, len(out) - 1):
        before, turn, after = out[i - 1], out[i], out[i + 1]
        if not (before.kind == "translate" and turn.kind == "rotate" and after.kind == "translate"):
            continue
        phi = abs(wrap_angle(turn.target[2] - before.target[2]))
        # the line before keeps a fifth of what is left of it, the line after half of its
        # length (for a turn at its other end)
        room_in = 0.8 * float(np.hypot(*np.subtract(turn.target[:2], starts[i - 1])))
        room_out = 0.5 * float(np.hypot(*np.subtract(after.target[:2], turn.target[:2])))
        radius = min(turn_radius, min(room_in, room_out) / max(math.tan(phi / 2.0), 1e-9))
        a, b, _ = fillet(turn.target[:2], before.target[2], turn.target[2], radius)
        out[i - 1] = Segment("translate", a)
        out[i] = Segment("arc", b, start=a, radius=radius)
        starts[i + 1] = b[:2]
    return out


@dataclass(frozen=True)
class SegmentFrame:
    """F_I^ℓ: where a segment started (measured) and how its reference evolves."""

    index: int
    kind: Kind
    t0: float
    origin: tuple[float, float]
    heading0: float  # translation: direction of travel; rotation: measured start heading
    length: float  # m (translation) or |Δθ| rad (rotation)
    sign: float  # rotation or arc direction (+1 CCW); 1 for translations
    speed: float  # v (m/s, translation and arc) or α (rad/s)
    radius: float = 0.0  # an arc's radius (m); its length is the arc length R·|φ|

    @property
    def duration(self) -> float:
        return self.length / self.speed

    def progress(self, t: float) -> float:
        return min(max(t - self.t0, 0.0) * self.speed, self.length)

    def ref_pose(self, t: float) -> Array:
        """Reference pose (x, y, θ) in the world at time t."""
        s = self.progress(t)
        if self.kind == "translate":
            c, sn = math.cos(self.heading0), math.sin(self.heading0)
            return np.array([self.origin[0] + c * s, self.origin[1] + sn * s, self.heading0])
        if self.kind == "arc":
            # centre R to the turn's side of the start; the pose turns about it by s / R
            h0, psi = self.heading0, self.heading0 + self.sign * s / self.radius
            r = self.sign * self.radius
            return np.array(
                [
                    self.origin[0] + r * (math.sin(psi) - math.sin(h0)),
                    self.origin[1] - r * (math.cos(psi) - math.cos(h0)),
                    psi,
                ]
            )
        return np.array([self.origin[0], self.origin[1], self.heading0 + self.sign * s])

    def ref_velocity(self, t: float) -> Array:
        """ẋ* in the reference's own frame: [v_x, v_y, ω, ṗ_y]."""
        moving = (t - self.t0) * self.speed < self.length
        if not moving:
            return np.zeros(4)
        if self.kind == "translate":
            return np.array([self.speed, 0.0, 0.0, 0.0])
        if self.kind == "arc":
            return np.array([self.speed, 0.0, self.sign * self.speed / self.radius, 0.0])
        return np.array([0.0, 0.0, self.sign * self.speed, 0.0])


def error_in_frame(x_world: Array, pose_ref: Array) -> Array:
    """δx = [R(θ*)ᵀ(p − p*), θ − θ*, p_y]: the deviation the MPC sees (p_y* = 0)."""
    c, s = math.cos(pose_ref[2]), math.sin(pose_ref[2])
    dx, dy = x_world[0] - pose_ref[0], x_world[1] - pose_ref[1]
    return np.array(
        [c * dx + s * dy, -s * dx + c * dy, wrap_angle(x_world[2] - pose_ref[2]), x_world[3]]
    )


@dataclass(frozen=True)
class TrajectoryEvent:
    status: str  # "tracking" | "segment_done" | "segment_timeout" | "goal_reached" | "goal_missed"
    reason: str


class Trajectory:
    """State-based tracker of the segments of X, re-anchoring each frame at the measured pose."""

    def __init__(
        self,
        waypoints: Sequence[Sequence[float]],
        v: float,
        alpha: float,
        goal_tol: float = 0.001,
        rot_tol: float = math.radians(1.0),
        timeout_factor: float = 2.0,
        timeout_slack: float = 5.0,
        line_hold: float = 0.0,
        min_turn: float = math.radians(10.0),
        end_lateral_tol: float = math.inf,
        end_heading_tol: float = math.inf,
        end_overshoot: float = 0.02,
        turn_radius: float = 0.0,
    ):
        if v <= 0 or alpha <= 0:
            raise ValueError("reference speeds must be positive")
        if min(end_lateral_tol, end_heading_tol) <= 0 or end_overshoot < 0:
            raise ValueError("end tolerances must be > 0 and end_overshoot >= 0")
        self.end_lateral_tol, self.end_heading_tol = float(end_lateral_tol), float(end_heading_tol)
        self.end_overshoot = float(end_overshoot)
        if turn_radius < 0:
            raise ValueError("turn_radius must be >= 0")
        self.turn_radius = float(turn_radius)
        self._goal_length = 0.0  # the current translation's own length (before any extension)
        self._t_start = 0.0
        self.waypoints = [tuple(float(c) for c in p) for p in waypoints]
        if not self.waypoints:
            raise ValueError("need at least one waypoint")
        self.v, self.alpha = float(v), float(alpha)
        self.goal_tol, self.rot_tol = float(goal_tol), float(rot_tol)
        self.timeout_factor, self.timeout_slack = float(timeout_factor), float(timeout_slack)
        self.line_hold = float(line_hold)
        self.min_turn = float(min_turn)
        self.X: Array = np.zeros((0, 3))
        self.segments: list[Segment] = []
        self.frame: SegmentFrame | None = None
        self.done = False

    # ------------------------------------------------------------------ lifecycle
    def start(self, x_measured, t: float) -> None:
        x = np.asarray(x_measured, dtype=float)
        start = (float(x[0]), float(x[1]))
        self.X = pose_matrix(
            self.waypoints, start, start_heading=float(x[2]), min_turn=self.min_turn
        )
        self.segments = segments_from_pose_matrix(self.X, start, self.turn_radius)
        self.done = False
        self._anchor(0, x, t)

    def _anchor(self, i: int, x: Array, t: float) -> None:
        self._set_frame(i, x, t)
        assert self.frame is not None
        self._goal_length = self.frame.length
        self._t_start = t  # the segment's start (an arc re-times its frame; timeouts do not)

    def _arc_progress(self, f: SegmentFrame, x: Array) -> float:
        """Arc length of the slider's projection onto the arc of ``f`` (its angle about the
        arc's centre from the start, times R), within [0, length]."""
        r = f.sign * f.radius
        cx = f.origin[0] - r * math.sin(f.heading0)
        cy = f.origin[1] + r * math.cos(f.heading0)
        # the polar angle of the slider about the centre, measured from the start point's
        turned = wrap_angle(
            math.atan2(float(x[1]) - cy, float(x[0]) - cx)
            - math.atan2(f.origin[1] - cy, f.origin[0] - cx)
        )
        return min(max(f.sign * turned * f.radius, 0.0), f.length)

    def _set_frame(self, i: int, x: Array, t: float) -> None:
        seg = self.segments[i]
        tx, ty, th = seg.target
        if seg.kind == "arc":
            # anchored where it was planned (the previous line ended there within its end
            # tolerances): re-anchored at the measured pose, the arc would carry that line's
            # residual error to the goal line; the MPC corrects it from the planned start
            assert seg.start is not None
            phi = wrap_angle(th - seg.start[2])
            self.frame = SegmentFrame(
                i,
                "arc",
                t,
                (seg.start[0], seg.start[1]),
                seg.start[2],
                seg.radius * abs(phi),
                1.0 if phi >= 0 else -1.0,
                self.v,
                seg.radius,
            )
            return
        if seg.kind == "translate" and self.line_hold > 0.0:
            # the planned line through the target along Θ: follow it from the slider's
            # projection when the slider is within line_hold of it (it ends heading Θ)
            psi = float(seg.target[2])
            c, sn = math.cos(psi), math.sin(psi)
            rx, ry = float(x[0]) - tx, float(x[1]) - ty
            along, lateral = c * rx + sn * ry, -sn * rx + c * ry
            if abs(lateral) <= self.line_hold and along < -self.goal_tol:
                self.frame = SegmentFrame(
                    i,
                    "translate",
                    t,
                    (tx + c * along, ty + sn * along),
                    psi,
                    -along,
                    1.0,
                    self.v,
                )
                return
        if seg.kind == "translate":
            dx, dy = tx - x[0], ty - x[1]
            self.frame = SegmentFrame(
                i,
                "translate",
                t,
                (float(x[0]), float(x[1])),
                math.atan2(dy, dx),
                float(math.hypot(dx, dy)),
                1.0,
                self.v,
            )
        else:
            delta = wrap_angle(th - x[2])
            self.frame = SegmentFrame(
                i,
                "rotate",
                t,
                (float(x[0]), float(x[1])),
                float(x[2]),
                abs(delta),
                1.0 if delta >= 0 else -1.0,
                self.alpha,
            )

    @property
    def segment(self) -> int:
        return -1 if self.frame is None else self.frame.index

    def update(self, x_measured, t: float) -> TrajectoryEvent:
        """Switch segments on the measured state (or a time-out); re-anchor the new frame."""
        if self.frame is None:
            raise RuntimeError("call start() first")
        if self.done:
            return TrajectoryEvent("goal_reached", "trajectory finished")
        x = np.asarray(x_measured, dtype=float)
        f = self.frame
        e = error_in_frame(x, f.ref_pose(f.t0))  # relative to the segment's start pose
        missed = ""
        if f.kind == "translate":
            finished = e[0] >= self._goal_length - self.goal_tol
            if finished:
                # the last line ends on the goal's heading Θ, whichever way its frame was
                # aimed (re-aimed from a displaced slider, heading0 is not Θ)
                last = f.index + 1 >= len(self.segments)
                goal_heading = self.segments[f.index].target[2] if last else f.heading0
                lateral, heading = float(e[1]), wrap_angle(float(x[2]) - goal_heading)
                off = abs(lateral) > self.end_lateral_tol or abs(heading) > self.end_heading_tol
                if off and f.length < self._goal_length + self.end_overshoot:
                    # along the line but beside it or turned: extend the line, keep correcting
                    self.frame = SegmentFrame(
                        f.index,
                        f.kind,
                        f.t0,
                        f.origin,
                        f.heading0,
                        self._goal_length + self.end_overshoot,
                        f.sign,
                        f.speed,
                    )
                    return TrajectoryEvent(
                        "tracking",
                        f"segment {f.index} extended: lateral {lateral * 1e3:+.1f} "
                        f"mm, heading {math.degrees(heading):+.1f}° beyond tolerance",
                    )
                if off and e[0] < f.length - self.goal_tol:
                    return TrajectoryEvent("tracking", f"segment {f.index} (extended)")
                if off:
                    missed = (
                        f"segment {f.index} ended {lateral * 1e3:+.1f} mm beside its line, "
                        f"heading {math.degrees(heading):+.1f}° off"
                    )
        elif f.kind == "arc":
            # path following: the reference is re-timed to the slider's projection onto the
            # arc, so a slider ahead of the clock is not taken as off the arc. On an arc an
            # along-track lead is a radial error in the turning frame, which the straight-line
            # model does not see: held to the clock, the MPC pushed at 2–3 ū, ran 30 mm ahead
            # and left the arc outwards (docs/control.md).
            s_proj = self._arc_progress(f, x)
            finished = s_proj >= f.length - self.goal_tol
            self.frame = replace(f, t0=t - s_proj / f.speed)
        else:
            target = f.heading0 + f.sign * f.length
            finished = abs(wrap_angle(x[2] - target)) <= self.rot_tol
        timed_out = (t - self._t_start) > self.timeout_factor * f.duration + self.timeout_slack
        if not (finished or timed_out):
            return TrajectoryEvent("tracking", f"segment {f.index} ({f.kind})")
        status = "segment_done" if finished else "segment_timeout"
        if f.index + 1 >= len(self.segments):
            self.done = True
            if missed:
                return TrajectoryEvent("goal_missed", f"beyond tolerance: {missed}")
            if finished:
                return TrajectoryEvent("goal_reached", "last segment finished")
            return TrajectoryEvent("segment_timeout", f"last segment {f.index} timed out")
        self._anchor(f.index + 1, x, t)
        what = "finished" if finished else "timed out"
        return TrajectoryEvent(status, f"segment {f.index} {what}; now {self.frame.kind}")

    # ------------------------------------------------------------------ references
    def ref_pose(self, t: float) -> Array:
        assert self.frame is not None
        return self.frame.ref_pose(t)

    def horizon_velocities(self, t: float, H: int, Ts: float) -> Array:
        """ẋ*_n for n = 0..H−1 at t + n·Ts, within the current segment."""
        assert self.frame is not None
        return np.array([self.frame.ref_velocity(t + n * Ts) for n in range(H)])

    def error(self, x_world, t: float, max_lead: float = math.inf) -> Array:
        """δx of ``x_world`` from the reference at t; on a line or an arc the slider's lead on
        the reference's clock (δx > 0) is capped at ``max_lead`` (a rotation's δx is not a
        lead: its reference does not move)."""
        assert self.frame is not None
        e = error_in_frame(np.asarray(x_world, dtype=float), self.ref_pose(t))
        if self.frame.kind != "rotate":
            e[0] = min(e[0], max_lead)
        return e

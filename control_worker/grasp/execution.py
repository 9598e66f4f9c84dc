"""Executing a grasp: close, lift, transport, place, release under tactile force control.

``GraspSession`` is the one place the grasp sequence is written; the control worker (over the
bus) and the in-process experiment both step it once per control period with the two fingers'
tactile readings and get back the gripper command: grip force and the gripper's commanded
motion (position, velocity, acceleration in W along minimum-jerk segments).

Phases (times in ``GraspMotionParams``): ``close`` (fingers close to the contact force),
``lift`` (straight up), ``transport`` (horizontal, to the place point), ``place`` (down),
``release`` (open), then done. The grip force comes from ``GraspForceController`` (f_ns + f_nd)
or, for the baseline, a fixed force.

The lift starts with a gentle lift-off: a smooth ramp to a low, constant speed through the
first millimetres, then a minimum-jerk move (quintic from that speed to rest) to the lift
height. Why: while the table still carries the fruit the grip is only the contact force; the
weight moves from the table to the pads over the support's compliance (a few mm, unknown to
the executor), and at full lift speed that happens in ~20 ms, faster than a lagged,
rate-limited gripper can follow — the fruit slips and the slip response overshoots. At a
constant low speed the load transfer rate is bounded whatever the compliance, and the static
part f_ns (which follows the measured load) keeps up without slip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_worker.grasp.force import (
    GraspForceCommand,
    GraspForceController,
    GraspForceParams,
    TactileReading,
)
from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import GraspParams, X_from_pose3d
from server.protocol import ExecResultMsg, GraspPlanMsg

PHASES = ("close", "lift", "transport", "place", "release", "done")


@dataclass(frozen=True)
class GraspApproach:
    """Where the gripper closes: the chosen pre-grasp pose moved in along z_G to the fruit."""

    X_WG: np.ndarray  # 4×4 grasp pose
    opening_m: float  # finger opening for the approach
    pre_distance_m: float  # approach length along z_G, from the pre-grasp pose


def grasp_approach(
    plan: GraspPlanMsg, grasp: GraspParams | None = None, gripper: GripperModel | None = None
) -> GraspApproach | None:
    """The approach of the plan's chosen candidate, or None when no grasp was chosen."""
    if plan.chosen is None or plan.width_m is None:
        return None
    r = (grasp or GraspParams()).sphere_radius_m
    X_pre = X_from_pose3d(plan.candidates[plan.chosen].X_WG)
    X_grasp = X_pre.copy()
    X_grasp[:3, 3] = X_pre[:3, 3] + r * X_pre[:3, 2]
    return GraspApproach(X_grasp, (gripper or GripperModel()).opening_for(plan.width_m), r)


@dataclass(frozen=True)
class GraspMotionParams:
    close_s: float = 0.25
    lift_m: float = 0.15
    # main lift after the lift-off, quintic: peak acceleration ≤ 5.77 · 0.15 / 0.8² ≈ 1.35 m/s²
    lift_s: float = 0.8
    liftoff_m: float = (
        0.006  # lifted at the slow speed (covers the table/fruit compliance, a few mm)
    )
    liftoff_speed_m_s: float = 0.03  # the load moves onto the pads at ≤ this speed / compliance
    liftoff_ramp_s: float = 0.05  # smooth ramp from rest to the lift-off speed
    transport_W: tuple[float, float] = (0.30, 0.0)  # m, horizontal displacement to the place point
    transport_s: float = 1.0  # peak acceleration 5.77 · 0.30 / 1.0² ≈ 1.7 m/s²
    place_s: float = 0.8
    release_s: float = 0.2
    control_period_s: float = 0.002  # tactile sensor / force loop rate (500 Hz)


def quintic_to_rest(
    p0: float, v0: float, p1: float, T: float, t: float
) -> tuple[float, float, float]:
    """Minimum-jerk move from (p0, v0, a = 0) to rest at p1 in time T: position, velocity,
    acceleration at t ∈ [0, T] (clamped)."""
    s = min(max(t / T, 0.0), 1.0)
    D, V = p1 - p0 - v0 * T, -v0 * T  # left to cover, velocity change (both in s units)
    c3, c4, c5 = 10 * D - 4 * V, -15 * D + 7 * V, 6 * D - 3 * V
    p = p0 + v0 * T * s + c3 * s**3 + c4 * s**4 + c5 * s**5
    v = (v0 * T + 3 * c3 * s**2 + 4 * c4 * s**3 + 5 * c5 * s**4) / T
    a = (6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3) / T**2
    return p, v, a


def min_jerk(s: float) -> tuple[float, float, float]:
    """Position, velocity, acceleration of the unit minimum-jerk profile at s ∈ [0, 1].

    Derivatives are per unit time (s runs from 0 to 1 over the move).
    """
    s = min(max(s, 0.0), 1.0)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    v = 30 * s**2 - 60 * s**3 + 30 * s**4
    a = 60 * s - 180 * s**2 + 120 * s**3
    return p, v, a


@dataclass(frozen=True)
class GripperCommand:
    force_n: float  # commanded grip force (0 = open)
    p_WG: tuple[float, float, float]  # gripper displacement from the grasp pose, m
    v_WG: tuple[float, float, float]
    a_WG: tuple[float, float, float]
    phase: str
    force: GraspForceCommand | None


class GraspSession:
    def __init__(
        self,
        plan: GraspPlanMsg | None = None,
        job_id: str = "",
        motion: GraspMotionParams | None = None,
        force: GraspForceParams | None = None,
        fixed_force_n: float | None = None,
        contact_force_n: float | None = None,
    ) -> None:
        self.plan = plan  # the approved grasp (pose, width): kept for the result and telemetry
        self.job_id = job_id
        self.m = motion or GraspMotionParams()
        self.fixed = fixed_force_n
        self.ctrl = GraspForceController(force, self.m.control_period_s)
        self.contact_force = contact_force_n if contact_force_n is not None else self.ctrl.p.f_min
        m = self.m
        if not 0.0 < 0.5 * m.liftoff_speed_m_s * m.liftoff_ramp_s <= m.liftoff_m < m.lift_m:
            raise ValueError("lift-off: need 0 < speed·ramp/2 <= liftoff_m < lift_m")
        # lift-off: the ramp covers speed·ramp/2, the cruise the rest of liftoff_m
        self._liftoff_s = 0.5 * m.liftoff_ramp_s + m.liftoff_m / m.liftoff_speed_m_s
        lift_s = self._liftoff_s + m.lift_s
        self._bounds = np.cumsum([m.close_s, lift_s, m.transport_s, m.place_s, m.release_s])
        self.t = 0.0
        self.peak_force = 0.0
        self.peak_slip_hat = 0.0
        self._last: GripperCommand | None = None

    @property
    def phase_ends_s(self) -> tuple[float, ...]:
        """End times of close, lift (lift-off included), transport, place, release."""
        return tuple(float(b) for b in self._bounds)

    @property
    def duration_s(self) -> float:
        return float(self._bounds[-1])

    @property
    def done(self) -> bool:
        return self.t >= self.duration_s

    def phase_at(self, t: float) -> str:
        i = int(np.searchsorted(self._bounds, t, side="right"))
        return PHASES[min(i, len(PHASES) - 1)]

    def _lift_at(self, t: float) -> tuple[float, float, float]:
        """Height, vertical velocity, acceleration at t after the lift starts (gentle lift-off,
        then the quintic to the lift height)."""
        m = self.m
        v0, tr = m.liftoff_speed_m_s, m.liftoff_ramp_s
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t < tr:  # speed follows the unit minimum-jerk profile from 0 to v0
            s = t / tr
            pp, vv, _ = min_jerk(s)
            return v0 * tr * (2.5 * s**4 - 3 * s**5 + s**6), v0 * pp, v0 / tr * vv
        if t < self._liftoff_s:
            return 0.5 * v0 * tr + v0 * (t - tr), v0, 0.0
        return quintic_to_rest(m.liftoff_m, v0, m.lift_m, m.lift_s, t - self._liftoff_s)

    def motion_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded gripper displacement, velocity, acceleration (W) at time t."""
        m, b = self.m, self._bounds
        lift = np.array([0.0, 0.0, m.lift_m])
        trans = np.array([m.transport_W[0], m.transport_W[1], 0.0])
        pz, vz, az = self._lift_at(t - b[0])
        p, v, a = np.array([0.0, 0.0, pz]), np.array([0.0, 0.0, vz]), np.array([0.0, 0.0, az])
        for start, dur, d in ((b[1], m.transport_s, trans), (b[2], m.place_s, -lift)):
            s = (t - start) / dur
            pp, vv, aa = min_jerk(s)
            p += pp * d
            if 0.0 <= s <= 1.0:
                v += vv / dur * d
                a += aa / dur**2 * d
        return p, v, a

    def step(self, left: TactileReading, right: TactileReading) -> GripperCommand:
        """One control period: the readings of this period → the command for the next one."""
        phase = self.phase_at(self.t)
        p, v, a = self.motion_at(self.t)
        fc: GraspForceCommand | None = None
        if phase == "close":
            # ramp to the contact force: load still on the table
            force = self.contact_force * min(1.0, self.t / (0.5 * self.m.close_s))
        elif phase in ("release", "done"):
            force = 0.0
        elif self.fixed is not None:
            force = self.fixed
        else:
            fc = self.ctrl.step(left, right)
            force = fc.f_n
            self.peak_slip_hat = max(self.peak_slip_hat, fc.v_slip_hat)
        self.peak_force = max(self.peak_force, force)
        cmd = GripperCommand(force, tuple(p), tuple(v), tuple(a), phase, fc)  # type: ignore[arg-type]
        self.t += self.m.control_period_s
        self._last = cmd
        return cmd

    def result(self, held: bool, reason: str, details: dict | None = None) -> ExecResultMsg:
        return ExecResultMsg(
            job_id=self.job_id,
            success=held,
            reason=reason,
            duration_s=self.t,
            details={"peak_force_n": self.peak_force, **(details or {})},
        )

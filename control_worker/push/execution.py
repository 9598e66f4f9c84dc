"""Executing an approved push: the per-period loop around the pushing MPC.

``PushSession`` is the one place the execution of a push is written; the control worker (over
the bus) and the in-process experiment both call ``step`` once per control period with the
tracked slider pose and the pusher tip position, and send back the world velocity it returns.

The plan's pusher start decides the pushed face, hence the slider frame S of the MPC (x_S along
the push, a = extent along it, b = face width). Tracked yaws of a box are ambiguous modulo π,
so θ_S is unwrapped against the previous period modulo π.

Measured delay (seed 001 §3.3: the delay comes from the vision pipeline): a tracked pose is
stamped with its frame's capture time. ``step`` takes that stamp; the state at capture (the
tracked pose and the pusher where it was then) goes to the controller with its age, which
carries it to the present through the commands that ran since (``PushController.step``), and
its FIFO then covers the actuation delay ``d``. A measurement of age 0 (lockstep, noisy truth)
is used unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from control_worker.push.control import ControlStep, PushController
from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import rot_WS
from server.protocol import ExecResultMsg, Pose2D, PushPlanMsg, TelemetryMsg, json_safe


@dataclass(frozen=True)
class PushExecParams:
    control: PushControlParams = PushControlParams()
    size_m: tuple[float, float] | None = (
        None  # object footprint (x, y extents); None: Table 4's a × b
    )
    target_tol_m: float = 0.012  # the push succeeds if it ends this close to the target
    start_tol_m: float = 0.03  # the tracked object must start this close to the plan's start


def face_of(plan: PushPlanMsg) -> int:
    """k such that the push runs along R(ψ + kπ/2) x̂ (from the plan's pusher start)."""
    d = np.asarray(plan.pusher_start_W) - np.array([plan.start.x, plan.start.y])
    d_B = rot_WS(plan.start.theta).T @ d
    # pusher on the −x_B face → push along +x_B (k = 0); on −y_B → +y_B (k = 1); …
    ang = float(np.arctan2(-d_B[1], -d_B[0]))
    return int(np.round(ang / (np.pi / 2))) % 4


class PushSession:
    def __init__(
        self,
        plan: PushPlanMsg,
        job_id: str = "",
        params: PushExecParams | None = None,
        controller: PushController | None = None,
    ) -> None:
        """``controller``: a built controller to reuse (the outcome band's Monte-Carlo runs, where
        building the QPs would cost more than a short run); its parameters must be
        ``params.control`` with this plan's face (a, b). Its state is reset at the first step."""
        self.plan, self.job_id = plan, job_id
        self.p = params or PushExecParams()
        c = self.p.control
        size = self.p.size_m or (tuple(plan.size_m) if plan.size_m else None) or (c.a, c.b)
        self.face = face_of(plan)
        a, b = (size[0], size[1]) if self.face % 2 == 0 else (size[1], size[0])
        self.control = replace(c, a=a, b=b)
        if controller is not None and controller.params != self.control:
            raise ValueError("the controller was built for other parameters than this push's")
        self.ctl = controller or PushController(self.control)
        self.ages_s: list[float] = []
        self._theta: float | None = None
        self._seq = 0
        self._t0: float | None = None
        self._last: ControlStep | None = None
        self._last_pose: np.ndarray | None = None
        self._failure = ""
        self.max_abs_py = 0.0

    @property
    def pusher_start_W(self) -> tuple[float, float]:
        """Where the approach move puts the pusher tip before the first step."""
        return float(self.plan.pusher_start_W[0]), float(self.plan.pusher_start_W[1])

    @property
    def done(self) -> bool:
        return bool(self._failure) or (self._last is not None and self._last.done)

    def _state(self, pose: tuple[float, float, float], p_WP: tuple[float, float]) -> np.ndarray:
        theta = pose[2] + self.face * np.pi / 2
        if self._theta is not None:
            theta = (
                self._theta
                + float(
                    np.arctan2(np.sin(2 * (theta - self._theta)), np.cos(2 * (theta - self._theta)))
                )
                / 2
            )
        self._theta = theta
        r = rot_WS(theta).T @ (np.asarray(p_WP, float) - np.asarray(pose[:2], float))
        return np.array([pose[0], pose[1], theta, r[1]])

    def step(
        self,
        slider_pose_W: tuple[float, float, float],
        p_WP: tuple[float, float],
        t: float,
        capture_s: float | None = None,
    ) -> tuple[np.ndarray, TelemetryMsg]:
        """(world pusher velocity command (m/s), telemetry) for this control period.

        ``slider_pose_W`` and ``p_WP`` are both at ``capture_s`` (the frame's capture stamp on
        the cell clock; None: now, ``t``); the measured delay ``t − capture_s`` is compensated
        through the commands that ran since, on top of the controller's actuation delay."""
        pose = tuple(float(v) for v in slider_pose_W)
        x = self._state(pose, p_WP)  # type: ignore[arg-type]
        age = 0.0 if capture_s is None else max(0.0, float(t) - float(capture_s))
        self.ages_s.append(age)
        if self._t0 is None:  # (nothing has run yet to carry the first measurement through)
            self._t0 = t
            off = float(np.hypot(pose[0] - self.plan.start.x, pose[1] - self.plan.start.y))
            if off > self.p.start_tol_m:
                self._failure = (
                    f"{self.plan.object_id} is {off * 1e3:.0f} mm from the plan's start pose"
                )
            else:
                wps = [
                    list(map(float, w))
                    for w in (self.plan.waypoints_W or [[self.plan.target.x, self.plan.target.y]])
                ]
                self.ctl.reset(x, wps, t)
        if self._failure:
            tel = self._telemetry(t, x, x, np.zeros(2), "ST", {}, {"stop": self._failure}, 0.0)
            return np.zeros(2), tel
        st = self.ctl.step(x, t, age)
        x = st.x_measured  # carried to the present
        self._last = st
        self._last_pose = np.array([x[0], x[1], x[2] - self.face * np.pi / 2])
        self.max_abs_py = max(self.max_abs_py, abs(float(x[3])))
        costs = {
            k: (None if v is None else float(v))
            for k, v in zip(("ST", "SL", "SR"), st.costs, strict=True)
        }
        statuses = dict(zip(("ST", "SL", "SR"), st.statuses, strict=True))
        tel = self._telemetry(t, x, st.x_ref, st.u, st.mode or "ST", costs, statuses, st.solve_ms)
        return np.asarray(st.v_WP, float), tel

    def delay_record(self) -> dict[str, float]:
        """The measured delays (capture → command), s: median and max over the push."""
        a = np.asarray(self.ages_s or [0.0])
        return {"measured_delay_s_p50": float(np.median(a)), "measured_delay_s_max": float(a.max())}

    def _progress(self, x: np.ndarray) -> float:
        L = max(self.plan.push_length_m, 1e-6)
        rem = float(np.hypot(self.plan.target.x - x[0], self.plan.target.y - x[1]))
        return float(np.clip(1.0 - rem / L, 0.0, 1.0))

    def _telemetry(self, t, x, x_ref, u, mode, costs, statuses, solve_ms) -> TelemetryMsg:  # noqa: ANN001
        self._seq += 1
        return TelemetryMsg(
            job_id=self.job_id,
            seq=self._seq,
            t_s=float(t),
            x=json_safe([float(v) for v in x]),
            x_ref=json_safe([float(v) for v in x_ref]),
            u=[float(u[0]), float(u[1])],
            mode=mode,
            costs=json_safe(costs),
            statuses=statuses,
            solve_ms=float(solve_ms),
            progress=self._progress(x),
        )

    def ended(self, periods: int, faults: list[str], details: dict[str, Any]) -> ExecResultMsg:
        """The result an executor reports when its loop ends: ``result()`` with the executor's
        ``details`` added, failed with the faults the cell raised during the push, or failed as
        unfinished when the loop stopped (``periods`` run) before the session was done."""
        res = self.result()
        merged = {**res.details, **details}
        if faults:
            update = {"success": False, "reason": "; ".join(faults), "details": merged}
        elif not self.done:
            reason = f"push not finished after {periods} periods"
            update = {"success": False, "reason": reason, "details": merged}
        else:
            update = {"details": merged}
        return res.model_copy(update=update)

    def result(self) -> ExecResultMsg:
        last, pose = self._last, self._last_pose
        final = (
            None
            if pose is None
            else Pose2D(x=float(pose[0]), y=float(pose[1]), theta=float(pose[2]))
        )
        duration = 0.0 if (last is None or self._t0 is None) else float(last.t - self._t0)
        if self._failure:
            return ExecResultMsg(
                job_id=self.job_id,
                success=False,
                reason=self._failure,
                duration_s=duration,
                final=final,
            )
        if last is None or pose is None:
            return ExecResultMsg(
                job_id=self.job_id, success=False, reason="the push never started", duration_s=0.0
            )
        err = float(np.hypot(pose[0] - self.plan.target.x, pose[1] - self.plan.target.y))
        ok = last.status == "goal_reached" and err <= self.p.target_tol_m
        reason = (
            f"reached the target ({err * 1e3:.1f} mm off)"
            if ok
            else f"{last.status}: {last.reason}; ended {err * 1e3:.1f} mm from the target"
        )
        return ExecResultMsg(
            job_id=self.job_id,
            success=ok,
            reason=reason,
            duration_s=duration,
            final=final,
            details={
                "final_error_m": err,
                "status": last.status,
                "max_abs_p_y_m": self.max_abs_py,
                "face": self.face,
                **self.delay_record(),
            },
        )

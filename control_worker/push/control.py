"""The pushing controller one control period at a time: trajectory → predictor → MPC.

``PushController`` is what the pick pipeline and the control worker drive::

    ctl = PushController(PushControlParams())
    ctl.reset(x0, waypoints=[(0.30, 0.0)], t0=0.0)
    while True:
        step = ctl.step(x_measured, t)      # every T_s
        send(step.v_WP)                     # world-frame planar pusher velocity (m/s)
        if step.done: break

Each period: filter the measured pose (``pose_filter_gain``, ``contact_filter_gain``), switch
segments on the state (re-anchoring the frame), predict the state d periods ahead through the
commands in flight (§3.3), take the reference d periods ahead too, solve the three QPs (§3.2,
Algorithm 1), and record the command in the FIFO.
States are world-frame ``[x, y, θ, p_y]`` (slider pose in W, contact position in S).
Nothing here raises on bad measurements: the step carries a safe-stop command and a reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control_worker.push.delay import DelayCompensator, MeasurementAge
from control_worker.push.identification import IdentEstimate, PushIdentifier
from control_worker.push.mpc import FamilyMPC
from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider, rot_WS
from control_worker.push.trajectory import Trajectory, error_in_frame

Array = NDArray[np.float64]

FAMILIES = ("ST", "SL", "SR")


@dataclass(frozen=True)
class ControlStep:
    """One period's command and its telemetry (``as_dict()`` is JSON-ready)."""

    t: float
    u: Array  # [v_n, v_t] slider frame (m/s)
    v_WP: Array  # the same as a world-frame planar pusher velocity (m/s)
    mode: str | None  # "ST" | "SL" | "SR"; None when stopped
    costs: tuple[float | None, float | None, float | None]  # per family ST, SL, SR
    statuses: tuple[str, str, str]
    solve_ms: float
    x_measured: Array  # [x, y, θ, p_y]
    x_predicted: Array  # x̂(k+d | k), from the filtered state
    x_ref: Array  # reference [x*, y*, θ*, p_y*] in W at time t
    error: Array  # measured deviation from x_ref in the reference frame
    segment: int
    done: bool
    # "tracking" | "goal_reached" | "goal_missed" | "safe_stop" | "segment_timeout" | "contact_lost"
    status: str
    reason: str

    def as_dict(self) -> dict[str, Any]:
        def fl(a: Array) -> list[float]:
            return [float(v) for v in a]

        return {
            "t": float(self.t),
            "u": fl(self.u),
            "v_WP": fl(self.v_WP),
            "mode": self.mode,
            "costs": dict(zip(FAMILIES, self.costs, strict=True)),
            "statuses": dict(zip(FAMILIES, self.statuses, strict=True)),
            "solve_ms": float(self.solve_ms),
            "x_measured": fl(self.x_measured),
            "x_predicted": fl(self.x_predicted),
            "x_ref": fl(self.x_ref),
            "error": fl(self.error),
            "segment": int(self.segment),
            "done": bool(self.done),
            "status": self.status,
            "reason": self.reason,
        }


class PushController:
    def __init__(self, params: PushControlParams | None = None, model: PusherSlider | None = None):
        self.params = params if params is not None else PushControlParams()
        self.model = model if model is not None else self.params.model()
        self.mpc = FamilyMPC(self.params, self.model)
        p = self.params
        self.delay = DelayCompensator(self.model, p.d, p.Ts, p.predictor_substeps)
        self.trajectory: Trajectory | None = None
        self._finished: tuple[str, str] | None = None
        self._x_est: Array | None = None
        self._jumped = False  # the last innovation was beyond filter_jump
        self._gains = np.array([p.pose_filter_gain] * 3 + [p.contact_filter_gain])  # x, y, θ, p_y
        self._executing = np.zeros(2)
        # online identification: the model in use follows its estimate (c, μ_p); the centre-
        # of-friction offset shifts the contact coordinate the model sees (p_y − o_y)
        self._model0 = self.model
        self.ident = PushIdentifier(p, self.model) if p.identify else None
        self._offset = 0.0
        # what ran in each past period (the delay line's output and its slide flag): a stamped
        # measurement is carried to the present through it, and the identifier reads the
        # capture with the command that ran before it; the period count places the captures
        self.age = MeasurementAge(self.model, p.Ts, p.predictor_substeps)
        self._k = 0
        self._ident_capture: int | None = None  # the period of the last frame identified on

    def reset(self, x0, waypoints: Sequence[Sequence[float]], t0: float = 0.0) -> None:
        """Start a push from state x0 through `waypoints` (world (x, y) points, m)."""
        p = self.params
        self.trajectory = Trajectory(
            waypoints,
            v=p.u_nom[0],
            alpha=p.alpha,
            goal_tol=p.goal_tol,
            rot_tol=p.rot_tol,
            timeout_factor=p.timeout_factor,
            timeout_slack=p.timeout_slack,
            line_hold=p.line_hold,
            min_turn=p.min_turn,
            end_lateral_tol=p.end_lateral_tol,
            end_heading_tol=p.end_heading_tol,
            end_overshoot=p.end_overshoot,
            turn_radius=p.turn_radius,
        )
        self.trajectory.start(np.asarray(x0, dtype=float), t0)
        self.delay.reset()
        self.mpc.reset()
        self._finished = None
        self._x_est = None
        self._jumped = False
        self._executing = np.zeros(2)  # world command running during the current period
        self.age.reset()
        self._k = 0
        self._ident_capture = None
        self._offset = 0.0
        if self.ident is not None:
            self.ident.reset()
            self._use_model(self._model0)

    @property
    def ident_estimate(self) -> IdentEstimate | None:
        """The identifier's current estimate (None with ``identify`` off)."""
        return None if self.ident is None else self.ident.estimate()

    def _use_model(self, model: PusherSlider) -> None:
        if model == self.model:
            return
        self.model = model
        self.delay.model = model
        self.age.model = model
        if self.params.ident_mpc:
            self.mpc.set_model(model)  # the QPs are updated in place

    def _identify(self, z: Array, age_periods: int) -> None:
        """Feed the identifier the measurement ``z`` as captured ``age_periods`` ago and the
        command that ran in the period before its capture (a measurement carried to the
        present by the model would feed the model's own motion back as data: on the model
        plant with c × 1.3 and μ_p × 0.8 it read μ_p +11.9 to +16.9 % on `disturbance`, seeds
        0–2, and +7.8 to +10.2 % from the captures). A frame seen again is not used twice,
        and a frame skipped breaks the tracks."""
        assert self.ident is not None
        capture, before = self._k - age_periods, self.age.ran(age_periods)
        if before is None or capture == self._ident_capture:
            return
        if self._ident_capture is not None and capture != self._ident_capture + 1:
            self.ident.restart()
        self._ident_capture = capture
        v_WP, slide = before
        u_S = rot_WS(float(z[2])).T @ v_WP
        if self.ident.observe(z, u_S, slide, in_contact=True):
            self._adopt()

    def _adopt(self) -> None:
        """Adopt the identifier's estimate when it is clear of the value in use: beyond
        ``ident_adopt_sigmas`` of its own spread, by ``ident_offset_step`` more for o_y, and
        by ``ident_min_change`` (relative) for c and μ_p (those with ``ident_adopt_model``)."""
        assert self.ident is not None
        p = self.params
        est, k = self.ident.estimate(), p.ident_adopt_sigmas
        # the offset moves the contact coordinate the MPC steers by: each wander of an
        # estimate still unsure of itself would be a slide. It moves only when it lies beyond
        # the estimate's band (by ident_offset_step), and only to the band's near edge: the
        # first clear estimate of the split table's offset was 13–14 mm against the 8–9 it
        # settled at, and adopted whole it cost a slide back
        gap, band = est.offset_y - self._offset, k * est.offset_sigma
        if abs(gap) - band > p.ident_offset_step:
            self._offset = est.offset_y - math.copysign(band, gap)
        if not p.ident_adopt_model:
            return

        def adopted(new: float, old: float, sigma: float) -> float:
            return new if abs(new - old) > max(p.ident_min_change * old, k * sigma) else old

        c = adopted(est.c, self.model.c, est.c_sigma)
        mu = adopted(est.mu_p, self.model.mu_p, est.mu_sigma)
        self._use_model(PusherSlider(self.model.a, self.model.b, mu, c=c))

    def _shift(self, x: Array, sign: float) -> Array:
        """x with its contact coordinate moved into (−1) or out of (+1) the centre-of-friction
        frame of the identified offset."""
        out = np.array(x, dtype=float)
        out[3] += sign * self._offset
        return out

    def _filter(self, z: Array) -> Array:
        """Blend the measurement with the model's prediction from the last estimate; a jump
        seen on two periods in a row is taken as measured."""
        p = self.params
        if self._x_est is None or p.pose_filter_gain >= 1.0:
            self._x_est = z.copy()
            return self._x_est
        prior = self._shift(
            self.model.integrate(
                self._shift(self._x_est, -1.0),
                self._executing,
                p.Ts,
                p.predictor_substeps,
                world=True,
            ),
            1.0,
        )
        r = z - prior
        r[2] = math.atan2(math.sin(r[2]), math.cos(r[2]))
        jump = bool(np.max(np.abs(r[[0, 1, 3]])) > p.filter_jump)
        if jump and self._jumped:
            self._x_est = z.copy()
        else:
            self._x_est = prior + self._gains * r
        self._jumped = jump
        return self._x_est

    def step(self, x_measured, t: float, age_s: float = 0.0) -> ControlStep:
        """One period at ``t`` from the state ``x_measured`` = [x, y, θ, p_y] measured
        ``age_s`` ago (a frame's capture stamp, seed 001 §3.3): it is carried to the present
        through the commands that ran since (``age``), and the FIFO then covers the actuation
        delay d; the identifier reads the capture itself. ``ControlStep.x_measured`` is the
        state carried to ``t``."""
        if self.trajectory is None:
            raise RuntimeError("PushController.step() before reset()")
        p, traj = self.params, self.trajectory
        self._k += 1
        z = np.asarray(x_measured, dtype=float).reshape(-1)
        if z.shape != (4,) or not np.all(np.isfinite(z)):
            return self._stop(z, t, "safe_stop", "bad measurement (not 4 finite numbers)", False)
        x = self.age.advance(z, age_s) if age_s > 0.0 else z
        if self._finished is not None:
            return self._stop(x, t, *self._finished, True)
        if abs(x[3]) > p.b / 2.0:
            self._finished = ("contact_lost", f"|p_y| = {abs(x[3]):.4f} m is beyond the face")
            return self._stop(x, t, *self._finished, True)
        if self.ident is not None:
            self._identify(z, self.age.periods(age_s))
        x_f = self._filter(x)
        event = traj.update(x_f, t)
        if traj.done:
            self._finished = (event.status, event.reason)
            return self._stop(x, t, *self._finished, True)
        x_hat = self._shift(self.delay.predict(self._shift(x_f, -1.0)), 1.0)
        t_pred = t + p.d * p.Ts
        dx0 = traj.error(self._shift(x_hat, -1.0), t_pred, p.max_lead)
        sol = self.mpc.solve(dx0, traj.horizon_velocities(t_pred, p.H, p.Ts), self._offset)
        if not sol.feasible:
            self._executing = self._push_command(np.zeros(2), False)
            return self._make(
                x,
                t,
                x_hat,
                np.zeros(2),
                np.zeros(2),
                sol.mode,
                sol.costs,
                sol.statuses,
                sol.solve_ms,
                False,
                "safe_stop",
                sol.reason,
            )
        v_WP = rot_WS(float(x_hat[2])) @ sol.u  # executed d periods from now, at θ̂
        self._executing = self._push_command(v_WP, sol.mode in ("SL", "SR"))
        status = "tracking"
        reason = event.reason if event.status == "tracking" else f"{event.status}: {event.reason}"
        return self._make(
            x,
            t,
            x_hat,
            sol.u,
            v_WP,
            sol.mode,
            sol.costs,
            sol.statuses,
            sol.solve_ms,
            False,
            status,
            reason,
        )

    # ------------------------------------------------------------------ helpers
    def _make(self, x, t, x_hat, u, v_WP, mode, costs, statuses, solve_ms, done, status, reason):
        traj = self.trajectory
        assert traj is not None
        ref = traj.ref_pose(t)
        x_ref = np.array([ref[0], ref[1], ref[2], 0.0])
        err = (
            error_in_frame(x, ref)
            if np.all(np.isfinite(x)) and x.shape == (4,)
            else np.full(4, np.nan)
        )
        return ControlStep(
            t=float(t),
            u=np.asarray(u, float),
            v_WP=np.asarray(v_WP, float),
            mode=mode,
            costs=tuple(costs),
            statuses=tuple(statuses),
            solve_ms=float(solve_ms),
            x_measured=x.copy(),
            x_predicted=np.asarray(x_hat, float),
            x_ref=x_ref,
            error=err,
            segment=traj.segment,
            done=done,
            status=status,
            reason=reason,
        )

    def _push_command(self, v_WP: Array, slide: bool) -> Array:
        """Queue a command in the delay line; returns the one executed in the next period
        (recorded, with whether it was a commanded slide, in what ran)."""
        executed = self.delay.push(v_WP, slide)
        self.age.record(executed, self.delay.executing_slide)
        return executed

    def _stop(self, x, t, status: str, reason: str, done: bool) -> ControlStep:
        self._executing = self._push_command(np.zeros(2), False)
        self.mpc.reset()
        xs = x if x.shape == (4,) else np.full(4, np.nan)
        return self._make(
            xs,
            t,
            xs,
            np.zeros(2),
            np.zeros(2),
            None,
            (None, None, None),
            ("skipped",) * 3,
            0.0,
            done,
            status,
            reason,
        )

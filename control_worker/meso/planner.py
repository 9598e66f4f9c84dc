"""The peg-in-slot planner of seed 000 §IV-E, composed of robust primitives.

Steps (world frame, DTP pushing along −x, slot horizontal at the goal):
1. robust y-translation (Fig. 7): a one-point sticking tilt (Lemma 1) then a to-two-contact
   push t² (Lemma 3) that stands the part back up against both tips; net y ≈ l_ag (1 − cos θ).
2. robust rotation to π/2 (Fig. 5 left): the STP held below-left, the DTP tips spread about the
   goal height; the part pivots on the STP until its short edge lies flat on both tips. The STP
   height sets the final y, which absorbs what step 1 could not remove within the x travel.
3. robust x-translation (two-point sticking, Lemma 2) into the slot.

Each step is synthesised by ``synthesis.first_admissible``: admissible at the predicted state
with nominal parameters, and (robust plans) in every maximal-uncertainty world, where the
pre-state box is the spread the previous step produced in its own extreme worlds (composition:
one step's post-condition set inside the next one's pre-condition set). The seed's closed-form
error bounds are checked before a plan is returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control_worker.meso.mechanics import Trajectory, Wall
from control_worker.meso.params import UM_PER_M, MesoParams, MesoUncertainty
from control_worker.meso.primitives import (
    STANDOFF_UM,
    PushStep,
    chi_ends_flush,
    chi_one_point_sticking,
    chi_to_two_contact,
    dtp_start,
    final_flush,
    first_two_point_step,
    lemma1_condition,
    run_step,
)
from control_worker.meso.synthesis import World, corner_worlds, first_admissible

# seed task (§IV-E, V-D), SI
SEED_START = (2060.4e-6, 92e-6, math.radians(5.0))
SEED_TOL_POSITION = 76e-6
SEED_TOL_THETA = math.radians(5.0)
WORKSPACE_X = (0.0, 5000e-6)  # reachable probe travel in front of the slot (m)
WORKSPACE_Y = (-1000e-6, 1000e-6)
WORKSPACE_THETA = math.radians(30.0)  # |θ| of a start the y-translation can stand up


@dataclass(frozen=True)
class SlotGeometry:
    """Horizontal slot open toward +x, centred on y = 0 (µm). Clearance is per side."""

    clearance: float = 120.0  # per side; the seed gives no slot drawing (our choice, configurable)
    x_entry: float = -750.0
    back_margin: float = 20.0  # behind the x tolerance, so a part inside tolerance never touches it

    def half_width(self, params: MesoParams) -> float:
        return params.part.hx + self.clearance

    def x_back(self, params: MesoParams, tol_x: float) -> float:
        return -params.part.hy - tol_x - self.back_margin

    def walls(self, params: MesoParams, tol_x: float) -> tuple[Wall, ...]:
        W, xb, xe = self.half_width(params), self.x_back(params, tol_x), self.x_entry
        far = 3000.0
        return (
            Wall((xb, W), (xe, W), (0.0, -1.0)),  # upper jaw, inner face
            Wall((xb, -W), (xe, -W), (0.0, 1.0)),  # lower jaw, inner face
            Wall((xb, -W), (xb, W), (1.0, 0.0)),  # back
            Wall((xe, W), (xe, W + far), (1.0, 0.0)),  # front faces of the jaws
            Wall((xe, -W - far), (xe, -W), (1.0, 0.0)),
        )

    def corners(self, params: MesoParams) -> tuple[tuple[float, float], ...]:
        W = self.half_width(params)
        return ((self.x_entry, W), (self.x_entry, -W))

    def as_dict(self, params: MesoParams, tol_x: float) -> dict:
        return {
            "x_entry_m": self.x_entry * 1e-6,
            "x_back_m": self.x_back(params, tol_x) * 1e-6,
            "half_width_m": self.half_width(params) * 1e-6,
            "clearance_m": self.clearance * 1e-6,
            "walls_m": [
                [[w.a[0] * 1e-6, w.a[1] * 1e-6], [w.b[0] * 1e-6, w.b[1] * 1e-6]]
                for w in self.walls(params, tol_x)
            ],
        }


@dataclass(frozen=True)
class MesoTask:
    """Start and goal poses X_WP (m, rad), tolerances. θ = 0 is the upright part, π/2 the slot."""

    start: tuple[float, float, float] = SEED_START
    goal: tuple[float, float, float] = (0.0, 0.0, math.pi / 2)
    tol_position: float = SEED_TOL_POSITION
    tol_theta: float = SEED_TOL_THETA
    slot: SlotGeometry = field(default_factory=SlotGeometry)

    def check(self) -> str | None:
        """Why the task is malformed, or None."""
        x, y, th = self.start
        if not all(
            math.isfinite(v) for v in (*self.start, *self.goal, self.tol_position, self.tol_theta)
        ):
            return "task values must be finite"
        if self.tol_position <= 0 or self.tol_theta <= 0:
            return (
                f"tolerances must be > 0 (got {self.tol_position * 1e6:g} µm,"
                f" {math.degrees(self.tol_theta):g}°)"
            )
        if (
            self.goal[0] != 0.0
            or self.goal[1] != 0.0
            or abs(math.remainder(self.goal[2] - math.pi / 2, math.pi)) > 1e-12
        ):
            return "the goal is the slot: (0, 0, π/2) in the world frame"
        if not (WORKSPACE_X[0] < x <= WORKSPACE_X[1]) or not (
            WORKSPACE_Y[0] <= y <= WORKSPACE_Y[1]
        ):
            return (
                f"start ({x * 1e6:.1f}, {y * 1e6:.1f}) µm is outside the workspace "
                f"x ∈ (0, {WORKSPACE_X[1] * 1e6:.0f}],"
                f" y ∈ [{WORKSPACE_Y[0] * 1e6:.0f}, {WORKSPACE_Y[1] * 1e6:.0f}] µm"
            )
        if abs(math.remainder(th, math.pi)) > WORKSPACE_THETA:
            return (
                f"start orientation {math.degrees(th):.1f}° is more than"
                f" {math.degrees(WORKSPACE_THETA):.0f}° from upright"
            )
        if self.slot.clearance <= 0:
            return "slot clearance must be > 0"
        return None


@dataclass(frozen=True)
class MesoPlan:
    """A plan: its pushes (with predicted configurations) and the bounds it was certified for."""

    success: bool
    reason: str
    steps: tuple[PushStep, ...]
    robust: bool
    predicted_final: tuple[float, float, float] | None  # µm, µm, rad
    error_bounds: tuple[float, float, float] | None  # half-widths of the final box (µm, µm, rad)
    task: MesoTask
    params: MesoParams
    bounds: MesoUncertainty
    checks: dict = field(default_factory=dict)  # the seed's closed-form conditions, by name

    def as_dict(self) -> dict:
        p = self.params
        tol_x = self.task.tol_position * UM_PER_M
        return {
            "success": self.success,
            "reason": self.reason,
            "robust": self.robust,
            "frame": (
                "world W: x right, y up, DTP pushes along -x;"
                " X_WP theta=0 upright part, pi/2 in the slot"
            ),
            "part": {"length_m": 2 * p.part.hy * 1e-6, "width_m": 2 * p.part.hx * 1e-6},
            "dtp": {"tip_spacing_m": p.tip_spacing * 1e-6},
            "slot": self.task.slot.as_dict(p, tol_x),
            "start_X_WP": {
                "x_m": self.task.start[0],
                "y_m": self.task.start[1],
                "theta_rad": self.task.start[2],
            },
            "goal_X_WP": {
                "x_m": self.task.goal[0],
                "y_m": self.task.goal[1],
                "theta_rad": self.task.goal[2],
            },
            "tolerances": {"position_m": self.task.tol_position, "theta_rad": self.task.tol_theta},
            "steps": [s.as_dict(p) for s in self.steps],
            "predicted_final_X_WP": None
            if self.predicted_final is None
            else {
                "x_m": self.predicted_final[0] * 1e-6,
                "y_m": self.predicted_final[1] * 1e-6,
                "theta_rad": self.predicted_final[2],
            },
            "error_bounds": None
            if self.error_bounds is None
            else {
                "x_m": self.error_bounds[0] * 1e-6,
                "y_m": self.error_bounds[1] * 1e-6,
                "theta_rad": self.error_bounds[2],
            },
            "checks": self.checks,
        }


# --- helpers -----------------------------------------------------------------------------------


def _theta_err(th: float, goal: float) -> float:
    return abs(math.remainder(th - goal, math.pi))  # the rectangle is symmetric under π


class _Ctx:
    """What every step's synthesis needs (internal units)."""

    def __init__(
        self, task: MesoTask, unc: MesoUncertainty, params: MesoParams, robust: bool, step_um: float
    ):
        self.task = task
        self.unc = unc
        self.params = params
        self.robust = robust
        self.step_um = step_um
        self.tol_p = task.tol_position * UM_PER_M
        self.tol_th = task.tol_theta
        self.walls = task.slot.walls(params, self.tol_p)
        self.corners = task.slot.corners(params)
        self.goal = np.array([task.goal[0] * UM_PER_M, task.goal[1] * UM_PER_M, task.goal[2]])

    def run(
        self, q: np.ndarray, step: PushStep, world: World | None = None, walls: bool = False
    ) -> Trajectory:
        if world is None:
            return run_step(
                q,
                step,
                self.params,
                self.walls if walls else (),
                self.corners if walls else (),
                step_um=self.step_um,
            )
        q0 = q + np.array(world.d_pose)
        return run_step(
            q0,
            step,
            world.params,
            self.walls if walls else (),
            self.corners if walls else (),
            np.array(world.dtp_err),
            np.array(world.stp_err),
            step_um=self.step_um,
        )

    def worlds(self, box: tuple[float, float, float], use_stp: bool) -> list[World]:
        return corner_worlds(self.params, self.unc, box, use_stp)

    def worlds_rel(self, box: tuple[float, float, float]) -> list[World]:
        """Rotation corners: only the contacts' heights relative to the part matter (STP and DTP
        errors each against the pose error), with μ, E and θ at their extremes; α = 0 since one
        tip pushes."""
        import itertools

        out = []
        e = self.unc.actuation + box[1]
        r = self.unc.damping_rel
        for mu, (fx, fth), es, eb, dth in itertools.product(
            sorted({self.unc.mu_lo, self.unc.mu_hi}),
            [(1 - r, 1 + r), (1 + r, 1 - r)],
            (-e, e),
            (-e, e),
            (-box[2], box[2]),
        ):
            p = self.params.with_(
                mu=mu,
                e_x=self.params.e_x * fx,
                e_y=self.params.e_y * fx,
                e_theta=self.params.e_theta * fth,
            )
            out.append(World(p, (box[0], 0.0, dth), (0.0, eb), (0.0, es)))
        return out


def _spread(finals: list[np.ndarray], nominal: np.ndarray) -> tuple[float, float, float]:
    d = np.array(
        [
            [f[0] - nominal[0], f[1] - nominal[1], math.remainder(f[2] - nominal[2], math.pi)]
            for f in finals
        ]
    )
    return tuple(float(v) for v in np.abs(d).max(axis=0))  # type: ignore[return-value]


def _sensed(unc: MesoUncertainty) -> tuple[float, float, float]:
    """The sensing box (x, y, θ): what is known of the pose when no extreme world was run."""
    return (unc.sense_pos, unc.sense_pos, unc.sense_theta)


def _post_box(
    cache: dict, u: Any, predicted: Any, fallback: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The spread of the extreme worlds' final poses for input ``u`` around ``predicted``.

    ``fallback`` when the robust test did not run for ``u`` (a nominal plan).
    """
    finals = cache.get(("finals", u), [])
    return _spread(finals, np.array(predicted)) if finals else fallback


FLUSH_EXTRA_UM = 80.0  # push beyond the nominal moment of two-point contact (covers slower worlds)


# --- step 1: y-translation ---------------------------------------------------------------------


def _ytrans_steps(
    ctx: _Ctx, q: np.ndarray, sA: float, sB: float, tilt: float, sign: int, speed: float
) -> tuple[PushStep, PushStep] | None:
    """Build the two pushes of a y-translation (None if the nominal tilt is never reached).

    sign = −1 lowers the part: the top tip tilts it clockwise from below the centre (the bottom
    tip hangs below the part), then the top tip touches first above the centre (t²).
    sign = +1 is the mirror image with the tips' roles swapped.
    """
    p = ctx.params
    ell = p.tip_spacing
    # phase A: active tip offset sA from the centre (below for sign −1)
    d2A = sA if sign < 0 else sA + ell  # world offset of the TOP tip
    top = dtp_start(q, d2A, p)
    th_target = q[2] + sign * tilt  # sign −1: clockwise (θ decreases)
    dur = (STANDOFF_UM + 1500.0) / speed
    stepA = PushStep(
        "y-translation", "tilt", (float(top[0]), float(top[1])), None, speed, dur, d2A, (0, 0, 0)
    )
    tr = ctx.run(q, stepA)
    if not tr.success:
        return None
    dth = sign * (tr.q[:, 2] - th_target)
    hit = np.nonzero(dth >= 0)[0]
    if hit.size == 0:
        return None
    i = int(hit[0])
    stepA = PushStep(
        "y-translation",
        "tilt",
        stepA.dtp_top,
        None,
        speed,
        float(tr.t[i]),
        d2A,
        (float(tr.q[i, 0]), float(tr.q[i, 1]), float(tr.q[i, 2])),
    )
    qA = np.array(stepA.predicted)
    return stepA, _flush_step(ctx, qA, sB, sign, speed)


def _flush_step(ctx: _Ctx, q: np.ndarray, sB: float, sign: int, speed: float) -> PushStep:
    """t²: the first tip touches at offset sB (top tip above for sign −1), then both tips."""
    p = ctx.params
    d2B = sB if sign < 0 else sB + p.tip_spacing
    top = dtp_start(q, d2B, p)
    dur = (STANDOFF_UM + 900.0) / speed
    step = PushStep(
        "y-translation",
        "to-two-contact",
        (float(top[0]), float(top[1])),
        None,
        speed,
        dur,
        d2B,
        (0, 0, 0),
    )
    tr = ctx.run(q, step)
    # stop FLUSH_EXTRA_UM after both tips touch at nominal: the x travel left for later steps
    i_flush = first_two_point_step(tr)
    if i_flush is not None:
        dur = min(dur, float(tr.t[i_flush + 1]) + FLUSH_EXTRA_UM / speed)
        tr = ctx.run(
            q, PushStep(step.primitive, step.phase, step.dtp_top, None, speed, dur, d2B, (0, 0, 0))
        )
    qf = tr.q_final
    return PushStep(
        step.primitive,
        step.phase,
        step.dtp_top,
        None,
        speed,
        dur,
        d2B,
        (float(qf[0]), float(qf[1]), float(qf[2])),
    )


def _ytrans_ok(
    ctx: _Ctx,
    q: np.ndarray,
    steps: tuple[PushStep, ...],
    sign: int,
    target_y: float,
    world: World | None,
    band: float,
    flush_only: bool = False,
) -> tuple[bool, np.ndarray | None]:
    qs = q
    for st in steps:
        tr = ctx.run(qs, st, world)
        if flush_only:
            if not chi_ends_flush(tr):
                return False, None
        elif st.phase == "tilt":
            active = "dtp_top" if sign < 0 else "dtp_bottom"
            if not chi_one_point_sticking(tr, active, sign):
                return False, None
        else:
            first = "dtp_top" if sign < 0 else "dtp_bottom"
            if not (chi_to_two_contact(tr, first) and final_flush(tr)):
                return False, None
        qs = tr.q_final
    if abs(qs[1] - target_y) > band:
        return False, qs
    return True, qs


def _plan_ytranslation(ctx: _Ctx, q: np.ndarray, box: tuple[float, float, float], x_budget: float):
    """Returns (steps, post box, checks) or a failure reason string."""
    p, unc = ctx.params, ctx.unc
    ell, hy = p.tip_spacing, p.part.hy
    speed = 140.0  # quasi-static: the motion does not depend on v_p, the fastest speed saves time
    want = ctx.goal[1] - q[1]
    sign = -1 if want < 0 else 1
    # the flush tip first touches where the tilted edge is ahead: sign −1 needs a clockwise
    # (θ < 0) part after the tilt; a start tilted the other way is handled by the tilt itself
    margin = 20.0
    # active-tip offsets (|s| from the centre): phase A below/above with the other tip off the part
    sA_lo, sA_hi = (
        (-(hy - margin), ell - hy - margin) if sign < 0 else (hy - ell + margin, hy - margin)
    )
    sB_lo, sB_hi = (margin, hy - margin) if sign < 0 else (-(hy - margin), -margin)
    worlds = ctx.worlds(box, use_stp=False) if ctx.robust else []
    checks: dict = {}

    def theory_dy(u):
        sA, sB, tilt = u
        return sign * (abs(sA) + abs(sB)) * (1 - math.cos(tilt))

    def cost(u):
        return abs(theory_dy(u) - want) / max(abs(want), 1.0) + 1e-3 * u[2]

    cache: dict = {}

    def nominal(u):
        sA, sB, tilt = u
        # Lemma 1 at the initial point, closed form: the active tip must stick before simulating
        if not lemma1_condition(q, sA, p):
            return False
        steps = _ytrans_steps(ctx, q, sA, sB, tilt, sign, speed)
        if steps is None:
            return False
        travel = sum(s.speed * s.duration for s in steps)
        if travel > x_budget:
            return False
        ok, qf = _ytrans_ok(
            ctx, q, steps, sign, q[1] + theory_dy(u), None, 1.0 + 0.05 * abs(theory_dy(u))
        )
        if ok:
            cache[u] = steps
        return ok

    def robust(u):
        steps = cache[u]
        y_nom = steps[-1].predicted[1]
        return _in_every_world(
            cache,
            u,
            worlds,
            lambda w: _ok_final(_ytrans_ok(ctx, q, steps, sign, y_nom, w, ctx.tol_p)),
        )

    res = first_admissible(
        (sA_lo, sB_lo, math.radians(0.5)),
        (sA_hi, sB_hi, math.radians(15.0)),
        unc.actuation,
        nominal,
        robust if ctx.robust else None,
        cost,
    )
    if res.success and res.u is not None:
        steps = cache[res.u]
        sA, sB, tilt = res.u
        l_ag = abs(sA) + abs(sB)
        checks.update(_seed_dy_bound(l_ag, tilt, unc, ctx.tol_p))
        post = _post_box(cache, res.u, steps[-1].predicted, _sensed(unc))
        checks["y_translation"] = {
            "l_ag_m": l_ag * 1e-6,
            "tilt_rad": tilt,
            "theory_dy_m": theory_dy(res.u) * 1e-6,
            "simulated_dy_m": (steps[-1].predicted[1] - q[1]) * 1e-6,
            "inputs_tried": res.tested,
            "robust_tested": res.robust_tested,
        }
        return steps, post, checks
    # fall back: stand the part up with a t² push alone (no y change asked for)
    return _plan_flush_only(ctx, q, box, res.reason)


def _plan_flush_only(ctx: _Ctx, q: np.ndarray, box, why: str):
    p, unc = ctx.params, ctx.unc
    hy = p.part.hy
    speed = 140.0
    # the tip that leads on the tilted edge touches first: θ > 0 puts the lower edge ahead
    sign = 1 if q[2] > 0 else -1
    # the first tip touches close to the centre (≤ ¼ of the part length): small lever, so it
    # sticks for every μ in the interval and the stand-up is predictable in y
    lo, hi = (-hy / 4, -20.0) if sign > 0 else (20.0, hy / 4)
    worlds = ctx.worlds(box, use_stp=False) if ctx.robust else []
    cache: dict = {}

    def nominal(u):
        st = _flush_step(ctx, q, u[0], sign, speed)
        ok, _ = _ytrans_ok(ctx, q, (st,), sign, st.predicted[1], None, 1e9, flush_only=True)
        if ok:
            cache[u] = st
        return ok

    def robust(u):
        st = cache[u]
        y_nom = st.predicted[1]
        return _in_every_world(
            cache,
            u,
            worlds,
            lambda w: _ok_final(_ytrans_ok(ctx, q, (st,), sign, y_nom, w, 1e9, flush_only=True)),
        )

    res = first_admissible(
        (lo,), (hi,), unc.actuation, nominal, robust if ctx.robust else None, lambda u: abs(u[0])
    )
    if not res.success or res.u is None:
        return f"no robust y-translation ({why}) and no robust t² push ({res.reason})"
    st = cache[res.u]
    post = _post_box(cache, res.u, st.predicted, _sensed(unc))
    checks = {
        "y_translation": {
            "note": (
                f"flush push only (stands the part up; may slide before both tips touch): {why}"
            ),
            "simulated_dy_m": (st.predicted[1] - q[1]) * 1e-6,
            "inputs_tried": res.tested,
            "robust_tested": res.robust_tested,
        }
    }
    return (st,), post, checks


def _seed_dy_bound(l_ag: float, th: float, unc: MesoUncertainty, tol_p: float) -> dict:
    """Seed §IV-E step 1: δy = max(δ1, δ2).

    Also the conditions s_p + δy < ε_p and l_ag > 2 s_p + 2 c_p.
    """
    s, c, st = unc.sense_pos, unc.actuation, unc.sense_theta
    base = l_ag * (1 - math.cos(th))
    d1 = abs(base - (l_ag - 2 * s - 2 * c) * (1 - math.cos(th - 2 * st)))
    d2 = abs(base - (l_ag + 2 * s + 2 * c) * (1 - math.cos(th + 2 * st)))
    dy = max(d1, d2)
    return {
        "seed_delta_y_m": dy * 1e-6,
        "seed_y_bound_ok": bool(s + dy < tol_p and l_ag > 2 * s + 2 * c),
    }


# --- step 2: rotation -----------------------------------------------------------------------


ROT_PUSH_UM = 1400.0  # DTP travel of the rotation: the part turns until the tip leaves its corner


def _rotation_step(ctx: _Ctx, q: np.ndarray, spread: float, shift: float, speed: float) -> PushStep:
    """STP held at the left face, the DTP's bottom tip ``spread`` higher on the right face (its
    top tip clears the part): the pair forms a couple that turns the part in place (Fig. 5 left).
    ``shift`` moves both contacts up, which moves where the part ends in y."""
    p = ctx.params
    from control_worker.meso.primitives import boundary_x

    y_stp = q[1] - spread / 2.0 + shift
    y_bottom = q[1] + spread / 2.0 + shift
    turned = np.array([q[0], q[1], q[2] + math.pi])  # max-x of the part turned by π = its min-x
    bx = boundary_x(turned, 2 * q[1] - y_stp, p.part)
    x_left = 2 * q[0] - bx if bx is not None else q[0] - p.part.hx
    stp = (float(x_left - STANDOFF_UM), float(y_stp))
    d2 = y_bottom + p.tip_spacing - q[1]  # top tip offset
    bxr = boundary_x(q, y_bottom, p.part)
    x_right = bxr if bxr is not None else q[0] + p.part.hx
    top = (float(x_right + STANDOFF_UM), float(q[1] + d2))
    dur = (STANDOFF_UM + ROT_PUSH_UM) / speed
    return PushStep("rotation", "rotate", top, stp, speed, dur, float(d2), (0, 0, 0))


def _plan_rotation(ctx: _Ctx, q: np.ndarray, box):
    """The rotation's y is aimed so that the x-translation's flush lands the part at the goal y."""
    p, unc = ctx.params, ctx.unc
    speed = 140.0
    goal_th = ctx.goal[2]
    th_max = ROBUST_FLUSH_MAX  # the x-translation's t² must be able to stand it up robustly
    worlds = ctx.worlds_rel(box) if ctx.robust else []
    x_min_after = ctx.task.slot.x_entry + p.part.hy + 30.0  # the turned part stays out of the slot
    cache: dict = {}

    def judge(step, world, band_y):
        tr = ctx.run(q, step, world, walls=True)
        if not tr.success or tr.wall_force > 0:
            return None
        qf = tr.q_final
        if _theta_err(qf[2], goal_th) > th_max or math.remainder(qf[2] - goal_th, math.pi) > 0:
            return None  # must stop short of π/2 (the flush turns it on, counter-clockwise)
        if qf[0] < x_min_after:
            return None
        return qf

    # for a given spread, the shift that puts the nominal part at the goal y after the rotation
    # AND the insertion's flush (Δy is monotonic in the shift: secant steps on the nominal model)
    def solve_shift(spread):
        def y_after(shift):
            tr = ctx.run(q, _rotation_step(ctx, q, spread, shift, speed))
            if not tr.success:
                return math.nan
            return tr.q_final[1] + _insert_dy(ctx, tr.q_final)

        s0, s1 = 0.0, 60.0
        y0, y1 = y_after(s0), y_after(s1)
        for _ in range(3):
            if not (math.isfinite(y0) and math.isfinite(y1)) or y1 == y0:
                return math.nan
            s0, y0, s1 = s1, y1, s1 + (ctx.goal[1] - y1) * (s1 - s0) / (y1 - y0)
            y1 = y_after(s1)
            if abs(y1 - ctx.goal[1]) < 0.5:
                break
        return s1

    def nominal(u):
        shift = solve_shift(u[0])
        if not math.isfinite(shift):
            return False
        st = _rotation_step(ctx, q, u[0], shift, speed)
        qf = judge(st, None, 2.0)
        if qf is None:
            return False
        cache[u] = PushStep(
            st.primitive,
            st.phase,
            st.dtp_top,
            st.stp,
            st.speed,
            st.duration,
            st.d2,
            (float(qf[0]), float(qf[1]), float(qf[2])),
        )
        cache[("shift", u)] = shift
        return True

    def robust(u):
        st = cache[u]
        return _in_every_world(cache, u, worlds, lambda w: judge(st, w, 0.6 * ctx.tol_p))

    # cheapest first = the smallest spread: it turns the part furthest (least tilt left for the
    # insertion's stand-up), but the closer it gets to the wedge limit the likelier a jam
    res = first_admissible(
        (2 * p.part.hx + 20.0,),
        (2 * p.part.hx + 140.0,),
        unc.actuation,
        nominal,
        robust if ctx.robust else None,
        lambda u: u[0],
    )
    if not res.success or res.u is None:
        return f"no robust rotation: {res.reason}"
    st = cache[res.u]
    post = _post_box(cache, res.u, st.predicted, _sensed(unc))
    s, c = unc.sense_pos, unc.actuation
    # seed (6) and (7), our reading: the couple's arm must exceed the part width by the position
    # errors of both contacts, and the final tilt bound must allow the robust x push
    eps = _theta_err(st.predicted[2], goal_th) + post[2]
    checks = {
        "rotation": {
            "couple_spread_m": res.u[0] * 1e-6,
            "shift_m": cache[("shift", res.u)] * 1e-6,
            "seed_6_separation_ok": bool(res.u[0] >= 2 * p.part.hx + 2 * s + 2 * c),
            "seed_7_eps_theta_rad": eps,
            "seed_7_ok": bool(eps < th_max),
            "inputs_tried": res.tested,
            "robust_tested": res.robust_tested,
        }
    }
    return (st,), post, checks


# --- step 3: x-translation ---------------------------------------------------------------------

ROBUST_FLUSH_MAX = math.radians(15.0)  # largest tilt the insertion's t² is asked to remove


def _insert_step(ctx: _Ctx, q: np.ndarray, d2: float, speed: float) -> PushStep:
    """``d2``: top-tip height above the centre of the part's right end face (the face the tips
    flush), which sits hy·cos θ below the part centre while the part is still tilted."""
    p = ctx.params
    face_y = q[1] - p.part.hy * math.cos(q[2])
    top = dtp_start(q, face_y + d2 - q[1], p)
    # after the t² flush the part translates with the tips: travel = gap + x distance to the goal
    travel = (top[0] - (q[0] + p.part.hy)) + (q[0] - ctx.goal[0])
    return PushStep(
        "x-translation",
        "insert",
        (float(top[0]), float(top[1])),
        None,
        speed,
        travel / speed,
        d2,
        (0, 0, 0),
    )


def _plan_insertion(ctx: _Ctx, q: np.ndarray, box, nominal_only_probe: bool = False):
    p, unc = ctx.params, ctx.unc
    speed = 140.0
    hx, ell = p.part.hx, p.tip_spacing
    worlds = ctx.worlds(box, use_stp=False) if ctx.robust else []
    goal = ctx.goal
    cache: dict = {}

    def judge(st, world):
        tr = ctx.run(q, st, world, walls=True)
        if not chi_ends_flush(tr) or tr.wall_force > 0:
            return None
        qf = tr.q_final
        if (
            max(abs(qf[0] - goal[0]), abs(qf[1] - goal[1])) > ctx.tol_p
            or _theta_err(qf[2], goal[2]) > ctx.tol_th
        ):
            return None
        return qf

    def nominal(u):
        st = _insert_step(ctx, q, u[0], speed)
        tr = ctx.run(q, st, None, walls=False)
        # stretch the push so that the nominal part ends exactly at the goal x
        if tr.success:
            extra = tr.q_final[0] - goal[0]
            st = PushStep(
                st.primitive,
                st.phase,
                st.dtp_top,
                None,
                speed,
                max(st.duration + extra / speed, 0.0),
                st.d2,
                (0, 0, 0),
            )
        qf = judge(st, None)
        if qf is None:
            return False
        cache[u] = PushStep(
            st.primitive,
            st.phase,
            st.dtp_top,
            None,
            st.speed,
            st.duration,
            st.d2,
            (float(qf[0]), float(qf[1]), float(qf[2])),
        )
        return True

    def robust(u):
        return _in_every_world(cache, u, worlds, lambda w: judge(cache[u], w))

    lo, hi = ell - hx + 10.0, hx - 10.0  # both tips on the short edge
    if lo > hi:
        return "the DTP tips do not fit on the part's short edge"
    res = first_admissible(
        (lo,),
        (hi,),
        unc.actuation,
        nominal,
        robust if ctx.robust else None,
        lambda u: abs(u[0] - ell / 2),
    )
    if not res.success or res.u is None:
        return f"no robust x-translation: {res.reason}"
    st = cache[res.u]
    post = _post_box(cache, res.u, st.predicted, (0.0, 0.0, 0.0))
    checks = {
        "x_translation": {
            "d2_m": res.u[0] * 1e-6,
            "seed_5_two_point_ok": bool(math.tan(unc.misalign) < unc.mu_lo),
            "inputs_tried": res.tested,
            "robust_tested": res.robust_tested,
        }
    }
    return (st,), post, checks


def _insert_dy(ctx: _Ctx, q_rot_end: np.ndarray) -> float:
    """y change of the nominal insertion (its t² flush) from a rotation's end state."""
    st = _insert_step(ctx, q_rot_end, ctx.params.tip_spacing / 2, 140.0)
    tr = ctx.run(q_rot_end, st)
    return float(tr.q_final[1] - q_rot_end[1]) if tr.success else 0.0


# --- the planner -------------------------------------------------------------------------------


def _in_every_world(cache: dict, u: Any, worlds: Any, final_in: Any) -> bool:
    """Whether input ``u`` is admissible in every extreme world: ``final_in(w)`` is the final
    configuration in world ``w`` (None: the step fails there). The finals are kept in
    ``cache[("finals", u)]``, where the post-step box is read from."""
    finals = []
    for w in worlds:
        qf = final_in(w)
        if qf is None:
            return False  # one world is enough to refuse u
        finals.append(qf)
    cache[("finals", u)] = finals
    return True


def _ok_final(res: tuple[bool, Any]) -> Any:
    """The final configuration of an ``(ok, final)`` check, None when it failed."""
    ok, qf = res
    return qf if ok else None


def plan_assembly(
    task: MesoTask,
    bounds: MesoUncertainty,
    params: MesoParams | None = None,
    robust: bool = True,
    step_um: float = 4.0,
) -> MesoPlan:
    """Plan the peg-in-slot pushes from the sensed start. ``robust=False`` builds the nominal
    plan (same primitives, inputs admissible at nominal values only)."""
    params = params or MesoParams()
    bad = task.check() or bounds.check()
    if bad:
        return MesoPlan(False, bad, (), robust, None, None, task, params, bounds)
    ctx = _Ctx(task, bounds, params, robust, step_um)
    q0 = np.array([task.start[0] * UM_PER_M, task.start[1] * UM_PER_M, task.start[2]])
    # the couple rotation moves the part ≥ (L − W)/2 toward the slot and the turned part must stay
    # clear of the jaws: a start closer than that has no plan with these primitives
    x_min = (
        task.slot.x_entry
        + params.part.hy
        + 30.0
        + (params.part.hy - params.part.hx)
        + 2 * STANDOFF_UM
    )
    if q0[0] < x_min:
        return MesoPlan(
            False,
            f"no robust plan: the start is too close to the slot to turn the part "
            f"(x must be ≥ {x_min:.0f} µm, got {q0[0]:.0f} µm)",
            (),
            robust,
            None,
            None,
            task,
            params,
            bounds,
        )
    box = (bounds.sense_pos, bounds.sense_pos, bounds.sense_theta)
    checks: dict = {}
    steps: list[PushStep] = []
    # x travel the y-translation may use: leave the rotation (≥ (L − W)/2 + push) and the slot entry
    x_budget = (
        q0[0]
        - (task.slot.x_entry + params.part.hy + 30.0)
        - (params.part.hy - params.part.hx)
        - 1000.0
    )
    out1 = _plan_ytranslation(ctx, q0, box, max(x_budget, 0.0))
    if isinstance(out1, str):
        return MesoPlan(False, out1, (), robust, None, None, task, params, bounds, checks)
    st1, box1, c1 = out1
    checks.update(c1)
    if "note" in c1.get("y_translation", {}):
        # no y-translation moves the part toward the goal within the x travel: the stand-up push
        # alone would only spend x travel the insertion's flush needs, and the couple rotation
        # accepts a tilted start, so the plan starts with the rotation (the STP height sets y)
        checks["y_translation"]["skipped"] = True
        q = q0.copy()
    else:
        steps += st1
        box = box1
        q = np.array(steps[-1].predicted)
    for stage in (_plan_rotation, _plan_insertion):  # each starts where the previous one ends
        out = stage(ctx, q, _inflate(box))
        if isinstance(out, str):
            return MesoPlan(
                False, out, tuple(steps), robust, None, None, task, params, bounds, checks
            )
        st, box, c = out
        steps += st
        checks.update(c)
        q = np.array(steps[-1].predicted)
    qf = steps[-1].predicted
    reason = "robust plan" if robust else "nominal plan (not checked against the uncertainties)"
    if robust:
        seed_ok = all(
            v
            for sec in checks.values()
            if isinstance(sec, dict)
            for k, v in sec.items()
            if k.endswith("_ok")
        )
        seed_ok = seed_ok and checks.get("seed_y_bound_ok", True)
        if not seed_ok:
            failed = [
                f"{k}"
                for sec in checks.values()
                if isinstance(sec, dict)
                for k, v in sec.items()
                if k.endswith("_ok") and not v
            ]
            return MesoPlan(
                False,
                f"the seed's error bounds fail: {', '.join(failed)}",
                tuple(steps),
                robust,
                qf,
                box,
                task,
                params,
                bounds,
                checks,
            )
    return MesoPlan(True, reason, tuple(steps), robust, qf, box, task, params, bounds, checks)


def _inflate(box: tuple[float, float, float]) -> tuple[float, float, float]:
    """Extreme-world spreads are sampled, not a certificate.

    So add 10 % and a floor of 0.5 µm / 0.01°.
    """
    return (1.1 * box[0] + 0.5, 1.1 * box[1] + 0.5, 1.1 * box[2] + math.radians(0.01))

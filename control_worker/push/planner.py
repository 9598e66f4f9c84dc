"""Planning a push that clears a grasp (seed 001, Section 4 / Figure 5), with an outcome band.

When no grasp of the fruit is feasible:

1. **Obstacle.** The seed pushes the brick closest to the fruit's centre; that is the default
   order. If no push of that brick helps, the next closest blocking brick is tried.
2. **Target search.** For each face of the brick (push along the face normal, so the MPC
   tracks the straight line it is linearised about) and each push length in
   ``distances_m``, the target pose is checked in order of cost (shorter first): the pusher's
   start point and the gripper above it clear of everything else, the slider's swept area
   (its footprint along the straight path) clear of every other object by ``clearance_m``,
   the target inside the workspace, and the grasp of the fruit re-selected with the brick at
   its target. The first length that makes the grasp feasible wins (ties: the face with the
   larger grasp clearance). If none makes it feasible, a push that leaves fewer objects in the
   way of some grasp (or clearly more room) is returned as a partial step — another push
   follows after the next perception — or the reason why no push helps.
3. **Outcome band.** The plan is run in closed loop ``band_runs`` (16) times: the real
   ``PushController`` against the pusher–slider model with parameters and noise drawn from
   the uncertainty bounds (pose noise, μ_p mismatch, limit-surface constant c mismatch — the
   quasi-static kinematics depend on μ_ss only through c — actuation delay, and the error of
   the estimated start pose the plan was made on). A run is
   executed as the executor does it: ``PushSession`` from the pusher start behind the face,
   through the approach, judged by the session's own verdict (the trajectory's end test on
   line, heading and distance, ``PushExecParams.target_tol_m``) and collision-free or not;
   the success fraction comes with its 95 % Wilson interval. A band that touches another
   object, or whose interval's lower bound is below ``min_band_success``, flags the plan.
   The band's controller is the executing one; ``band_subsample`` > 1 makes it decide every
   that many periods, a cheaper and coarser prediction (H, d, H_m and the filter gains scaled
   to keep their durations; the simulated world keeps the executing period and exact delays).

All geometry comes from ``control_worker.grasp.selection`` (one obstacle model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray

from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import (
    GraspParams,
    GraspSelection,
    SceneGeometry,
    clearance,
    reselect_with_moved,
    select_grasp,
    yaw_of,
)
from control_worker.push.control import PushController
from control_worker.push.execution import PushExecParams, PushSession
from control_worker.push.params import PushControlParams
from control_worker.push.pusher_slider import PusherSlider, rot_WS
from server.protocol import OutcomeBand, Pose2D, PushPlanMsg

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PushPlannerParams:
    distances_m: tuple[float, ...] = (0.03, 0.05, 0.07, 0.09, 0.11, 0.13, 0.15)
    clearance_m: float = 0.008  # pushed brick vs every other object, along the swept area
    min_gap_m: float = 0.002  # … or, for a brick already closer than that, never below this
    pusher_clearance_m: float = 0.006  # pusher tip (and gripper) vs other objects at the start
    push_height_m: float = 0.025  # height of the pusher tip above the table while pushing
    standoff_m: float = 0.005  # the pusher starts this far behind the face, then moves in (guarded)
    workspace_lo: tuple[float, float] = (-0.5, -0.4)  # slider centre must stay in this box (W)
    workspace_hi: tuple[float, float] = (0.5, 0.4)
    min_gain_m: float = 0.004  # a partial push must improve the best grasp clearance by this
    grasp_margin_m: float = 0.004  # a push counts as freeing the grasp only with this much more
    # clearance than the grasp check needs (the push ends a few mm off its target)
    # --- outcome band (docs/pick.md "Outcome band")
    # Monte-Carlo runs: 16 give a 95 % Wilson interval no wider than ±0.23 around the fraction
    band_runs: int = 16
    # the band's controller decides every band_subsample periods with H, d, H_m and the filter
    # gains scaled to keep their durations (the world keeps the executing period and its exact
    # delays); 1 = the executing controller: 1.7 s CPU a band (bench band), a plan's median
    # 3.7 s. At 4 a plan's median is 0.76 s, but the coarser controller flags more of the pushes
    # that succeed (docs/pick.md, `pushpick sim band-calibration --subsample 4`)
    band_subsample: int = 1
    band_seed: int = 0
    band_confidence: float = 0.95  # of the success interval
    pose_noise_xy_m: float = 0.001  # σ of the tracked slider position
    pose_noise_theta_rad: float = 0.01
    # σ of the error of the estimated start pose the plan is made on (the scene estimate): a
    # run's slider starts off the planned pose by a draw of it, so the pusher meets the face
    # off the planned contact point and the line starts displaced, as an execution does
    start_noise_xy_m: float = 0.002
    start_noise_theta_rad: float = 0.01
    mu_p_range: tuple[float, float] = (0.13, 0.25)  # around Table 4's 0.19
    c_scale_range: tuple[float, float] = (0.85, 1.15)  # limit-surface constant mismatch
    delay_periods: tuple[int, ...] = (2, 3, 4)  # true actuation delay (controller compensates 3)
    # a plan is flagged when the lower bound of its success interval is below this
    min_band_success: float = 0.6
    max_band_s: float = 120.0  # a run ends after this long (s) whatever its state


@dataclass(frozen=True)
class PushCandidate:
    object_id: str
    face: int  # k: push along R(ψ + kπ/2) x̂; the pusher sits on the opposite face
    distance_m: float
    start: Array  # (x, y, ψ) of the object
    target: Array
    pusher_start_W: Array
    grasp: GraspSelection
    grasp_clearance_m: float
    size: Array  # the object's box extents (x, y, z)


@dataclass(frozen=True)
class BandWorld:
    """One Monte-Carlo draw of the world a band run pushes in."""

    mu_p: float  # pusher–slider friction
    c_scale: float  # limit-surface constant / the model's
    delay_periods: int  # actuation delay in periods of the executing controller
    seed: int  # of the run's tracker noise
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # true − planned start (x, y, ψ)


@dataclass(frozen=True)
class BandResult:
    trajectories: list[Array]  # per run (N, 3) object poses
    success: list[bool]
    collides_with: list[str]
    nominal: Array
    nominal_pusher: Array
    duration_s: float
    success_interval: tuple[float, float] = (0.0, 1.0)  # Wilson score, band_confidence
    subsample: int = 1  # the band's controller decided every `subsample` control periods
    reasons: list[str] = field(default_factory=list)  # per run: the executor's verdict

    @property
    def success_fraction(self) -> float:
        return float(np.mean(self.success)) if self.success else 0.0


@dataclass(frozen=True)
class PushPlan:
    success: bool
    reason: str
    candidate: PushCandidate | None = None
    band: BandResult | None = None
    partial: bool = False
    flagged: bool = False
    flag_reason: str = ""
    waypoints_W: list[Array] = field(default_factory=list)

    def to_msg(self) -> PushPlanMsg:
        c, b = self.candidate, self.band
        if c is None:
            z = Pose2D(x=0.0, y=0.0, theta=0.0)
            return PushPlanMsg(
                object_id="",
                start=z,
                target=z,
                pusher_start_W=[0.0, 0.0],
                waypoints_W=[],
                pusher_path_W=[],
                predicted=[],
                push_length_m=0.0,
                expected_duration_s=0.0,
                success=False,
                reason=self.reason,
            )
        band = None
        nominal: list[Pose2D] = []
        pusher: list[list[float]] = []
        duration = c.distance_m / PushControlParams().u_nom[0]
        if b is not None:
            band = OutcomeBand(
                trajectories=[_poses(t) for t in b.trajectories],
                success_fraction=b.success_fraction,
                success_interval=b.success_interval if b.success else None,
                runs=len(b.success),
                collides_with=b.collides_with,
            )
            nominal = _poses(b.nominal)
            pusher = [[float(p[0]), float(p[1])] for p in b.nominal_pusher]
            duration = b.duration_s
        return PushPlanMsg(
            object_id=c.object_id,
            start=_pose(c.start),
            target=_pose(c.target),
            pusher_start_W=[float(v) for v in c.pusher_start_W],
            waypoints_W=[[float(v) for v in w] for w in self.waypoints_W],
            pusher_path_W=pusher,
            predicted=nominal,
            band=band,
            push_length_m=float(c.distance_m),
            expected_duration_s=float(duration),
            flagged=self.flagged,
            flag_reason=self.flag_reason,
            success=self.success,
            reason=self.reason,
            size_m=[float(c.size[0]), float(c.size[1])],
        )


def _pose(p: Array) -> Pose2D:
    return Pose2D(x=float(p[0]), y=float(p[1]), theta=float(p[2]))


def _poses(traj: Array, max_points: int = 40) -> list[Pose2D]:
    step = max(1, int(np.ceil(len(traj) / max_points)))
    idx = list(range(0, len(traj), step))
    if idx[-1] != len(traj) - 1:
        idx.append(len(traj) - 1)
    return [_pose(traj[i]) for i in idx]


# ---------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------


def face_frame(psi: float, size: Array, face: int) -> tuple[float, float, float]:
    """(θ_S, a, b) of the slider frame for a push along R(ψ + kπ/2) x̂: a is the extent along
    the push, b the width of the pushed face."""
    theta = psi + face * np.pi / 2
    a, b = (size[0], size[1]) if face % 2 == 0 else (size[1], size[0])
    return float(theta), float(a), float(b)


def footprint_points(xy: Array, psi: float, size: Array, n: int = 10) -> Array:
    """Points on the sides of an upright box (for swept-area checks), in W."""
    hx, hy, hz = size / 2
    s = np.linspace(-1, 1, n)
    ring = np.concatenate(
        [
            np.stack([s * hx, np.full(n, hy)], 1),
            np.stack([s * hx, np.full(n, -hy)], 1),
            np.stack([np.full(n, hx), s * hy], 1),
            np.stack([np.full(n, -hx), s * hy], 1),
        ]
    )
    R = rot_WS(psi)
    ring_W = ring @ R.T + xy
    zs = np.array([0.2, 0.5, 0.9]) * 2 * hz
    return np.concatenate([np.column_stack([ring_W, np.full(len(ring_W), z)]) for z in zs])


def _X(xy: Array, psi: float, z: float) -> Array:
    X = np.eye(4)
    X[:2, :2] = rot_WS(psi)
    X[:3, 3] = (xy[0], xy[1], z)
    return X


# ---------------------------------------------------------------------------------------------
# Planner
# ---------------------------------------------------------------------------------------------


class PushPlanner:
    def __init__(
        self,
        params: PushPlannerParams | None = None,
        control: PushControlParams | None = None,
        gripper: GripperModel | None = None,
        grasp: GraspParams | None = None,
    ) -> None:
        self.p = params or PushPlannerParams()
        self.control = control or PushControlParams()
        self.gripper = gripper or GripperModel()
        self.grasp_params = grasp or GraspParams()

    # -- which object ---------------------------------------------------------------------------

    def obstacle_order(
        self, geom: SceneGeometry, target_id: str, blocked: GraspSelection
    ) -> list[str]:
        """Pushable objects, closest to the fruit's centre first (the seed's choice)."""
        c = geom.X_WO[target_id][:3, 3]
        pushable = [k for k, kind in geom.kinds.items() if kind == "brick" and k != target_id]
        pushable.sort(key=lambda k: float(np.linalg.norm(geom.X_WO[k][:2, 3] - c[:2])))
        return pushable

    # -- checks ---------------------------------------------------------------------------------

    def _swept_clear(
        self, geom: SceneGeometry, obj: str, start: Array, target: Array, size: Array
    ) -> tuple[bool, str]:
        others = [o for o in geom.without(obj) if o.shape != "table"]
        # a brick that already sits closer than clearance_m may slide along (not towards) its
        # neighbour: it must then keep its present gap less 1 mm, and never less than 2 mm
        d0, _ = clearance(footprint_points(start[:2], float(start[2]), size), others)
        need = max(min(self.p.clearance_m, d0 - 0.001), self.p.min_gap_m)
        for s in np.linspace(0.0, 1.0, 8)[1:]:
            xy = start[:2] + s * (target[:2] - start[:2])
            d, per = clearance(footprint_points(xy, float(start[2]), size), others)
            if d < need:
                hit = min(per, key=lambda k: per[k])
                return False, f"swept area of {obj} comes within {max(d, 0) * 1e3:.0f} mm of {hit}"
        return True, ""

    def _pusher_clear(
        self, geom: SceneGeometry, obj: str, p_tip: Array, push_dir: Array
    ) -> tuple[bool, str]:
        """Pusher tip at the start with the gripper above it (vertical, extension down), turned
        about the extension to the first of 8 headings that clears every other object (the
        fingers stand above the pushed object's top by construction of the extension)."""
        others = [o for o in geom.without(obj) if o.shape != "table"]
        g = self.gripper
        opening = g.min_opening_m
        tip_G = g.pusher_tip_G(opening)
        pts_G = g.points_G(opening)
        z = np.array([0.0, 0.0, -1.0])
        base = float(np.arctan2(-push_dir[1], -push_dir[0]))  # preferred: the other finger trails
        worst = ""
        for k in range(8):
            phi = base + k * np.pi / 4
            y = np.array([np.cos(phi), np.sin(phi), 0.0])
            R = np.column_stack([np.cross(y, z), y, z])
            p_G = np.array([p_tip[0], p_tip[1], self.p.push_height_m]) - R @ tip_G
            d, per = clearance(pts_G @ R.T + p_G, others)
            if d >= self.p.pusher_clearance_m:
                return True, ""
            if not worst:
                worst = min(per, key=lambda k2: per[k2])
        return False, f"the gripper at the pusher start hits {worst}"

    # -- search ---------------------------------------------------------------------------------

    def candidates(
        self,
        geom: SceneGeometry,
        target_id: str,
        obj: str,
        current_best: float,
        base: GraspSelection | None = None,
    ) -> tuple[list[PushCandidate], str]:
        """Helpful pushes of `obj`, best first; and the most informative reason when none helps."""
        X = geom.X_WO[obj]
        size = geom.size[obj]
        psi = yaw_of(X)
        start = np.array([X[0, 3], X[1, 3], psi])
        lo, hi = np.asarray(self.p.workspace_lo), np.asarray(self.p.workspace_hi)
        if base is None:
            base = select_grasp(geom, target_id, self.gripper, self.grasp_params)
        blk0 = _fewest_blockers(base)
        helpful: list[PushCandidate] = []
        partial: list[PushCandidate] = []
        reasons: list[str] = []
        for face in range(4):
            theta, a, _ = face_frame(psi, size, face)
            u = rot_WS(theta)[:, 0]
            p_tip = (
                start[:2] - (a / 2 + self.p.standoff_m) * u
            )  # behind the centre of the rear face
            ok, why = self._pusher_clear(geom, obj, p_tip, u)
            if not ok:
                reasons.append(why)
                continue
            for dist in self.p.distances_m:
                tgt = np.array([*(start[:2] + dist * u), psi])
                if np.any(tgt[:2] < lo) or np.any(tgt[:2] > hi):
                    reasons.append(f"{obj} would leave the workspace")
                    break
                ok, why = self._swept_clear(geom, obj, start, tgt, size)
                if not ok:
                    reasons.append(why)
                    break  # longer pushes along this face sweep the same area and more
                moved = geom.moved(obj, _X(tgt[:2], psi, float(X[2, 3])))
                sel = reselect_with_moved(base, moved, obj, self.gripper, self.grasp_params)
                best = max((c.clearance_m for c in sel.candidates), default=-np.inf)
                cand = PushCandidate(obj, face, dist, start, tgt, p_tip, sel, best, size)
                freed = (
                    sel.best is not None
                    and sel.best.clearance_m
                    >= self.grasp_params.min_clearance_m + self.p.grasp_margin_m
                )
                if freed:
                    helpful.append(cand)
                    break  # the shortest helpful length on this face
                # progress without a free grasp: fewer objects in the way of the least-blocked
                # candidate (the next push handles the rest), or clearly more room
                if _fewest_blockers(sel) < blk0 or best > current_best + self.p.min_gain_m:
                    partial.append(cand)
        helpful.sort(
            key=lambda c: (c.distance_m, -c.grasp.best.clearance_m if c.grasp.best else 0.0)
        )
        partial.sort(key=lambda c: (_fewest_blockers(c.grasp), -c.grasp_clearance_m))
        reason = reasons[0] if reasons else "no push length frees a grasp"
        return helpful or partial, reason

    def _freeing(self, cands: list[PushCandidate]) -> list[PushCandidate]:
        need = self.grasp_params.min_clearance_m + self.p.grasp_margin_m
        return [c for c in cands if c.grasp.best is not None and c.grasp.best.clearance_m >= need]

    def plan(self, geom: SceneGeometry, target_id: str, blocked: GraspSelection) -> PushPlan:
        order = self.obstacle_order(geom, target_id, blocked)
        if not order:
            return PushPlan(False, "no grasp and no pushable object in the scene")
        current = max((c.clearance_m for c in blocked.candidates), default=-np.inf)
        why: list[str] = []
        fallback: PushCandidate | None = None
        for obj in order:
            cands, reason = self.candidates(geom, target_id, obj, current, blocked)
            if cands and cands[0] in self._freeing(cands):
                return self._finish(geom, cands[0], partial=False)
            if cands and fallback is None:
                fallback = cands[0]
            why.append(f"{obj}: {reason}")
        if fallback is not None:
            return self._finish(geom, fallback, partial=True)
        return PushPlan(False, "no push can help: " + "; ".join(why))

    def plan_to(
        self, geom: SceneGeometry, obj: str, target_xy: Array | None, waypoints: list[Array] | None
    ) -> PushPlan:
        """A push of `obj` to a given target (a push job): face chosen from the direction."""
        if obj not in geom.X_WO or geom.kinds.get(obj) != "brick":
            return PushPlan(False, f"object {obj!r} is not a pushable object of the scene estimate")
        X = geom.X_WO[obj]
        size = geom.size[obj]
        psi = yaw_of(X)
        start = np.array([X[0, 3], X[1, 3], psi])
        pts = [np.asarray(w, float) for w in (waypoints or [])]
        if target_xy is not None:
            pts.append(np.asarray(target_xy, float)[:2])
        if not pts:
            return PushPlan(False, "a push job needs a target or waypoints")
        d0 = pts[0] - start[:2]
        if float(np.linalg.norm(d0)) < 1e-3:
            return PushPlan(False, "the target is where the object already is")
        ang = np.arctan2(d0[1], d0[0]) - psi
        face = int(np.round(ang / (np.pi / 2))) % 4
        theta, a, _ = face_frame(psi, size, face)
        u = rot_WS(theta)[:, 0]
        p_tip = start[:2] - (a / 2 + self.p.standoff_m) * u
        tgt = np.array([pts[-1][0], pts[-1][1], psi])
        ok, why = self._pusher_clear(geom, obj, p_tip, u)
        if not ok:
            return PushPlan(False, why)
        legs = [start[:2], *pts]
        for p0, p1 in zip(legs[:-1], legs[1:], strict=True):
            ok, why = self._swept_clear(geom, obj, np.array([*p0, psi]), np.array([*p1, psi]), size)
            if not ok:
                return PushPlan(False, why)
        dist = float(
            sum(np.linalg.norm(p1 - p0) for p0, p1 in zip(legs[:-1], legs[1:], strict=True))
        )
        sel = GraspSelection("", (), None, None, False, "push job: no grasp")
        cand = PushCandidate(obj, face, dist, start, tgt, p_tip, sel, 0.0, size)
        return self._finish(geom, cand, partial=False, waypoints=pts)

    # -- band -----------------------------------------------------------------------------------

    def _finish(
        self,
        geom: SceneGeometry,
        cand: PushCandidate,
        partial: bool,
        waypoints: list[Array] | None = None,
    ) -> PushPlan:
        wps = waypoints or [cand.target[:2]]
        band = self.outcome_band(geom, cand, wps)
        flagged, flag = band_flag(band, self.p.min_band_success)
        reason = "partial: frees room, another push will be needed" if partial else ""
        return PushPlan(
            True, reason, cand, band, partial, flagged, flag, [np.asarray(w, float) for w in wps]
        )

    def band_worlds(self, runs: int | None = None, seed: int | None = None) -> list[BandWorld]:
        """The worlds the band's runs push in, drawn from the uncertainty bounds (seeded)."""
        p = self.p
        rng = np.random.default_rng(p.band_seed if seed is None else seed)
        out = []
        for _ in range(p.band_runs if runs is None else runs):
            mu_p = float(rng.uniform(*p.mu_p_range))
            c_scale = float(rng.uniform(*p.c_scale_range))
            delay = int(rng.choice(p.delay_periods))
            seed_w = int(rng.integers(2**31))
            dx, dy = rng.normal(0.0, p.start_noise_xy_m, 2)
            dpsi = rng.normal(0.0, p.start_noise_theta_rad)
            offset = (float(dx), float(dy), float(dpsi))
            out.append(BandWorld(mu_p, c_scale, delay, seed_w, offset))
        return out

    def band_control(self, a: float, b: float, subsample: int | None = None) -> PushControlParams:
        """The controller the band runs: the executing one (``subsample`` 1) or one that decides
        every ``subsample`` periods with the horizon and the compensated delay scaled to keep
        their duration."""
        c = self.control
        k = max(1, int(self.p.band_subsample if subsample is None else subsample))
        if k == 1:
            return replace(c, a=a, b=b)
        H = max(2, c.H // k)
        return replace(
            c,
            a=a,
            b=b,
            Ts=c.Ts * k,
            H=H,
            d=int(round(c.d / k)),
            H_m=max(1, min(int(round(c.H_m / k)), H)),  # its duration too
            # the filter's time constant kept: a gain K per period is 1 − (1 − K)^k per k
            pose_filter_gain=1.0 - (1.0 - c.pose_filter_gain) ** k,
            contact_filter_gain=1.0 - (1.0 - c.contact_filter_gain) ** k,
        )

    def outcome_band(
        self,
        geom: SceneGeometry,
        cand: PushCandidate,
        waypoints: list[Array],
        worlds: list[BandWorld] | None = None,
        subsample: int | None = None,
    ) -> BandResult:
        """The nominal prediction and one closed-loop run per world (default: ``band_worlds()``)
        of the band's controller (``band_control``) against the pusher–slider model.

        A run is an execution: ``PushSession`` (the executor's loop, its state from the tracked
        pose and the pusher, and its verdict) drives the controller from the plan's pusher start
        ``standoff_m`` behind the face, as the executor places it, through the approach to the
        touch; the run succeeds as the executed push would (the session's result) and touches
        no other object."""
        p = self.p
        worlds = self.band_worlds() if worlds is None else worlds
        k = max(1, int(p.band_subsample if subsample is None else subsample))
        size = geom.size[cand.object_id]
        psi = float(cand.start[2])
        theta, a, b = face_frame(psi, size, cand.face)
        ctl_p = self.band_control(a, b, k)
        nominal_model = PusherSlider(a, b, ctl_p.mu_p, ctl_p.c)
        # one controller for every run: the session resets its state (the QPs are built once)
        ctl = PushController(ctl_p, nominal_model)
        exec_p = PushExecParams(control=ctl_p)
        plan = _band_plan_msg(cand, waypoints)
        max_steps = int(np.ceil(p.max_band_s / self.control.Ts))
        others = [o for o in geom.without(cand.object_id) if o.shape != "table"]
        runs: list[Array] = []
        ok: list[bool] = []
        reasons: list[str] = []
        hits: set[str] = set()
        nominal = np.zeros((0, 3))
        nominal_pusher = np.zeros((0, 2))
        duration = 0.0
        for r, w in enumerate([None, *worlds]):  # None: the nominal prediction, no noise
            if w is None:
                truth, delay, noise = nominal_model, self.control.d, (0.0, 0.0)
                rng = np.random.default_rng(0)
                offset = np.zeros(3)
            else:
                truth = PusherSlider(a, b, w.mu_p, nominal_model.c * w.c_scale)
                delay, noise = w.delay_periods, (p.pose_noise_xy_m, p.pose_noise_theta_rad)
                rng = np.random.default_rng(w.seed)
                offset = np.asarray(w.start_offset, dtype=float)
            session = PushSession(plan, params=exec_p, controller=ctl)
            traj, pusher, success, reason, t_end = _closed_loop(
                session,
                truth,
                delay,
                noise,
                cand,
                theta,
                offset,
                rng,
                max_steps,
                k,
                self.control.Ts,
            )
            poses = traj.copy()
            poses[:, 2] = poses[:, 2] - cand.face * np.pi / 2  # back to the object's yaw
            step = max(1, len(poses) // 25)
            hit_here: set[str] = set()
            for q in [*poses[::step], poses[-1]]:
                d, per = clearance(footprint_points(q[:2], float(q[2]), size), others)
                if d < 0.0:
                    hit_here |= {k2 for k2, v in per.items() if v < 0.0}
            if r == 0:
                nominal, nominal_pusher, duration = poses, pusher, t_end
            else:
                runs.append(poses)
                ok.append(success and not hit_here)
                reasons.append(
                    f"touches {', '.join(sorted(hit_here))}" if success and hit_here else reason
                )
                hits |= hit_here
        return BandResult(
            trajectories=runs,
            success=ok,
            collides_with=sorted(hits),
            nominal=nominal,
            nominal_pusher=nominal_pusher,
            duration_s=duration,
            success_interval=wilson_interval(sum(ok), len(ok), p.band_confidence),
            subsample=k,
            reasons=reasons,
        )


def wilson_interval(successes: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success fraction (no continuity correction; Newcombe
    1998, method 3); (0, 1) — we know nothing — without runs. The formula, not
    ``scipy.stats.binomtest``: importing scipy.stats costs a plan more than a second."""
    if runs <= 0:
        return 0.0, 1.0
    n, p = float(runs), successes / runs
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def band_flag(band: BandResult, min_success: float) -> tuple[bool, str]:
    """(flagged, reason): a band that touches another object, or whose success interval's lower
    bound lies below ``min_success`` (the runs do not show, at the band's confidence, that the
    push succeeds that often). A band without runs flags nothing."""
    if band.collides_with:
        return True, "outcome band touches " + ", ".join(band.collides_with)
    if band.success and band.success_interval[0] < min_success:
        lo, hi = band.success_interval
        return True, (
            f"{sum(band.success)} of {len(band.success)} Monte-Carlo runs reach the target "
            f"(interval {lo:.0%}–{hi:.0%}); its lower bound is below {min_success:.0%}"
        )
    return False, ""


def _fewest_blockers(sel: GraspSelection) -> float:
    """Objects in the way of the least-blocked candidate (candidates the table blocks cannot be
    freed by pushing and do not count)."""
    return min(
        (len(c.blocked_by) for c in sel.candidates if c.per_object and "table" not in c.blocked_by),
        default=np.inf,
    )


def _band_plan_msg(cand: PushCandidate, waypoints: list[Array]) -> PushPlanMsg:
    """The plan a band run executes: what the executor receives, without its band."""
    return PushPlanMsg(
        object_id=cand.object_id,
        start=_pose(cand.start),
        target=_pose(cand.target),
        pusher_start_W=[float(v) for v in cand.pusher_start_W],
        waypoints_W=[[float(w[0]), float(w[1])] for w in waypoints],
        pusher_path_W=[],
        predicted=[],
        push_length_m=float(cand.distance_m),
        expected_duration_s=float(cand.distance_m / PushControlParams().u_nom[0]),
        success=True,
        size_m=[float(cand.size[0]), float(cand.size[1])],
    )


def _closed_loop(
    session: PushSession,
    truth: PusherSlider,
    delay: int,
    noise: tuple[float, float],
    cand: PushCandidate,
    theta0: float,
    start_offset: Array,
    rng: np.random.Generator,
    max_steps: int,
    hold: int,
    Ts: float,
) -> tuple[Array, Array, bool, str, float]:
    """One execution of ``session`` against the pusher–slider model ``truth`` (the drawn
    parameters): (slider poses in S, pusher positions, success, the executor's reason, end time).
    The slider starts at the planned pose moved by ``start_offset`` (x, y, yaw: the start
    estimate's error); the plan and the pusher start stay as planned.

    As the executor runs it (``sim.band_experiments.execute_push``): the pusher starts at the
    plan's pusher start (behind the face) and moves freely until it crosses the face, where it
    touches; a pusher moving away from the face separates and touches again when it comes back.
    The session sees the slider pose with tracker noise ``noise`` (σ x/y, σ θ) and the true
    pusher position (its p_y from both, as a tracker and the robot's kinematics give it), and
    its commands run ``delay`` periods later. The world runs at the executing period ``Ts``; the
    session decides every ``hold`` periods and its command is held in between."""
    q = np.array([cand.start[0], cand.start[1], theta0]) + start_offset
    p_W = np.asarray(cand.pusher_start_W, float).copy()
    p_x, half_b = truth.p_x, truth.b / 2
    in_contact, p_y = False, 0.0
    fifo = [np.zeros(2)] * delay
    traj, pusher = [q.copy()], [p_W.copy()]
    faults: list[str] = []
    cmd = np.zeros(2)
    t, steps = 0.0, 0
    for i in range(max_steps):
        t = i * Ts
        if i % hold == 0:
            steps += 1
            meas = q.copy()
            if noise[0] > 0:
                meas[:2] += rng.normal(0.0, noise[0], 2)
            if noise[1] > 0:
                meas[2] += rng.normal(0.0, noise[1])
            pose = (float(meas[0]), float(meas[1]), float(meas[2]) - session.face * np.pi / 2)
            v_cmd, _ = session.step(pose, (float(p_W[0]), float(p_W[1])), t)
            if session.done:
                break
            cmd = np.asarray(v_cmd, float)
        fifo.append(cmd)
        v = fifo.pop(0)
        R = rot_WS(float(q[2]))
        if in_contact and (R.T @ v)[0] >= 0.0:
            x = truth.integrate(np.array([*q, p_y]), v, Ts, substeps=2, world=True)
            q, p_y = x[:3], float(x[3])
            p_W = truth.contact_point_W(x)
            if abs(p_y) > half_b:
                faults.append(f"contact left the face at t={t:.2f} s (p_y={p_y:+.4f} m)")
                break
        else:
            in_contact = False  # pulling away separates (quasi-static: the slider stays)
            p0, p1 = p_W, p_W + Ts * v
            r0, r1 = R.T @ (p0 - q[:2]), R.T @ (p1 - q[:2])
            if r1[0] > p_x and abs(r1[0]) < -p_x and abs(r1[1]) < half_b:  # into the slider
                if r0[0] > p_x + 1e-9:
                    faults.append(f"pusher ran into {cand.object_id} off its faces")
                    break
                s = (p_x - r0[0]) / max(r1[0] - r0[0], 1e-12)
                p_y = float(r0[1] + s * (r1[1] - r0[1]))  # touches where it crosses the face
                in_contact = True
                p_W = truth.contact_point_W(np.array([*q, p_y]))
            else:
                p_W = p1
        traj.append(q.copy())
        pusher.append(p_W.copy())
    res = session.ended(steps, faults, {})
    return np.array(traj), np.array(pusher), bool(res.success), res.reason, t

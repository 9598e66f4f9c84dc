"""The in-process composition: ``PipelineIO`` over a ``SimWorld`` with the real perception and
control functions, and the seed's cluttered-scene experiment (Section 6) built on it.

The pipeline (``server.pipeline.run_job``) is the same one the orchestrator runs over Zenoh;
only the IO differs: perceive = render an RGB-D frame and run the weight-free detectors with
depth refinement (what the perception worker runs on images from the bus); plan =
``control_worker.pick_planning``; execute = ``PushSession`` / ``GraspSession`` stepped against
the world's clock.

The push's slider feedback (``feedback``): ``tracker`` (default) renders the cell's camera
stream every period (320 × 240, the brick and the pusher rod in view, like the sim cell's
``cell/camera``) and tracks the pushed brick with the perception worker's code
(``perception_worker.tracking.SliderTrack``, re-acquired from a scene estimate when lost); the
estimate reaches the push one period after its capture and the push compensates the delay it
measures from the capture stamp, on top of the world's actuation delay (what ``pushpick up``
does). ``noisy-truth`` gives the push the brick's true pose with the world's tracker noise at
age 0 (the idealised condition, for comparison).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from control_worker.grasp.execution import GraspSession, grasp_approach
from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import GraspParams
from control_worker.pick_planning import plan_pick, plan_push_job
from control_worker.push.execution import PushSession
from server.pipeline import ApproveAll, JobContext, JobOutcome, run_job
from server.protocol import (
    AssembleJobSpec,
    ExecResultMsg,
    GraspPlanMsg,
    ObjectEstimateMsg,
    PickJobSpec,
    PushJobSpec,
    PushPlanMsg,
    SceneEstimateMsg,
    TelemetryMsg,
)
from sim.world import SimWorld, SimWorldConfig

FEEDBACKS = ("tracker", "noisy-truth")


class InProcessIO:
    """PipelineIO against a simulated world (one job at a time)."""

    def __init__(
        self,
        world: SimWorld,
        perception: str = "camera",
        band_runs: int | None = None,
        telemetry_every: int = 1,
        grasp: GraspParams | None = None,
        gripper: GripperModel | None = None,
        feedback: str = "tracker",
    ) -> None:
        if feedback not in FEEDBACKS:
            raise ValueError(f"unknown feedback {feedback!r}; choose from {', '.join(FEEDBACKS)}")
        self.world = world
        self.perception = perception
        self.feedback = feedback
        self.last_scene: SceneEstimateMsg | None = None
        self.track_errors: list[tuple[float, float]] = []  # (position m, heading rad) per frame
        self.track_lost = 0  # pushes stopped because the track was lost
        self.band_runs = band_runs
        self.telemetry_every = max(1, telemetry_every)
        self.grasp_params = grasp or GraspParams()
        self.gripper = gripper or GripperModel()
        self.log: list[dict[str, Any]] = []  # what happened, for the experiment's records

    # -- PipelineIO -----------------------------------------------------------------------------

    def perceive(self, ctx: JobContext) -> SceneEstimateMsg:
        if self.perception == "truth":
            self.last_scene = self._truth_estimate(ctx.cell)
            return self.last_scene
        from perception_worker.scene_estimate import estimate_scene
        from perception_worker.wire import scene_to_msg

        f = self.world.camera_frame()
        est = estimate_scene(f.rgb, f.depth_m, f.K, f.X_WC)
        msg = scene_to_msg(est, ctx.cell, self.world.t, f.X_WC)
        # the truth count is for the experiment's bookkeeping only (never used to plan)
        self.log.append(
            {
                "event": "perceive",
                "objects": [o.id for o in msg.objects if o.success],
                "success": msg.success,
                "truth_objects": len(self.world.scene.objects),
            }
        )
        self.last_scene = msg
        return msg

    def plan(
        self, ctx: JobContext, scene: SceneEstimateMsg | None, spec: Any, pushes_done: int
    ) -> Any:
        if isinstance(spec, PickJobSpec):
            assert scene is not None
            plan = plan_pick(
                scene, spec, mc_runs=self.band_runs, plan_push=spec.max_pushes > pushes_done
            )
            self.log.append(
                {
                    "event": "plan",
                    "push": plan.push.object_id if plan.push else None,
                    "grasp": plan.grasp.success,
                    "reason": plan.reason,
                }
            )
            return plan
        if isinstance(spec, PushJobSpec):
            assert scene is not None
            return plan_push_job(scene, spec, mc_runs=self.band_runs)
        if isinstance(spec, AssembleJobSpec):
            raise RuntimeError("the simulated pick cell has no meso-scale probes")
        raise RuntimeError(f"unknown spec {type(spec).__name__}")

    def execute(
        self, ctx: JobContext, plan: Any, on_telemetry: Callable[[TelemetryMsg], None]
    ) -> ExecResultMsg:
        if isinstance(plan, PushPlanMsg):
            return self._push(ctx, plan, on_telemetry)
        if isinstance(plan, GraspPlanMsg):
            return self._grasp(ctx, plan)
        raise RuntimeError(f"cannot execute a {type(plan).__name__} in the pick cell")

    def stop(self, ctx: JobContext, reason: str) -> None:
        self.world.stop_motion()

    # -- execution ------------------------------------------------------------------------------

    def _push(
        self, ctx: JobContext, plan: PushPlanMsg, on_telemetry: Callable[[TelemetryMsg], None]
    ) -> ExecResultMsg:
        w = self.world
        session = PushSession(plan, ctx.job_id)
        faults_before = len(w.faults.items)
        touched = w.place_pusher(session.pusher_start_W)
        if touched.startswith("inside"):
            w.release_pusher()
            return ExecResultMsg(
                job_id=ctx.job_id,
                success=False,
                reason=f"the pusher start is {touched}",
                duration_s=0.0,
            )
        max_steps = int(3 * plan.expected_duration_s / w.period_s) + 400
        cam = _StreamTracker(self, plan) if self.feedback == "tracker" else None
        lost = ""
        k = 0
        for k in range(max_steps):
            stop = ctx.stop_reason()
            if stop:
                w.stop_motion()
                break
            st = w.state()
            capture_s: float | None = None
            pose: tuple[float, float, float] | None
            p_WP: tuple[float, float] | None
            if cam is not None:
                got = cam.measure(st.p_WP)
                if isinstance(got, str):
                    lost = got
                    w.stop_motion()
                    break
                pose, p_WP, capture_s = got
            else:
                # the tracker noise on the planned object (nearest to the plan's start) until
                # contact, then on the pushed brick
                pose = w.measured_slider() or _nearest(st.tracked, plan.start.x, plan.start.y)
                p_WP = st.p_WP
            if pose is None or p_WP is None:
                break
            v, tel = session.step(pose, p_WP, w.t, capture_s)
            if k % self.telemetry_every == 0:
                on_telemetry(tel)
            if session.done:
                break
            w.command_pusher(v)
            w.tick()
        w.stop_motion()
        w.release_pusher()
        res = session.result()
        new_faults = w.faults.items[faults_before:]
        self.log.append(
            {
                "event": "push",
                "object": plan.object_id,
                "success": res.success and not lost,
                "reason": lost or res.reason,
                "faults": new_faults,
            }
        )
        details = {"steps": k + 1, "faults": new_faults, "touched": touched}
        if cam is not None:
            details["tracking"] = cam.record()
        if lost and not new_faults:
            self.track_lost += 1
            merged = {**res.details, **details}
            return res.model_copy(update={"success": False, "reason": lost, "details": merged})
        return session.ended(k + 1, new_faults, details)

    def _grasp(self, ctx: JobContext, plan: GraspPlanMsg) -> ExecResultMsg:
        w = self.world
        approach = grasp_approach(plan, self.grasp_params, self.gripper)
        if approach is None:
            return ExecResultMsg(
                job_id=ctx.job_id, success=False, reason="no grasp chosen", duration_s=0.0
            )
        ok, why = w.begin_grasp(approach.X_WG, approach.opening_m, approach.pre_distance_m)
        if not ok:
            self.log.append({"event": "grasp", "success": False, "reason": why})
            return ExecResultMsg(job_id=ctx.job_id, success=False, reason=why, duration_s=0.0)
        session = GraspSession(plan, ctx.job_id)
        dt = session.m.control_period_s
        while not session.done:
            if ctx.stop_reason():
                break
            cmd = session.step(*w.tactile())
            if cmd.phase in ("release", "done"):
                break
            w.command_gripper(cmd, dt)
        held, reason, details = w.end_grasp()
        self.log.append({"event": "grasp", "success": held, "reason": reason, **details})
        return session.result(held, reason, details)

    # -- a ground-truth stand-in for perception --------------------------------------------------

    def _truth_estimate(self, cell: str) -> SceneEstimateMsg:
        from perception_worker.wire import pose3d

        rng = self.world.rng
        objs = []
        for o in self.world.scene.objects:
            X = np.array(o.X_WO, float)
            X[:2, 3] += rng.normal(0.0, 0.002, 2)
            objs.append(
                ObjectEstimateMsg(
                    id=o.id,
                    kind=o.kind,
                    X_WO=pose3d(X),
                    size_m=[float(v) for v in o.size],
                    confidence=1.0,
                )
            )
        return SceneEstimateMsg(cell=cell, stamp_s=self.world.t, objects=objs, success=True)


class _StreamTracker:
    """The camera stream and the perception worker's slider track for one push: every period a
    frame of the world (the pusher rod in it) is captured; the newest estimate whose frame
    arrived (one period after capture) is the push's measurement, stamped with its capture."""

    latency_periods = 1

    def __init__(self, io: InProcessIO, plan: PushPlanMsg) -> None:
        from perception_worker.tracking import SliderTrack
        from sim.camera import STREAM_SCALE, RgbdCamera

        self.io, self.world = io, io.world
        self.cam = RgbdCamera.scaled(STREAM_SCALE)
        self.cam.X_WC = self.world.camera.X_WC
        self.rng = np.random.default_rng(np.random.SeedSequence([self.world.cfg.seed, 11]))
        start = np.array([plan.start.x, plan.start.y, plan.start.theta])
        self.track = SliderTrack(plan.object_id, self._size(plan), start)
        self.pending: list[tuple[float, Any, tuple[float, float]]] = []
        self.last: tuple[tuple[float, float, float], tuple[float, float], float] | None = None
        self.errors: list[tuple[float, float]] = []
        self.frames = 0
        self.failed = 0
        # the world's own id of the pushed brick (estimate ids need not be the world's), for
        # scoring only: the brick nearest the plan's start
        truth = self.world.true_poses()
        self.truth_id = min(
            truth, key=lambda i: (truth[i][0] - start[0]) ** 2 + (truth[i][1] - start[1]) ** 2
        )

    def _size(self, plan: PushPlanMsg) -> np.ndarray:
        """The pushed object's box from the scene estimate the plan came from (as the
        perception worker takes it), else the plan's footprint and the juice brick's height."""
        scene = self.io.last_scene
        near = [o for o in (scene.objects if scene else []) if o.success and o.kind != "apple"]
        if near:
            o = min(
                near,
                key=lambda o: (o.X_WO.p[0] - plan.start.x) ** 2 + (o.X_WO.p[1] - plan.start.y) ** 2,
            )
            return np.asarray(o.size_m, float)
        from perception_worker.models import BRICK_SIZE

        xy = plan.size_m or BRICK_SIZE[:2]
        return np.array([xy[0], xy[1], BRICK_SIZE[2]])

    def measure(
        self, p: tuple[float, float] | None
    ) -> tuple[tuple[float, float, float], tuple[float, float], float] | str:
        """Capture a frame with the pusher tip at ``p``; (slider pose, pusher tip, both at the
        capture stamp) of the newest estimate, or why the track is lost."""
        from perception_worker.tracking import reacquire_from_frame
        from sim.camera import pusher_body

        w = self.world
        if p is None:
            return "no pusher"
        extra = (pusher_body(p),)
        self.pending.append((w.t, self.cam.render(w.scene, self.rng, extra), p))
        due = w.t - self.latency_periods * w.period_s + 1e-9
        while self.pending and self.pending[0][0] <= due:
            tc, f, p_c = self.pending.pop(0)
            est = self.track.update(f.depth_m, f.rgb, f.K, f.X_WC, tc)
            self.frames += 1
            if est.lost:
                if not reacquire_from_frame(self.track, f.rgb, f.depth_m, f.K, f.X_WC):
                    return f"slider track lost: {est.reason}"
                est = self.track.update(f.depth_m, f.rgb, f.K, f.X_WC, tc)
            if not est.success:
                self.failed += 1
                continue
            q = est.pose
            self.last = ((float(q[0]), float(q[1]), float(q[2])), p_c, tc)
            self._score(f, q)
        if self.last is None:  # before the first frame arrived: the plan's start pose, now
            q = self.track.tracker.pose
            return (float(q[0]), float(q[1]), float(q[2])), p, w.t
        return self.last

    def _score(self, f: Any, q: np.ndarray) -> None:
        """The estimate against the truth at capture (the frame's ground truth; metrics only)."""
        oid = self.truth_id
        if oid not in f.object_ids:
            return
        X = f.X_WO[f.index(oid)]
        e = np.hypot(q[0] - X[0, 3], q[1] - X[1, 3])
        d = float(q[2]) - float(np.arctan2(X[1, 0], X[0, 0]))
        d = (d + np.pi / 2) % np.pi - np.pi / 2  # a box's yaw is defined modulo π
        self.errors.append((float(e), abs(d)))
        self.io.track_errors.append((float(e), abs(d)))

    def record(self) -> dict[str, Any]:
        """Frames, failed frames and the tracking error of this push."""
        e = np.asarray(self.errors) if self.errors else np.full((1, 2), np.nan)
        return {
            "frames": self.frames,
            "failed_frames": self.failed,
            "error_position_m_p50": float(np.median(e[:, 0])),
            "error_theta_rad_p50": float(np.median(e[:, 1])),
        }


# ---------------------------------------------------------------------------------------------
# The cluttered-scene experiment (seed 001, Section 6)
# ---------------------------------------------------------------------------------------------


def _ctx(job_id: str) -> JobContext:
    return JobContext(
        job_id=job_id,
        cell="sim",
        approval="auto",
        emit=lambda s, m, d: None,
        stop_reason=lambda: None,
    )


def failure_cause(out: JobOutcome) -> str:
    """A short category for a failed job's reason."""
    r = out.reason.lower()
    stage = out.result.get("stage", "")
    if out.success:
        return "none"
    if "perception" in r or stage == "perceive":
        return "perception"
    if "still blocked" in r:
        return "grasp blocked (no pushes left)"
    if "no push can help" in r:
        return "no push can help"
    if stage == "execute_push":
        return "push collided" if "collided" in r else "push did not reach its target"
    if stage == "execute_grasp":
        if "dropped" in r:
            return "dropped"
        if "collided" in r or "finger hit" in r:
            return "grasp collided (true scene)"
        if "missed" in r:
            return "grasp missed"
        return "grasp failed"
    if stage == "plan" and "no collision-free grasp" in r:
        return "grasp blocked (no pushes left)"
    if stage == "plan":
        return (
            "no grasp (fruit)"
            if "wide" in r or "workspace" in r or "not in the scene" in r
            else "planning"
        )
    return stage or "other"


def _nearest(
    tracked: dict[str, tuple[float, float, float]], x: float, y: float
) -> tuple[float, float, float] | None:
    if not tracked:
        return None
    k = min(tracked, key=lambda i: (tracked[i][0] - x) ** 2 + (tracked[i][1] - y) ** 2)
    return tracked[k]


def _layout(world: SimWorld) -> dict[str, Any]:
    return {
        o.id: {
            "kind": o.kind,
            "xy": [float(o.X_WO[0, 3]), float(o.X_WO[1, 3])],
            "yaw": float(np.arctan2(o.X_WO[1, 0], o.X_WO[0, 0])),
            "size": [float(v) for v in o.size],
        }
        for o in world.scene.objects
    }


def run_pick_scenes(
    n: int,
    seed: int,
    max_pushes: int = 3,
    band_runs: int = 6,
    perception: str = "camera",
    out: Path | None = None,
    camera_scale: float = 1.0,
    sigma_xy: tuple[float, float] | None = None,
    plant: str = "model",
    feedback: str = "tracker",
) -> dict[str, Any]:
    """Run every scene twice through the pipeline: with pushing and grasp-only; ``plant`` is
    the world's push physics (``SimWorldConfig.physics``: model or mujoco), the pushes measure
    the slider by ``feedback`` (``FEEDBACKS``)."""
    from server.cli._common import progress, write_json
    from sim.scene import random_pick_scene

    if feedback not in FEEDBACKS:
        raise ValueError(f"unknown feedback {feedback!r}; choose from {', '.join(FEEDBACKS)}")
    records = []
    track_errors: list[tuple[float, float]] = []
    ss = np.random.SeedSequence(seed)
    for i, child in progress(enumerate(ss.spawn(n)), "pick-scenes", total=n):
        scene_seed = int(child.generate_state(1)[0])
        rng = np.random.default_rng(scene_seed)
        try:
            scene = (
                random_pick_scene(rng)
                if sigma_xy is None
                else random_pick_scene(rng, sigma_xy=sigma_xy)
            )
        except RuntimeError as exc:  # the generator could not place the bricks: count, go on
            records.append({"scene": i, "seed": scene_seed, "skipped": str(exc)})
            continue
        rec: dict[str, Any] = {"scene": i, "seed": scene_seed}
        for arm, pushes in (("grasp_only", 0), ("with_push", max_pushes)):
            world = SimWorld(
                scene,
                SimWorldConfig(seed=scene_seed, camera_scale=camera_scale, physics=plant),
            )
            if arm == "grasp_only":
                rec["layout"] = _layout(world)
            io = InProcessIO(
                world,
                perception=perception,
                band_runs=band_runs,
                telemetry_every=20,
                feedback=feedback,
            )
            outcome = run_job(
                _ctx(f"scene{i}-{arm}"),
                PickJobSpec(target="auto", max_pushes=pushes),
                io,
                ApproveAll(),
            )
            cause = failure_cause(outcome)
            seen = [e for e in io.log if e["event"] == "perceive"]
            if (
                cause.startswith("grasp collided")
                and seen
                and len(seen[-1]["objects"]) < seen[-1]["truth_objects"]
            ):
                cause = "perception missed an obstacle (grasp collided)"
            rec[arm] = {
                "success": outcome.success,
                "state": str(outcome.state),
                "reason": outcome.reason,
                "cause": cause,
                "pushes": outcome.result.get("pushes", 0),
                "log": io.log,
            }
            track_errors += io.track_errors
            if arm == "with_push":
                rec["final_layout"] = _layout(world)
                rec["pushed"] = [e for e in io.log if e["event"] == "push"]
                rec["bands"] = [e for e in io.log if e["event"] == "plan" and e.get("push")]
        g = rec["grasp_only"]
        # a scene "needs a push" when the grasp-only run found its first grasp blocked
        rec["needed_push"] = (not g["success"]) and g["cause"] == "grasp blocked (no pushes left)"
        records.append(rec)
    res = summarize(records, n, seed, max_pushes, band_runs, perception)
    res["brick_sigma_m"] = list(sigma_xy) if sigma_xy is not None else "sim.scene default"
    res["plant"] = plant
    res["feedback"] = feedback
    if feedback == "tracker":
        e = np.asarray(track_errors) if track_errors else np.full((1, 2), np.nan)
        res["tracking"] = {
            "frames": len(track_errors),
            "error_position_m_p50": float(np.median(e[:, 0])),
            "error_position_m_p95": float(np.percentile(e[:, 0], 95)),
            "error_theta_rad_p50": float(np.median(e[:, 1])),
            "error_theta_rad_p95": float(np.percentile(e[:, 1], 95)),
            "pushes_stopped_track_lost": _pushes_lost(records),
        }
    if out is not None:
        write_json(out / "metrics.json", res)
        (out / "scenes.json").write_text(json.dumps(records, indent=1, default=str))
        sample_figure(records, out / "sample_scenes.png")
    return res


def _pushes_lost(records: list[dict[str, Any]]) -> int:
    """Pushes of either arm stopped because the slider track was lost."""
    n = 0
    for r in records:
        if "skipped" in r:
            continue
        for arm in ("grasp_only", "with_push"):
            for ev in r[arm]["log"]:
                if ev["event"] == "push" and str(ev["reason"]).startswith("slider track lost"):
                    n += 1
    return n


def summarize(
    records: list[dict[str, Any]],
    n: int,
    seed: int,
    max_pushes: int,
    band_runs: int,
    perception: str,
) -> dict[str, Any]:
    """Aggregate the per-scene pick records into the experiment's metrics."""
    skipped = sum(1 for r in records if "skipped" in r)
    records = [r for r in records if "skipped" not in r]
    n = len(records)
    if n == 0:
        return {"scenes": 0, "skipped": skipped}
    wp = [r["with_push"] for r in records]
    go = [r["grasp_only"] for r in records]
    pushes = [w["pushes"] for w in wp]
    need = sum(r["needed_push"] for r in records)
    missed = sum(
        any(
            len(e["objects"]) < e.get("truth_objects", 0)
            for e in r["with_push"].get("log", [])
            if e["event"] == "perceive"
        )
        for r in records
    )
    return {
        "scenes": n,
        "skipped": skipped,
        "seed": seed,
        "max_pushes": max_pushes,
        "band_runs": band_runs,
        "perception": perception,
        "needed_push_fraction": need / n,
        "success_with_push": sum(w["success"] for w in wp) / n,
        "success_grasp_only": sum(g["success"] for g in go) / n,
        "success_with_push_when_needed": (
            sum(r["with_push"]["success"] for r in records if r["needed_push"]) / need
        )
        if need
        else None,
        "pushes_per_scene_mean": float(np.mean(pushes)),
        "pushes_histogram": {str(k): v for k, v in sorted(Counter(pushes).items())},
        "failures_with_push": dict(Counter(w["cause"] for w in wp if not w["success"])),
        "failures_grasp_only": dict(Counter(g["cause"] for g in go if not g["success"])),
        "scenes_with_a_missed_detection": missed,
        "seed_reference": {"needed_push": "7 of 15", "pushing doubles the success rate": True},
    }


def sample_figure(records: list[dict[str, Any]], path: Path, k: int = 6) -> None:
    """Top views of scenes that needed a push (like the seed's Figure 17): d_i = apple–brick
    centre distances, the pushed brick's start (dashed) and end (solid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    records = [r for r in records if "skipped" not in r]
    chosen = [r for r in records if r["needed_push"]][:k] or records[:k]
    cols = 3
    rows = max(1, int(np.ceil(len(chosen) / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, r in zip(axes.ravel()[: len(chosen)], chosen, strict=True):
        ax.axis("on")
        lay, fin = r["layout"], r.get("final_layout", {})
        apple = next(v for v in lay.values() if v["kind"] == "apple")
        a_xy = np.array(apple["xy"])
        ax.add_patch(
            mpatches.Circle(
                (float(a_xy[0]), float(a_xy[1])),
                0.5 * max(apple["size"][:2]),
                color="tab:red",
                alpha=0.7,
            )
        )
        ax.add_patch(
            mpatches.Rectangle(
                (float(a_xy[0]) - 0.15, float(a_xy[1]) - 0.12),
                0.30,
                0.24,
                fill=False,
                ls=":",
                color="grey",
            )
        )
        # truth ids of what moved (the estimate's ids follow detection order, not the world's)
        pushed = {
            k2
            for k2, v2 in lay.items()
            if k2 in fin and np.hypot(*np.subtract(fin[k2]["xy"], v2["xy"])) > 0.005
        }
        for j, (oid, v) in enumerate(
            sorted((k2, v2) for k2, v2 in lay.items() if v2["kind"] == "brick")
        ):
            _rect(
                ax,
                v,
                "tab:blue" if oid not in pushed else "tab:orange",
                ls="--" if oid in pushed else "-",
            )
            d = float(np.linalg.norm(np.array(v["xy"]) - a_xy))
            ax.text(
                v["xy"][0], v["xy"][1], f"d{j + 1}={d:.3f}", fontsize=7, ha="center", va="center"
            )
            if oid in pushed and oid in fin:
                _rect(ax, fin[oid], "tab:orange")
                ax.annotate(
                    "",
                    xy=fin[oid]["xy"],
                    xytext=v["xy"],
                    arrowprops={"arrowstyle": "->", "color": "k"},
                )
        ok = "ok" if r["with_push"]["success"] else r["with_push"]["cause"]
        ax.set_title(f"scene {r['scene']}: {r['with_push']['pushes']} push(es), {ok}", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(a_xy[0] - 0.22, a_xy[0] + 0.22)
        ax.set_ylim(a_xy[1] - 0.18, a_xy[1] + 0.18)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rect(ax: Any, v: dict[str, Any], color: str, ls: str = "-") -> None:
    import matplotlib.patches as mpatches

    w, h = v["size"][0], v["size"][1]
    c, s = np.cos(v["yaw"]), np.sin(v["yaw"])
    corner = np.array(v["xy"]) - np.array([[c, -s], [s, c]]) @ np.array([w / 2, h / 2])
    ax.add_patch(
        mpatches.Rectangle(
            (float(corner[0]), float(corner[1])),
            w,
            h,
            angle=float(np.degrees(v["yaw"])),
            fill=False,
            ec=color,
            ls=ls,
            lw=1.5,
        )
    )

"""Is the outcome band calibrated? Random push jobs, planned with their band, executed in the sim.

Each job is a brick on the table, a target 3–15 cm away within ±45° of a face normal (what a
REST ``push`` job asks, as in ``sim push-targets``), and 1–3 other objects (bricks, apples)
placed near its path, so that some pushes graze them. The planner plans it on a scene estimate
(the truth with the estimate's noise) and predicts the success fraction of its Monte-Carlo
band; the push then runs in a ``SimWorld`` whose own truth — μ_p, limit-surface c, actuation
delay, drawn independently of the band's runs — the band never saw, under the same
``PushSession`` the control worker runs, with collisions judged on the true geometry. Plans the
planner refuses (swept area not clear, pusher start blocked) are drawn again and counted.

``run_band_calibration`` compares predicted fractions with executed outcomes: a reliability
table (bins of predicted fraction → observed frequency), the Brier score, and the outcome of
flagged against unflagged plans. ``compare_subsample`` runs the band's controller at several
decision periods on the same sampled worlds (the cost of the band's shortcut).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control_worker.grasp.selection import SceneGeometry, obstacles_from_scene
from control_worker.push.execution import PushSession
from control_worker.push.planner import (
    BandResult,
    PushPlan,
    PushPlanner,
    PushPlannerParams,
    wilson_interval,
)
from perception_worker.wire import pose3d
from server.protocol import ObjectEstimateMsg, PushPlanMsg, SceneEstimateMsg
from sim.scene import (
    Scene,
    SceneObject,
    _circle_rect_distance,
    _footprint_corners,
    _rects_overlap,
    make_apple,
    make_brick,
    planar_pose,
)
from sim.world import SimWorld, SimWorldConfig

Array = NDArray[np.float64]
Progress = Callable[[Iterable[int], int], Iterable[int]]


@dataclass(frozen=True)
class BandJobsConfig:
    """Random push jobs and the truth of the worlds they execute in."""

    n: int = 100
    distance_m: tuple[float, float] = (0.03, 0.15)
    bearing_rad: tuple[float, float] = (-math.pi / 4, math.pi / 4)  # off the face normal
    obstacles: tuple[int, int] = (1, 3)  # other objects per scene (inclusive)
    apple_share: float = 0.3  # an obstacle is an apple this often, else a brick
    # an obstacle's nearest extent lies this far (uniform) beyond the pushed brick's half-width
    # from the straight path, somewhere along 20–130 % of it
    lateral_gap_m: tuple[float, float] = (0.0, 0.03)
    estimate_noise_xy_m: float = 0.002  # σ of the scene estimate the planner plans on
    estimate_noise_theta_rad: float = 0.01
    # truth of the executing world, drawn per job (None: the band's own ranges)
    mu_p_range: tuple[float, float] | None = None
    c_scale_range: tuple[float, float] | None = None
    delay_periods: tuple[int, ...] | None = None
    max_draws_factor: int = 200  # a job gives up after this many refused plans


@dataclass(frozen=True)
class PushJob:
    scene: Scene
    object_id: str
    target_xy: tuple[float, float]
    distance_m: float
    bearing_rad: float


# ---------------------------------------------------------------------- jobs
def random_push_job(rng: np.random.Generator, cfg: BandJobsConfig) -> PushJob:
    """A brick, its target, and obstacles near the straight path (no overlaps at the start)."""
    xy = rng.uniform(-0.08, 0.08, 2)
    yaw = float(rng.uniform(-math.pi, math.pi))
    brick = make_brick("brick_0", xy, yaw)
    face = int(rng.integers(4))
    bearing = float(rng.uniform(*cfg.bearing_rad))
    r = float(rng.uniform(*cfg.distance_m))
    phi = yaw + face * math.pi / 2 + bearing
    u = np.array([math.cos(phi), math.sin(phi)])
    n_perp = np.array([-u[1], u[0]])
    half_w = 0.5 * float(brick.size[1] if face % 2 == 0 else brick.size[0])  # of the pushed face
    objs: list[SceneObject] = [brick]
    want = int(rng.integers(cfg.obstacles[0], cfg.obstacles[1] + 1))
    for _ in range(50):
        if len(objs) > want:
            break
        i = len(objs)
        s = float(rng.uniform(0.2, 1.3)) * r
        side = float(rng.choice([-1.0, 1.0]))
        gap = float(rng.uniform(*cfg.lateral_gap_m))
        if rng.uniform() < cfg.apple_share:
            scale = float(rng.uniform(0.8, 1.25))
            probe = make_apple(f"apple_{i}", (0.0, 0.0), scale)
            ext = 0.5 * float(max(probe.size[0], probe.size[1]))
            c = xy + s * u + side * (half_w + ext + gap) * n_perp
            o = make_apple(f"apple_{i}", c, scale, yaw=float(rng.uniform(-math.pi, math.pi)))
        else:
            oyaw = float(rng.uniform(-math.pi, math.pi))
            probe = make_brick(f"brick_{i}", (0.0, 0.0), oyaw)
            ext = 0.5 * float(min(probe.size[0], probe.size[1]))
            c = xy + s * u + side * (half_w + ext + gap) * n_perp
            o = make_brick(f"brick_{i}", c, oyaw)
        if all(_apart(o, q) for q in objs):
            objs.append(o)
    target = xy + r * u
    return PushJob(Scene(tuple(objs)), "brick_0", (float(target[0]), float(target[1])), r, bearing)


def _apart(a: SceneObject, b: SceneObject, margin: float = 0.005) -> bool:
    """Footprints at least ``margin`` apart (boxes; an apple as its bounding circle)."""
    if a.kind == "apple" and b.kind != "apple":
        a, b = b, a
    pa, pb = a.X_WO[:2, 3], b.X_WO[:2, 3]
    ya = math.atan2(a.X_WO[1, 0], a.X_WO[0, 0])
    if b.kind == "apple":
        rb = 0.5 * float(max(b.size[0], b.size[1]))
        if a.kind == "apple":
            return float(np.linalg.norm(pa - pb)) > 0.5 * float(max(a.size[:2])) + rb + margin
        return _circle_rect_distance(pb, pa, ya, a.size) > rb + margin
    yb = math.atan2(b.X_WO[1, 0], b.X_WO[0, 0])
    grow = np.array([2 * margin, 2 * margin, 0.0])
    return not _rects_overlap(
        _footprint_corners(pa, ya, a.size + grow), _footprint_corners(pb, yb, b.size)
    )


def scene_estimate(scene: Scene, rng: np.random.Generator, cfg: BandJobsConfig) -> SceneEstimateMsg:
    """What perception would report: every object, its pose off by the estimate's noise."""
    objs = []
    for o in scene.objects:
        x, y = o.X_WO[:2, 3] + rng.normal(0.0, cfg.estimate_noise_xy_m, 2)
        yaw = math.atan2(o.X_WO[1, 0], o.X_WO[0, 0]) + rng.normal(0.0, cfg.estimate_noise_theta_rad)
        X = planar_pose(float(x), float(y), float(yaw), float(o.X_WO[2, 3]))
        objs.append(
            ObjectEstimateMsg(
                id=o.id,
                kind=o.kind,
                X_WO=pose3d(X),  # type: ignore[arg-type]
                size_m=[float(v) for v in o.size],
                confidence=1.0,
            )
        )
    return SceneEstimateMsg(cell="sim", stamp_s=0.0, objects=objs, success=True)


# ---------------------------------------------------------------------- execution
def execute_push(world: SimWorld, plan: PushPlanMsg, job_id: str = "") -> dict[str, Any]:
    """Run an approved push plan in the world under ``PushSession`` (the control worker's loop):
    success = the session reached its target within tolerance and nothing collided."""
    session = PushSession(plan, job_id)
    faults_before = len(world.faults.items)
    touched = world.place_pusher(session.pusher_start_W)
    if touched.startswith("inside"):
        world.release_pusher()
        return {"success": False, "reason": f"the pusher start is {touched}", "steps": 0}
    max_steps = int(3 * plan.expected_duration_s / world.period_s) + 400
    steps = 0
    for steps in range(1, max_steps + 1):  # noqa: B007 - the count is reported
        st = world.state()
        # the tracker follows the planned object (nearest to the plan's start) until contact
        pose = world.measured_slider() or min(
            st.tracked.values(), key=lambda q: math.hypot(q[0] - plan.start.x, q[1] - plan.start.y)
        )
        p_WP = st.p_WP
        if p_WP is None:
            break
        v, _ = session.step(pose, p_WP, world.t)
        if session.done:
            break
        world.command_pusher(v)
        world.tick()
    world.stop_motion()
    world.release_pusher()
    faults = world.faults.items[faults_before:]
    res = session.ended(steps, faults, {})
    err = res.details.get("final_error_m") if res.details else None
    return {
        "success": res.success,
        "reason": res.reason,
        "steps": steps,
        "final_error_m": err,
        "collided": bool(faults),
    }


# ---------------------------------------------------------------------- calibration
def reliability_table(
    predicted: Sequence[float], observed: Sequence[bool], bins: int = 10
) -> list[dict[str, Any]]:
    """Per bin of predicted fraction [lo, hi) (the last bin includes 1): count, mean predicted,
    observed frequency and its 95 % Wilson interval."""
    p = np.asarray(predicted, float)
    o = np.asarray(observed, bool)
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, bins - 1)
    rows = []
    for i in range(bins):
        m = idx == i
        n = int(m.sum())
        k = int(o[m].sum())
        rows.append(
            {
                "bin": [float(edges[i]), float(edges[i + 1])],
                "count": n,
                "mean_predicted": float(p[m].mean()) if n else None,
                "observed_frequency": k / n if n else None,
                "observed_interval": list(wilson_interval(k, n)) if n else None,
            }
        )
    return rows


def brier_score(predicted: Sequence[float], observed: Sequence[bool]) -> float:
    """Mean squared difference between predicted probability and outcome (0 = perfect)."""
    p = np.asarray(predicted, float)
    o = np.asarray(observed, float)
    return float(np.mean((p - o) ** 2))


def run_band_calibration(
    n: int,
    seed: int = 0,
    config: BandJobsConfig | None = None,
    planner_params: PushPlannerParams | None = None,
    progress: Progress | None = None,
    workers: int = 1,
    on_job: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Plan ``n`` random push jobs with their band and execute each in its own sim world.

    Job j draws from its own streams (seed, j), so the result does not depend on ``workers``
    (processes, started with ``spawn``). ``on_job`` sees each job's record as it finishes."""
    cfg = replace(config or BandJobsConfig(), n=n)
    pp = planner_params or PushPlannerParams()
    out: list[tuple[dict[str, Any], dict[str, int]]] = []
    if workers <= 1:
        it: Iterable[int] = range(n)
        if progress is not None:
            it = progress(it, n)
        for j in it:
            out.append(calibration_job(seed, j, cfg, pp))
            if on_job is not None:
                on_job(out[-1][0])
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(calibration_job, seed, j, cfg, pp) for j in range(n)]
            done: Iterable[Any] = as_completed(futs)
            if progress is not None:
                done = progress(done, n)
            for f in done:
                if on_job is not None:
                    on_job(f.result()[0])
            out = [f.result() for f in futs]
    runs = [r for r, _ in out]
    refused: dict[str, int] = {}
    for _, ref in out:
        for k, v in ref.items():
            refused[k] = refused.get(k, 0) + v
    return {"metrics": summarize(runs, refused, n, seed, cfg, pp), "runs": runs}


def calibration_job(
    seed: int, j: int, cfg: BandJobsConfig, pp: PushPlannerParams
) -> tuple[dict[str, Any], dict[str, int]]:
    """Job j of a calibration: (its record, the plans refused before one was accepted)."""
    jobs_ss, truth_ss = np.random.SeedSequence([seed, j]).spawn(2)
    rng_jobs = np.random.default_rng(jobs_ss)  # scene, target, estimate, band seed
    rng_truth = np.random.default_rng(truth_ss)  # the executing world: never the band's draws
    refused: dict[str, int] = {}
    for _ in range(cfg.max_draws_factor):
        job = random_push_job(rng_jobs, cfg)
        est = scene_estimate(job.scene, rng_jobs, cfg)
        planner = PushPlanner(replace(pp, band_seed=int(rng_jobs.integers(2**31))))
        c0, w0 = time.process_time(), time.perf_counter()
        plan = planner.plan_to(
            obstacles_from_scene(est), job.object_id, np.asarray(job.target_xy), None
        )
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        if plan.success and plan.band is not None:
            break
        key = plan.reason.split(" comes within")[0].split(" hits ")[0]
        refused[key] = refused.get(key, 0) + 1
    else:
        raise RuntimeError(f"job {j}: no plannable push in {cfg.max_draws_factor} draws")
    msg = plan.to_msg()
    mu_p = float(rng_truth.uniform(*(cfg.mu_p_range or pp.mu_p_range)))
    c_scale = float(rng_truth.uniform(*(cfg.c_scale_range or pp.c_scale_range)))
    delay = int(rng_truth.choice(cfg.delay_periods or pp.delay_periods))
    world = SimWorld(
        job.scene,
        SimWorldConfig(
            seed=int(rng_truth.integers(2**31)),
            mu_p=mu_p,
            c_scale=c_scale,
            delay_periods=delay,
            pose_noise_xy_m=pp.pose_noise_xy_m,
            pose_noise_theta_rad=pp.pose_noise_theta_rad,
        ),
    )
    executed = execute_push(world, msg, f"band-{j}")
    band = plan.band
    record = {
        "job": j,
        "distance_m": job.distance_m,
        "bearing_rad": job.bearing_rad,
        "obstacles": len(job.scene.objects) - 1,
        "predicted": band.success_fraction,
        "interval": list(band.success_interval),
        "runs": len(band.success),
        "collides_with": band.collides_with,
        "flagged": plan.flagged,
        "flag_reason": plan.flag_reason,
        "plan_cpu_s": cpu,
        "plan_wall_s": wall,
        "truth": {"mu_p": mu_p, "c_scale": c_scale, "delay_periods": delay},
        "executed": executed,
    }
    return record, refused


def summarize(
    runs: list[dict[str, Any]],
    refused: dict[str, int],
    n: int,
    seed: int,
    cfg: BandJobsConfig,
    pp: PushPlannerParams,
) -> dict[str, Any]:
    """The calibration figures of the executed jobs (``metrics.json`` without the runs)."""
    p = [r["predicted"] for r in runs]
    o = [bool(r["executed"]["success"]) for r in runs]
    base = float(np.mean(o)) if o else 0.0
    flagged = [r for r in runs if r["flagged"]]
    clear = [r for r in runs if not r["flagged"]]

    def rate(rs: list[dict[str, Any]]) -> float | None:
        return float(np.mean([r["executed"]["success"] for r in rs])) if rs else None

    inside = [r["interval"][0] <= float(r["executed"]["success"]) <= r["interval"][1] for r in runs]
    cpu = np.array([r["plan_cpu_s"] for r in runs])
    return {
        "n": n,
        "seed": seed,
        "brier_score": brier_score(p, o),
        "brier_score_base_rate": brier_score([base] * len(o), o),
        "mean_predicted": float(np.mean(p)) if p else None,
        "observed_success": base,
        "reliability": reliability_table(p, o),
        "flagged": {"count": len(flagged), "observed_success": rate(flagged)},
        "not_flagged": {"count": len(clear), "observed_success": rate(clear)},
        "outcome_within_interval_share": float(np.mean(inside)) if inside else None,
        "executed_collisions": int(sum(r["executed"]["collided"] for r in runs)),
        "refused_plans": refused,
        "plan_cpu_s_p50": float(np.median(cpu)) if cpu.size else None,
        "plan_cpu_s_p90": float(np.percentile(cpu, 90)) if cpu.size else None,
        "band": {
            "runs": pp.band_runs,
            "subsample": pp.band_subsample,
            "confidence": pp.band_confidence,
            "min_band_success": pp.min_band_success,
        },
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()},
    }


def write_reliability_figure(metrics: dict[str, Any], out: Path) -> Path:
    """Reliability diagram: observed frequency (Wilson 95 %) against predicted fraction per bin,
    with the count of jobs per bin below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in metrics["reliability"] if r["count"]]
    fig, (a, h) = plt.subplots(2, 1, figsize=(5.5, 6.5), height_ratios=(3, 1), sharex=True)
    a.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    if rows:
        x = np.array([r["mean_predicted"] for r in rows])
        y = np.array([r["observed_frequency"] for r in rows])
        lo = np.array([r["observed_interval"][0] for r in rows])
        hi = np.array([r["observed_interval"][1] for r in rows])
        a.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o", capsize=3, label="observed (95 % Wilson)")
    a.set_xlim(-0.02, 1.02)
    a.set_ylim(-0.02, 1.02)
    a.set_ylabel("executed success frequency")
    a.set_title(
        f"{metrics['n']} push jobs: Brier {metrics['brier_score']:.3f} "
        f"(base rate {metrics['brier_score_base_rate']:.3f})"
    )
    a.legend(loc="upper left")
    a.grid(alpha=0.3)
    centres = [0.5 * (r["bin"][0] + r["bin"][1]) for r in metrics["reliability"]]
    h.bar(centres, [r["count"] for r in metrics["reliability"]], width=0.09, color="0.6")
    h.set_xlabel("predicted success fraction (band)")
    h.set_ylabel("jobs")
    fig.tight_layout()
    path = out / "reliability.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------- the band's shortcut
def compare_subsample(
    n_jobs: int,
    seed: int = 0,
    subsamples: Sequence[int] = (1, 2),
    planner_params: PushPlannerParams | None = None,
    config: BandJobsConfig | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Bands of random push jobs computed with the band's controller deciding every k periods,
    for each k of ``subsamples``, on the same sampled worlds: CPU time per band, and (against
    the smallest k) how far the runs' final poses and the success fractions move."""
    pp = planner_params or PushPlannerParams()
    cfg = config or BandJobsConfig()
    ks = sorted(set(int(k) for k in subsamples))
    rng = np.random.default_rng(seed)
    cpu: dict[int, list[float]] = {k: [] for k in ks}
    wall: dict[int, list[float]] = {k: [] for k in ks}
    frac: dict[int, list[float]] = {k: [] for k in ks}
    d_final: dict[int, list[float]] = {k: [] for k in ks}
    agree: dict[int, list[bool]] = {k: [] for k in ks}
    lengths: list[float] = []
    it: Iterable[int] = range(n_jobs)
    if progress is not None:
        it = progress(it, n_jobs)
    for _ in it:
        geom, plan = _planned_job(rng, cfg, pp)
        planner = PushPlanner(pp)
        worlds = planner.band_worlds(seed=int(rng.integers(2**31)))
        assert plan.candidate is not None
        lengths.append(plan.candidate.distance_m)
        bands: dict[int, BandResult] = {}
        for k in ks:
            c0, w0 = time.process_time(), time.perf_counter()
            bands[k] = planner.outcome_band(geom, plan.candidate, plan.waypoints_W, worlds, k)
            cpu[k].append(time.process_time() - c0)
            wall[k].append(time.perf_counter() - w0)
            frac[k].append(bands[k].success_fraction)
        ref = bands[ks[0]]
        for k in ks:
            for t, t0, s, s0 in zip(
                bands[k].trajectories, ref.trajectories, bands[k].success, ref.success, strict=True
            ):
                d_final[k].append(float(np.linalg.norm(t[-1, :2] - t0[-1, :2])))
                agree[k].append(s == s0)
    out: dict[str, Any] = {
        "jobs": n_jobs,
        "seed": seed,
        "runs_per_band": pp.band_runs,
        "reference_subsample": ks[0],
        "push_length_m_p50": float(np.median(lengths)),
        "per_subsample": {},
    }
    for k in ks:
        df = np.array(d_final[k])
        out["per_subsample"][str(k)] = {
            "band_cpu_s_p50": float(np.median(cpu[k])),
            "band_cpu_s_max": float(np.max(cpu[k])),
            "band_wall_s_p50": float(np.median(wall[k])),
            "success_fraction_mean": float(np.mean(frac[k])),
            "success_fraction_abs_diff_mean": float(
                np.mean(np.abs(np.subtract(frac[k], frac[ks[0]])))
            ),
            "final_position_diff_m_p50": float(np.median(df)),
            "final_position_diff_m_p90": float(np.percentile(df, 90)),
            "run_outcome_agreement": float(np.mean(agree[k])),
        }
    return out


def _planned_job(
    rng: np.random.Generator, cfg: BandJobsConfig, pp: PushPlannerParams
) -> tuple[SceneGeometry, PushPlan]:
    """A random push job the planner accepts (planned without a band)."""
    for _ in range(cfg.max_draws_factor * 10):
        job = random_push_job(rng, cfg)
        geom = obstacles_from_scene(scene_estimate(job.scene, rng, cfg))
        plan = PushPlanner(replace(pp, band_runs=0)).plan_to(
            geom, job.object_id, np.asarray(job.target_xy), None
        )
        if plan.success and plan.candidate is not None:
            return geom, plan
    raise RuntimeError("no plannable push job drawn")

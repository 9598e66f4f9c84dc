"""Seed 001 §2 experiments in simulation: Tables 2–3 (grasp success without/with refinement),
pose accuracy over random cluttered scenes, slider tracking, and the perception benchmark.

All of them run the real perception code (``perception_worker``) against frames rendered by
``sim.camera`` from scenes of ``sim.scene``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from control_worker.grasp.gripper import GripperModel
from perception_worker.keypoints import SimulatedDopeDetector, WeightFreeDetector
from perception_worker.metrics import accuracy_at, add, add_s, auc_add, rotation_error_deg
from perception_worker.models import default_models
from perception_worker.refine import RefineParams, refine_pose
from perception_worker.scene_estimate import ObjectEstimate, SceneEstimate, estimate_scene
from perception_worker.tracking import MarkerSpec, SliderTracker
from sim.camera import STREAM_SCALE, Frame, RgbdCamera, wrist_pose
from sim.scene import Marker, Scene, SceneObject, make_apple, planar_pose, random_pick_scene

# Tables 2–3: five apples of clearly different sizes (scale of the CAD apple; apple 1 is the
# CAD size, as the one the seed's DOPE got right without refinement), five table locations
# (m, relative to the point the wrist camera looks at) and three attempts each.
TABLE_SCALES = (1.00, 0.93, 1.03, 0.86, 0.80)
TABLE_LOCATIONS = ((0.0, 0.0), (0.10, 0.08), (0.10, -0.08), (-0.08, 0.10), (-0.08, -0.10))
TABLE_ATTEMPTS = 3
GRIPPER = GripperModel()  # the seed's WSG 32 with tactile fingers (control_worker.grasp.gripper)


# ----------------------------------------------------------------------------- grasp outcome


@dataclass(frozen=True)
class GraspCheck:
    success: bool
    reason: str


def grasp_outcome(
    est_center_W: np.ndarray,
    est_width: float,
    true: SceneObject,
    closing_yaw: float,
    gripper: GripperModel = GRIPPER,
) -> GraspCheck:
    """Would a top-down parallel grasp, planned at the estimated pose, hold the apple?

    The TCP goes to the estimated centre with the fingers opened to ``opening_for(est_width)``
    and closes along the horizontal axis at ``closing_yaw``. It holds when: the opening fits the
    stroke; both open fingers clear the real apple on the way down (no finger lands on it); the
    fingertips stay above the table; the pads (``pad_length`` tall, ``finger_width`` wide) cover
    the apple's widest section (vertical error ≤ pad_length/2, error across the closing axis ≤
    finger_width/2).
    """
    opening = gripper.opening_for(est_width)
    if opening > gripper.max_opening_m + 1e-9:
        return GraspCheck(
            False,
            f"estimated width {est_width * 1000:.0f} mm needs {opening * 1000:.0f} mm > stroke",
        )
    e = np.asarray(est_center_W, float) - true.X_WO[:3, 3]
    c, s = np.cos(closing_yaw), np.sin(closing_yaw)
    e_close = float(e[0] * c + e[1] * s)
    e_across = float(-e[0] * s + e[1] * c)
    true_w = float(max(true.size[0], true.size[1]))
    if opening / 2 < true_w / 2 + abs(e_close):
        return GraspCheck(False, "a finger lands on the apple")
    if est_center_W[2] - gripper.pad_length_m / 2 < 0.0:
        return GraspCheck(False, "fingertips hit the table")
    if abs(e[2]) > gripper.pad_length_m / 2:
        return GraspCheck(False, f"contact {e[2] * 1000:+.0f} mm off the apple's equator")
    if abs(e_across) > gripper.finger_width_m / 2:
        return GraspCheck(False, f"pads {e_across * 1000:+.0f} mm off the apple's centre line")
    return GraspCheck(True, "held")


# ----------------------------------------------------------------------------- Tables 2–3


def _apple_estimate(est: SceneEstimate) -> ObjectEstimate | None:
    apples = [o for o in est.objects if o.kind == "apple" and o.success]
    return apples[0] if apples else None


def run_table(
    *,
    seed: int = 0,
    scales: Sequence[float] = TABLE_SCALES,
    locations: Sequence[tuple[float, float]] = TABLE_LOCATIONS,
    attempts: int = TABLE_ATTEMPTS,
    camera: RgbdCamera | None = None,
    pixel_sigma: float = 1.5,
    gripper: GripperModel = GRIPPER,
    progress: Callable[[Any], Any] = iter,
) -> dict[str, Any]:
    """Grasp success rate per (apple, location) without and with pose refinement."""
    rng = np.random.default_rng(seed)
    cam = RgbdCamera() if camera is None else camera
    cam.X_WC = wrist_pose()
    models = default_models()
    nA, nL = len(scales), len(locations)
    ok = {"without": np.zeros((nA, nL)), "with": np.zeros((nA, nL))}
    trials = []
    for i, j, k in progress(
        [(i, j, k) for i in range(nA) for j in range(nL) for k in range(attempts)]
    ):
        apple = make_apple(
            "apple_0", locations[j], scales[i], yaw=float(rng.uniform(-np.pi, np.pi))
        )
        frame = cam.render(Scene((apple,)), rng)
        closing = float(rng.uniform(-np.pi, np.pi))
        row: dict[str, Any] = {
            "apple": i + 1,
            "location": j + 1,
            "attempt": k + 1,
            "scale": scales[i],
        }
        for mode, do_refine in (("without", False), ("with", True)):
            det = SimulatedDopeDetector(
                frame.truth(),
                pixel_sigma=pixel_sigma,
                rng=np.random.default_rng(rng.integers(1 << 32)),
            )
            est = estimate_scene(
                frame.rgb,
                frame.depth_m,
                frame.K,
                frame.X_WC,
                source=det,
                models=models,
                refine=do_refine,
            )
            a = _apple_estimate(est)
            if a is None:
                chk = GraspCheck(False, f"no apple estimate: {est.reason}")
                err = float("nan")
            else:
                chk = grasp_outcome(
                    a.X_WO[:3, 3], float(max(a.size[0], a.size[1])), apple, closing, gripper
                )
                err = float(np.linalg.norm(a.X_WO[:3, 3] - apple.X_WO[:3, 3]))
            ok[mode][i, j] += chk.success / attempts
            row[mode] = {"success": chk.success, "reason": chk.reason, "position_error_m": err}
        trials.append(row)
    return {
        "experiment": "perception-table (seed 001 Tables 2-3)",
        "seed": seed,
        "apple_scales": list(scales),
        "apple_widths_m": [float(s * max(models["apple"].size[:2])) for s in scales],
        "locations_m": [list(p) for p in locations],
        "attempts": attempts,
        "success_rate_without_refinement": ok["without"].round(4).tolist(),
        "success_rate_with_refinement": ok["with"].round(4).tolist(),
        "overall_without": float(ok["without"].mean()),
        "overall_with": float(ok["with"].mean()),
        "trials": trials,
    }


def plot_table(metrics: dict[str, Any], path: Path) -> None:
    """Plot the success-rate tables (without and with refinement) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    for ax, key, title in zip(
        axes,
        ("success_rate_without_refinement", "success_rate_with_refinement"),
        ("Table 2: without pose refinement", "Table 3: with pose refinement"),
        strict=True,
    ):
        g = np.asarray(metrics[key]) * 100
        im = ax.imshow(g, vmin=0, vmax=100, cmap="RdYlGn")
        for (r, c), v in np.ndenumerate(g):
            ax.text(c, r, f"{v:.0f}%", ha="center", va="center", fontsize=9)
        ax.set_xticks(range(g.shape[1]), [f"loc {j + 1}" for j in range(g.shape[1])])
        ax.set_yticks(
            range(g.shape[0]),
            [f"apple {i + 1} (×{s:.2f})" for i, s in enumerate(metrics["apple_scales"])],
        )
        ax.set_title(title)
    fig.colorbar(im, ax=axes, label="grasp success rate [%]")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- accuracy


def _stats(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray([v for v in x if np.isfinite(v)], float)
    if a.size == 0:
        return {"n": 0, "median": float("nan"), "p95": float("nan"), "mean": float("nan")}
    return {
        "n": int(a.size),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "mean": float(a.mean()),
    }


def _nearest(scene: Scene, kind: str, p: np.ndarray) -> SceneObject:
    return min(scene.of_kind(kind), key=lambda o: float(np.linalg.norm(o.X_WO[:3, 3] - p)))


def push_step(rng: np.random.Generator, obj: SceneObject) -> np.ndarray:
    """A brick pose after one camera period of pushing (a few mm and about a degree)."""
    X = obj.X_WO
    th = float(np.arctan2(X[1, 0], X[0, 0]))
    dx, dy = rng.normal(0.0, 0.003, 2)
    return planar_pose(
        X[0, 3] + dx, X[1, 3] + dy, th + float(rng.normal(0.0, np.radians(1.5))), X[2, 3]
    )


def run_accuracy(
    *,
    n_scenes: int = 200,
    seed: int = 0,
    camera: RgbdCamera | None = None,
    pixel_sigma: float = 1.5,
    weight_free: bool = True,
    shape_jitter: float = 0.0,
    progress: Callable[[Any], Any] = iter,
) -> dict[str, Any]:
    """Pose, size and tracking errors over random cluttered scenes (section 6 layout).

    ``shape_jitter``: real apples differ from the CAD's proportions by up to this fraction per
    axis (0: every apple is an exactly scaled CAD apple, the seed's assumption).
    """
    rng = np.random.default_rng(seed)
    cam = RgbdCamera() if camera is None else camera
    models = default_models()
    marker = Marker(cv2.aruco.DICT_4X4_50, 7, 0.04)
    err: dict[str, list[float]] = {
        k: []
        for k in (
            "apple_pnp",
            "apple_refined",
            "brick_pnp",
            "brick_refined",
            "apple_dim",
            "brick_dim",
            "apple_adds_pnp",
            "apple_adds_refined",
            "brick_add_pnp",
            "brick_add_refined",
            "brick_rot_deg",
            "track_depth_pos",
            "track_depth_deg",
            "track_marker_pos",
            "track_marker_deg",
            "wf_apple_pos",
            "wf_apple_dim",
            "wf_brick_pos",
            "wf_brick_dim",
        )
    }
    counts = {
        "objects": 0,
        "detected": 0,
        "refined_ok": 0,
        "wf_apples": 0,
        "wf_bricks": 0,
        "track_depth_ok": 0,
        "track_marker_ok": 0,
    }
    for _ in progress(range(n_scenes)):
        scene = random_pick_scene(rng, shape_jitter=shape_jitter)
        b0 = scene["brick_0"]
        scene = Scene(
            tuple(replace(o, marker=marker) if o.id == "brick_0" else o for o in scene.objects)
        )
        frame = cam.render(scene, rng)
        det = SimulatedDopeDetector(
            frame.truth(), pixel_sigma=pixel_sigma, rng=np.random.default_rng(rng.integers(1 << 32))
        )
        est = estimate_scene(
            frame.rgb, frame.depth_m, frame.K, frame.X_WC, source=det, models=models
        )
        counts["objects"] += len(scene.objects)
        found = {o.truth_id: o for o in est.objects}
        for obj in scene.objects:
            o = found.get(obj.id)
            k = obj.kind
            pts = obj.vertices
            X_CO_true = frame.X_CO(obj.id)
            metric = add_s if k == "apple" else add
            if o is None:
                for key in (f"{k}_pnp", f"{k}_refined"):
                    err[key].append(float("inf"))
                err["apple_adds_pnp" if k == "apple" else "brick_add_pnp"].append(float("inf"))
                err["apple_adds_refined" if k == "apple" else "brick_add_refined"].append(
                    float("inf")
                )
                continue
            counts["detected"] += 1
            X_pnp_W = frame.X_WC @ o.X_CO_pnp
            err[f"{k}_pnp"].append(float(np.linalg.norm(X_pnp_W[:3, 3] - obj.X_WO[:3, 3])))
            pkey = "apple_adds" if k == "apple" else "brick_add"
            err[f"{pkey}_pnp"].append(
                metric(
                    o.X_CO_pnp[:3, :3], o.X_CO_pnp[:3, 3], X_CO_true[:3, :3], X_CO_true[:3, 3], pts
                )
            )
            if o.success and o.refined:
                counts["refined_ok"] += 1
                err[f"{k}_refined"].append(float(np.linalg.norm(o.X_WO[:3, 3] - obj.X_WO[:3, 3])))
                err[f"{k}_dim"].append(float(np.max(np.abs(o.size / obj.size - 1))))
                err[f"{pkey}_refined"].append(
                    metric(o.X_CO[:3, :3], o.X_CO[:3, 3], X_CO_true[:3, :3], X_CO_true[:3, 3], pts)
                )
                if k == "brick":
                    err["brick_rot_deg"].append(
                        rotation_error_deg(o.X_WO[:3, :3], obj.X_WO[:3, :3])
                    )
            else:
                err[f"{k}_refined"].append(float("inf"))
                err[f"{pkey}_refined"].append(float("inf"))
        if weight_free:
            wf = estimate_scene(
                frame.rgb,
                frame.depth_m,
                frame.K,
                frame.X_WC,
                source=WeightFreeDetector(),
                models=models,
            )
            for o in wf.objects:
                if not o.success:
                    continue
                obj = _nearest(scene, o.kind, o.X_WO[:3, 3])
                counts[f"wf_{o.kind}s"] += 1
                err[f"wf_{o.kind}_pos"].append(
                    float(np.linalg.norm(o.X_WO[:3, 3] - obj.X_WO[:3, 3]))
                )
                err[f"wf_{o.kind}_dim"].append(float(np.max(np.abs(o.size / obj.size - 1))))
        # Slider tracking: brick_0 moved by one push step, tracked from the previous pose.
        th0 = float(np.arctan2(b0.X_WO[1, 0], b0.X_WO[0, 0]))
        prev = np.array([b0.X_WO[0, 3], b0.X_WO[1, 3], th0])
        X_new = push_step(rng, b0)
        moved = cam.render(scene.with_pose("brick_0", X_new), rng)
        th1 = prev[2] + float(np.angle(np.exp(1j * (np.arctan2(X_new[1, 0], X_new[0, 0]) - th0))))
        for name, spec in (
            ("depth", None),
            ("marker", MarkerSpec(marker.dictionary, marker.marker_id, marker.length_m)),
        ):
            tr = SliderTracker(b0.size, prev, marker=spec)
            r = tr.update(moved.depth_m, moved.rgb, moved.K, moved.X_WC)
            if r.success and (spec is None or r.source == "marker"):
                counts[f"track_{name}_ok"] += 1
                err[f"track_{name}_pos"].append(
                    float(np.hypot(r.x - X_new[0, 3], r.y - X_new[1, 3]))
                )
                err[f"track_{name}_deg"].append(float(np.degrees(abs(r.theta - th1))))
    mm = {
        k: {q: (v * 1000 if q != "n" else v) for q, v in _stats(err[k]).items()}
        for k in err
        if not k.endswith(("dim", "deg"))
    }
    pct = {
        k: {q: (v * 100 if q != "n" else v) for q, v in _stats(err[k]).items()}
        for k in err
        if k.endswith("dim")
    }
    deg = {k: _stats(err[k]) for k in err if k.endswith("deg")}
    out = {
        "experiment": "perception-accuracy (seed 001 section 2, section 6 scenes)",
        "seed": seed,
        "n_scenes": n_scenes,
        "pixel_sigma_px": pixel_sigma,
        "apple_shape_jitter": shape_jitter,
        "counts": counts,
        "position_error_mm": {
            k: mm[k] for k in ("apple_pnp", "apple_refined", "brick_pnp", "brick_refined")
        },
        "dimension_error_pct": {k: pct[k] for k in ("apple_dim", "brick_dim")},
        "auc_add_10cm": {
            "apple_adds_pnp": auc_add(np.asarray(err["apple_adds_pnp"])),
            "apple_adds_refined": auc_add(np.asarray(err["apple_adds_refined"])),
            "brick_add_pnp": auc_add(np.asarray(err["brick_add_pnp"])),
            "brick_add_refined": auc_add(np.asarray(err["brick_add_refined"])),
        },
        "accuracy_at_2cm": {
            k: accuracy_at(np.asarray(err[k]), 0.02)
            for k in ("apple_adds_pnp", "apple_adds_refined", "brick_add_pnp", "brick_add_refined")
        },
        "brick_rotation_error_deg": deg["brick_rot_deg"],
        "tracking": {
            "depth_position_mm": mm["track_depth_pos"],
            "depth_yaw_deg": deg["track_depth_deg"],
            "marker_position_mm": mm["track_marker_pos"],
            "marker_yaw_deg": deg["track_marker_deg"],
        },
        "weight_free": {
            "apple_position_mm": mm["wf_apple_pos"],
            "apple_dimension_pct": pct["wf_apple_dim"],
            "brick_position_mm": mm["wf_brick_pos"],
            "brick_dimension_pct": pct["wf_brick_dim"],
        }
        if weight_free
        else None,
    }
    ap, br = mm["apple_refined"], mm["brick_refined"]
    out["targets"] = {
        "refined_median_le_5mm": bool(max(ap["median"], br["median"]) <= 5.0),
        "refined_p95_le_10mm": bool(max(ap["p95"], br["p95"]) <= 10.0),
        "dimensions_within_3pct_p95": bool(
            max(pct["apple_dim"]["p95"], pct["brick_dim"]["p95"]) <= 3.0
        ),
        "tracking_depth_median_le_2mm_1deg": bool(
            mm["track_depth_pos"]["median"] <= 2.0 and deg["track_depth_deg"]["median"] <= 1.0
        ),
    }
    out["_raw_mm"] = {
        k: [v * 1000 for v in err[k]]
        for k in ("apple_pnp", "apple_refined", "brick_pnp", "brick_refined")
    }
    return out


def plot_accuracy(metrics: dict[str, Any], path: Path) -> None:
    """Plot the position-error distributions of apples and bricks to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    raw = metrics["_raw_mm"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, kind in zip(axes, ("apple", "brick"), strict=True):
        for key, lab in (
            (f"{kind}_pnp", "PnP (CAD size)"),
            (f"{kind}_refined", "after refinement"),
        ):
            e = np.sort(np.asarray(raw[key], float))
            e = e[np.isfinite(e)]
            ax.plot(e, np.arange(1, len(e) + 1) / max(len(raw[key]), 1), label=lab)
        ax.set_xscale("log")
        ax.set_xlabel("position error [mm]")
        ax.set_ylabel("fraction of objects")
        ax.set_title(f"{kind}: {metrics['n_scenes']} random scenes")
        ax.axvline(5, ls=":", c="gray")
        ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- bench


def _median_ms(fn: Callable[[], Any], repeat: int) -> tuple[float, float]:
    """Median wall and CPU (process, all threads) time of ``fn`` in ms, after one warm-up."""
    fn()  # warm-up (BVH build, caches)
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall) * 1000), float(np.median(cpu) * 1000)


def run_bench(*, repeat: int = 30, seed: int = 0) -> dict[str, Any]:
    """Median wall times (ms) of the perception steps on a 640 × 480 frame."""
    rng = np.random.default_rng(seed)
    cam = RgbdCamera()
    models = default_models()
    scene = random_pick_scene(rng, apple_scale=1.15)
    frame: Frame = cam.render(scene, rng)
    det = SimulatedDopeDetector(frame.truth(), rng=np.random.default_rng(1))
    d = det.detect(frame.rgb, frame.depth_m, frame.K)[0]
    from perception_worker.pnp import solve_cuboid_pnp

    pnp = solve_cuboid_pnp(d.keypoints_px, d.cuboid_size, frame.K)
    apple = models["apple"]
    cf = refine_pose(frame.depth_m, frame.K, pnp.R_CO, pnp.t_CO, apple)
    se = refine_pose(
        frame.depth_m, frame.K, pnp.R_CO, pnp.t_CO, apple, RefineParams(method="search")
    )
    b0 = scene["brick_0"]
    th = float(np.arctan2(b0.X_WO[1, 0], b0.X_WO[0, 0]))
    tracker = SliderTracker(b0.size, np.array([b0.X_WO[0, 3], b0.X_WO[1, 3], th]))
    wf = WeightFreeDetector()
    few = max(3, repeat // 5)
    timed = {
        "refine_closed_form": (
            lambda: refine_pose(frame.depth_m, frame.K, pnp.R_CO, pnp.t_CO, apple),
            repeat,
        ),
        "refine_search": (
            lambda: refine_pose(
                frame.depth_m, frame.K, pnp.R_CO, pnp.t_CO, apple, RefineParams(method="search")
            ),
            repeat,
        ),
        "pnp": (lambda: solve_cuboid_pnp(d.keypoints_px, d.cuboid_size, frame.K), repeat),
        "track_update_depth": (
            lambda: tracker.update(frame.depth_m, frame.rgb, frame.K, frame.X_WC),
            repeat,
        ),
        "scene_estimate_sim_dope": (
            lambda: estimate_scene(
                frame.rgb,
                frame.depth_m,
                frame.K,
                frame.X_WC,
                source=SimulatedDopeDetector(frame.truth()),
                models=models,
            ),
            repeat,
        ),
        "scene_estimate_weight_free": (
            lambda: estimate_scene(
                frame.rgb, frame.depth_m, frame.K, frame.X_WC, source=wf, models=models
            ),
            few,
        ),
        "render_frame": (lambda: cam.render(scene, rng), few),
    }
    # The push loop's tracker: one frame of the cell's stream profile (320 × 240), the pusher
    # rod touching the brick's face; render_stream_frame is the sim cell's cost per period.
    from perception_worker.tracking import SliderTrack
    from sim.camera import pusher_body

    stream = RgbdCamera.scaled(STREAM_SCALE)
    stream.X_WC = cam.X_WC
    a = b0.size[0] / 2 + 0.006  # the rod's axis, behind the −x face
    p_rod = b0.X_WO[:2, 3] - a * b0.X_WO[:2, 0]
    rod = (pusher_body(p_rod),)
    sframe = stream.render(scene, rng, rod)
    track = SliderTrack("brick_0", b0.size, np.array([b0.X_WO[0, 3], b0.X_WO[1, 3], th]))
    timed["track_update_stream"] = (
        lambda: track.update(sframe.depth_m, sframe.rgb, sframe.K, sframe.X_WC, 0.0),
        repeat,
    )
    timed["render_stream_frame"] = (lambda: stream.render(scene, rng, rod), repeat)
    out: dict[str, Any] = {
        "bench": "perception",
        "repeat": repeat,
        "image": [cam.width, cam.height],
        "stream_image": [stream.width, stream.height],
        "track_stream_ok": bool(
            track.update(sframe.depth_m, sframe.rgb, sframe.K, sframe.X_WC, 0.0).success
        ),
        "apple_roi_rays": cf.n_pixels,
        "search_renders": se.renders,
        "closed_form_vs_search_mm": float(np.linalg.norm(cf.t_CO - se.t_CO) * 1000),
    }
    for name, (fn, n) in timed.items():
        out[f"{name}_ms"], out[f"{name}_cpu_ms"] = _median_ms(fn, n)
    out["note"] = (
        "medians; *_ms is wall clock, *_cpu_ms process CPU over all threads; on a shared "
        "machine the wall times are inflated by other jobs"
    )
    return out

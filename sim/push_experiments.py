"""The seed's pushing experiments (seed 001 §5.1–5.3) reproduced against the simulated plant.

Every scenario runs under the same realistic conditions: a loop delay of 3 periods, a plant
μ_sp 20 % below the nominal model's, and one of two feedbacks (``--feedback``):

* ``tracker`` (default): every period the plant's true brick and the pusher rod are rendered
  with ``sim.camera`` (320 × 240, the cell's stream profile), and ``perception_worker.tracking``
  — the perception worker's code — tracks the brick in the frame. The frame reaches the
  controller ``frame_latency_periods`` (1) after its capture; the robot's actuation delay is
  the rest of the 3 (2). The controller compensates the delay it measures from the capture
  stamp (``PushController.step`` with the frame's age) and its FIFO the actuation delay;
  p_y is the pusher's logged position at capture seen from the tracked pose.
* ``noisy-truth``: the seed's idealised measurement, true pose + σ = 1 mm / 0.5° white noise,
  with the whole 3-period delay as actuation (the controller's constant d = 3).
``run_scenario`` returns the per-period log and ``metrics``; ``write_figures`` draws the
seed's layout (x, y, θ, p_y against their references; u_n, u_t; the chosen mode).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from control_worker.push.control import PushController
from control_worker.push.params import TABLE4_MU_P, TABLE4_W, PushControlParams
from control_worker.push.trajectory import error_in_frame
from sim.camera import STREAM_SCALE
from sim.mujoco_plant import MuJoCoPlantParams, MuJoCoPusherPlant
from sim.pusher_plant import PlantParams, PusherSliderPlant

Array = NDArray[np.float64]

SCENARIOS = ("open-loop", "std-mpc", "dc-mpc", "proposed", "disturbance", "trajectory")
PLANTS = ("model", "mujoco")
Plant = PusherSliderPlant | MuJoCoPusherPlant
FEEDBACKS = ("tracker", "noisy-truth")
MODE_CODE = {"ST": 0, "SL": 1, "SR": -1}


@dataclass(frozen=True)
class Conditions:
    """The realistic conditions shared by all scenarios (overridable for tests)."""

    pose_noise_xy: float = 0.001  # m
    pose_noise_theta: float = math.radians(0.5)
    plant_delay: int = 3  # periods
    mu_p_mismatch: float = -0.20  # plant μ_sp = (1 + this) · the nominal model's μ_sp
    process_noise_v: float = 0.0002  # m/s per period
    # initial state [x, y, θ, p_y]: the pusher placed by hand 2 cm off the face centre, as in
    # the seed's Fig. 12, and a small heading error
    x0: tuple[float, float, float, float] = (0.0, 0.0, math.radians(2.0), 0.02)
    line_length: float = 0.30  # m, straight-line scenarios (P1 = [0.30, 0])
    trajectory_points: tuple[tuple[float, float], ...] = ((0.07, 0.0), (0.12, 0.10))
    shoves: tuple[tuple[float, float], ...] = ((6.0, 0.024), (36.0, 0.020))  # (t, Δy)
    t_max_factor: float = 1.6  # run at most this × the nominal duration (+10 s)
    frame_latency_periods: int = 1  # tracker feedback: capture → estimate at the controller
    camera_scale: float = STREAM_SCALE  # tracker feedback: the sim cell's stream profile
    slider_height_m: float = 0.056  # the juice brick's height (perception_worker.models)
    # a run is `completed` when the controller reached its goal and the true final pose is
    # within these of the last waypoint and the planned final heading
    goal_position_tol: float = 0.005  # m
    goal_heading_tol: float = math.radians(3.0)  # rad
    # the world: "model" integrates the quasi-static equations (with the nominal c × c_scale),
    # "mujoco" is the physics plant (sim/mujoco_plant.py) with the brick on `support`, and a
    # table whose halves y ≥ 0 / y < 0 have the friction mu_g_split (None: the nominal μ_g)
    plant: str = "model"
    c_scale: float = 1.0
    support: str = "corners"
    mu_g_split: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {self.plant!r}")
        if self.c_scale <= 0:
            raise ValueError("c_scale must be > 0")


@dataclass(frozen=True)
class ScenarioRun:
    name: str
    seed: int
    log: dict[str, Array]
    metrics: dict[str, Any]
    waypoints: tuple[tuple[float, float], ...]
    controller_params: dict[str, Any] = field(default_factory=dict)


# the baselines without our additions: raw measurements, Table 4's diagonal W_H, its W and μ_sp
_NONE_OF_OURS: dict[str, Any] = {
    "pose_filter_gain": 1.0,
    "riccati_terminal": False,
    "W": TABLE4_W,
    "mu_p": TABLE4_MU_P,
    "identify": False,
    "max_lead": math.inf,
}


def scenario_params(name: str, base: PushControlParams | None = None) -> PushControlParams:
    """Controller configuration of a scenario (seed §5.1: STD-MPC d=0, H_m=1, ε=0 …).

    The two baselines are the seed's: STD-MPC is the controller of its ref. [9] and DC-MPC
    adds only the delay compensation, so neither has our additions (they are not in the
    seed): raw measurements (``pose_filter_gain = 1``), Table 4's diagonal W_H
    (``riccati_terminal = False``), Table 4's W, the reference's own clock (``max_lead =
    inf``) and no identification.
    ``proposed`` and the scenarios built on it run with every contribution on, ours included."""
    p = base if base is not None else PushControlParams()
    if name == "std-mpc":
        return replace(p, d=0, H_m=1, epsilon=0.0, **_NONE_OF_OURS)
    if name == "dc-mpc":
        return replace(p, H_m=1, epsilon=0.0, **_NONE_OF_OURS)
    if name in ("proposed", "disturbance", "trajectory", "open-loop"):
        return p
    raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")


# The world's brick: the plants' own (PlantParams' defaults, Table 4's slider). A plant is built
# from it and from Conditions, never from the parameters a controller is run with, so that
# `--set mu_p=…` (or c, a, b) changes what the controller assumes and not the world it pushes.
BRICK = PlantParams()


def plant_mu_p(cond: Conditions, scale: float | None = None) -> float:
    """The plant's μ_sp: ``scale`` (default 1 + ``cond.mu_p_mismatch``) × the brick's."""
    return BRICK.mu_p * (1.0 + cond.mu_p_mismatch if scale is None else scale)


def plant_c(cond: Conditions) -> float:
    """The model plant's limit-surface c: ``cond.c_scale`` × the brick's."""
    return BRICK.model().c * cond.c_scale


def make_plant(
    p: PushControlParams,
    cond: Conditions,
    x0: Sequence[float],
    seed: int,
    shoves: tuple[tuple[float, float], ...] = (),
    mu_p_scale: float | None = None,
) -> Plant:
    """The world's plant (the brick with the realistic ``cond``: noise, delay,
    which world ``cond.plant``, its friction μ_sp = ``plant_mu_p(cond, mu_p_scale)``) stepped
    at the period of the controller ``p``."""
    # what both plants take alike: the brick, the controller's period, the world's friction,
    # delay, noise and shoves
    shared: dict[str, Any] = {
        "a": BRICK.a,
        "b": BRICK.b,
        "mu_g": BRICK.mu_g,
        "mass": BRICK.mass,
        "Ts": p.Ts,
        "mu_p": plant_mu_p(cond, mu_p_scale),
        "d": cond.plant_delay,
        "pose_noise_xy": cond.pose_noise_xy,
        "pose_noise_theta": cond.pose_noise_theta,
        "process_noise_v": cond.process_noise_v,
        "shoves": shoves,
    }
    if cond.plant == "mujoco":
        mj = MuJoCoPlantParams(**shared, mu_g_split=cond.mu_g_split, support=cond.support)
        return MuJoCoPusherPlant(mj, x0=tuple(x0), seed=seed)
    model = PlantParams(**shared, c=plant_c(cond))
    return PusherSliderPlant(model, x0=tuple(x0), seed=seed)


def true_parameters(cond: Conditions) -> dict[str, Any]:
    """The plant's own c and μ_p where it has them (the model plant), to judge the
    identification; the MuJoCo plant has no c (its support has a limit surface of its own)."""
    if cond.plant == "mujoco":
        return {"plant_mu_p": plant_mu_p(cond)}
    return {"plant_c": plant_c(cond), "plant_mu_p": plant_mu_p(cond)}


def plant_record(cond: Conditions) -> dict[str, Any]:
    """What distinguishes the world beyond noise and delay, for metrics.json."""
    if cond.plant == "mujoco":
        split = None if cond.mu_g_split is None else list(cond.mu_g_split)
        return {"support": cond.support, "table_mu_g_split": split}
    return {"plant_c_scale": cond.c_scale}


class NoisyTruth:
    """The seed's measurement: the plant's true state plus white noise, age 0."""

    name = "noisy-truth"

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.errors: list[Array] = []

    def measure(self, t: float) -> tuple[Array, float]:
        """(measured [x, y, θ, p_y] at its capture time, capture time)."""
        return self.plant.measure(), t

    def record(self) -> dict[str, Any]:
        """Nothing measured about perception (there is none)."""
        return {"feedback": self.name}


class TrackerFeedback:
    """The perception worker's slider tracker in the loop: render the plant's true scene (the
    brick and the pusher rod) every period, deliver the frame ``latency`` periods later, track
    it (``perception_worker.tracking.SliderTrack``), return the estimate with its capture stamp.
    Records the tracking error against the truth at capture, the tracker's and the renderer's
    time per frame."""

    name = "tracker"

    def __init__(
        self, plant: Plant, p: PushControlParams, cond: Conditions, seed: int,
        look_at_xy: tuple[float, float],
    ) -> None:  # fmt: skip
        from perception_worker.tracking import SliderTrack
        from sim.camera import RgbdCamera, look_at

        self.plant, self.p, self.cond = plant, p, cond
        self.size = np.array([p.a, p.b, cond.slider_height_m])
        self.cam = RgbdCamera.scaled(cond.camera_scale)
        tx, ty = look_at_xy
        self.cam.X_WC = look_at(np.array([tx - 0.12, ty, 0.55]), np.array([tx, ty, 0.0]))
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
        x0 = plant.true_state
        self.track = SliderTrack("slider", self.size, x0[:3].copy())
        self.pending: list[tuple[float, Any, Array, Array]] = []  # (t, frame, truth, pusher)
        self.last: tuple[Array, float] | None = None
        self.errors: list[Array] = []
        self.track_s: list[float] = []
        self.render_s: list[float] = []
        self.track_cpu_s: list[float] = []
        self.render_cpu_s: list[float] = []
        self.failures = 0
        self.lost = False

    def _capture(self, t: float) -> None:
        from sim.camera import pusher_body
        from sim.scene import Scene, make_brick

        q = self.plant.true_state
        scene = Scene((make_brick("slider", q[:2], float(q[2]), self.size),))
        t0, c0 = time.perf_counter(), time.process_time()
        frame = self.cam.render(scene, self.rng, (pusher_body(self.plant.pusher_W),))
        self.render_s.append(time.perf_counter() - t0)
        self.render_cpu_s.append(time.process_time() - c0)
        self.pending.append((t, frame, q.copy(), self.plant.pusher_W))

    def measure(self, t: float) -> tuple[Array, float]:
        """The newest estimate whose frame has arrived: ([x, y, θ, p_y] at capture, capture t)."""
        from control_worker.push.pusher_slider import rot_WS

        self._capture(t)
        due = t - self.cond.frame_latency_periods * self.p.Ts + 1e-9
        while self.pending and self.pending[0][0] <= due:
            tc, f, truth, p_W = self.pending.pop(0)
            c0 = time.process_time()
            est = self.track.update(f.depth_m, f.rgb, f.K, f.X_WC, tc)
            self.track_cpu_s.append(time.process_time() - c0)
            self.track_s.append(est.seconds)
            self.lost = self.lost or est.lost
            if not est.success:
                self.failures += 1
            q = est.pose
            r = rot_WS(float(q[2])).T @ (p_W - q[:2])
            self.last = (np.array([q[0], q[1], q[2], r[1]]), tc)
            d = np.asarray(q, float) - truth[:3]
            d[2] = math.atan2(math.sin(d[2]), math.cos(d[2]))
            self.errors.append(d)
        if self.last is None:  # before the first frame arrives: the tracker's initial pose
            q = self.track.tracker.pose
            r = rot_WS(float(q[2])).T @ (self.plant.pusher_W - q[:2])
            return np.array([q[0], q[1], q[2], r[1]]), t
        return self.last

    def record(self) -> dict[str, Any]:
        """Tracking error against the truth at capture, failures, tracker and renderer times."""
        e = np.asarray(self.errors) if self.errors else np.zeros((1, 3))
        pos = np.hypot(e[:, 0], e[:, 1])
        th = np.abs(e[:, 2])
        return {
            "feedback": self.name,
            "frames": len(self.errors),
            "failed_frames": self.failures,
            "lost": self.lost,
            "track_error_position_m_p50": float(np.median(pos)),
            "track_error_position_m_p95": float(np.percentile(pos, 95)),
            "track_error_theta_rad_p50": float(np.median(th)),
            "track_error_theta_rad_p95": float(np.percentile(th, 95)),
            "tracker_ms_p50": float(np.median(self.track_s) * 1e3) if self.track_s else None,
            "render_ms_p50": float(np.median(self.render_s) * 1e3) if self.render_s else None,
            "tracker_cpu_ms_p50": _ms_p50(self.track_cpu_s),
            "render_cpu_ms_p50": _ms_p50(self.render_cpu_s),
            "image": [self.cam.width, self.cam.height],
            "frame_latency_periods": self.cond.frame_latency_periods,
        }


def _ms_p50(seconds: list[float]) -> float | None:
    return float(np.median(seconds) * 1e3) if seconds else None


def feedback_setup(
    feedback: str, p: PushControlParams, cond: Conditions
) -> tuple[PushControlParams, Conditions]:
    """Controller and conditions of a feedback: with the tracker, ``frame_latency_periods`` of
    the loop delay is the camera's (measured from stamps), the rest the robot's actuation (the
    controller's constant d); the noise is the tracker's own, not the seed's white noise."""
    if feedback not in FEEDBACKS:
        raise ValueError(f"unknown feedback {feedback!r}; choose from {', '.join(FEEDBACKS)}")
    if feedback == "noisy-truth":
        return p, cond
    L = min(cond.frame_latency_periods, cond.plant_delay)
    cond = replace(cond, plant_delay=cond.plant_delay - L, pose_noise_xy=0.0, pose_noise_theta=0.0)
    return replace(p, d=max(p.d - L, 0)), cond


def controller_record(p: PushControlParams) -> dict[str, Any]:
    """Every controller parameter, for metrics.json: a run is reproducible from its record."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(p).items()}


def run_scenario(
    name: str,
    seed: int = 0,
    conditions: Conditions | None = None,
    params: PushControlParams | None = None,
    progress: Callable[[Iterable[int], int], Iterable[int]] | None = None,
    feedback: str = "tracker",
) -> ScenarioRun:
    """Run one closed-loop pushing scenario of seed 001 §5 against the simulated plant, with
    the slider measured by ``feedback`` (``FEEDBACKS``)."""
    cond = conditions if conditions is not None else Conditions()
    p = scenario_params(name, params)
    compensate = p.d > 0  # std-mpc compensates no delay, measured or not
    p, cond = feedback_setup(feedback, p, cond)
    waypoints = cond.trajectory_points if name == "trajectory" else ((cond.line_length, 0.0),)
    plant = make_plant(p, cond, cond.x0, seed, shoves=cond.shoves if name == "disturbance" else ())
    ctl = PushController(p)
    fb: NoisyTruth | TrackerFeedback = (
        NoisyTruth(plant)
        if feedback == "noisy-truth"
        else TrackerFeedback(plant, p, cond, seed, _view_centre(cond.x0, waypoints))
    )
    wall0, cpu0 = time.perf_counter(), time.process_time()
    x_meas, t_cap = fb.measure(0.0)
    ctl.reset(x_meas, waypoints, t0=0.0)
    traj = ctl.trajectory
    assert traj is not None
    # nominal duration: path length at ū plus rotations at α
    pts = [np.asarray(cond.x0[:2])] + [np.asarray(w) for w in waypoints]
    nominal = sum(float(np.hypot(*(pts[i + 1] - pts[i]))) for i in range(len(pts) - 1)) / p.u_nom[0]
    nominal += sum(abs(traj.X[i, 2] - traj.X[i - 1, 2]) for i in range(1, len(traj.X))) / p.alpha
    n_max = int((cond.t_max_factor * nominal + 10.0) / p.Ts)
    rows: dict[str, list[Any]] = {
        k: []
        for k in (
            "t",
            "x_true",
            "x_meas",
            "x_ref",
            "err_true",
            "u",
            "v_WP",
            "mode",
            "costs",
            "solve_ms",
            "segment",
            "in_contact",
            "ident",
        )
    }
    status, reason = "running", ""
    it: Iterable[int] = range(n_max)
    if progress is not None:
        it = progress(it, n_max)
    for k in it:
        t = k * p.Ts
        if name == "open-loop":
            step = None
            u = np.array(p.u_nom)  # no feedback: the nominal push along the initial line
            v_WP = np.array(p.u_nom)
            mode: str | None = None
            costs: tuple[float | None, ...] = (None, None, None)
            solve_ms = 0.0
            ref = traj.ref_pose(t)
            seg = 0
            done = float(plant.true_state[0]) >= cond.line_length
            if done:
                status, reason = "goal_reached", "pushed the full length open loop"
        else:
            step = ctl.step(x_meas, t, t - t_cap if compensate else 0.0)
            u, v_WP, mode, costs, solve_ms = step.u, step.v_WP, step.mode, step.costs, step.solve_ms
            ref = step.x_ref[:3]
            seg = step.segment
            done = step.done
            if step.status != "tracking":
                status, reason = step.status, step.reason
        x_true = plant.true_state
        rows["t"].append(t)
        rows["x_true"].append(x_true)
        rows["x_meas"].append(x_meas)
        rows["x_ref"].append(np.array([ref[0], ref[1], ref[2], 0.0]))
        rows["err_true"].append(error_in_frame(x_true, np.asarray(ref)))
        rows["u"].append(np.asarray(u, float))
        rows["v_WP"].append(np.asarray(v_WP, float))
        rows["mode"].append(MODE_CODE.get(mode, np.nan) if mode else np.nan)
        rows["costs"].append([np.nan if c is None else c for c in costs])
        rows["solve_ms"].append(solve_ms if mode is not None else np.nan)
        rows["segment"].append(seg)
        rows["in_contact"].append(plant.in_contact)
        est = ctl.ident_estimate
        rows["ident"].append([np.nan] * 3 if est is None else [est.c, est.mu_p, est.offset_y])
        if done:
            break
        if plant.failed:
            status, reason = "failed", plant.reason
            break
        plant.apply(v_WP)
        plant.step()
        x_meas, t_cap = fb.measure(t + p.Ts)
    else:
        status, reason = "time_limit", f"not finished after {n_max * p.Ts:.0f} s"
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    log = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    metrics = compute_metrics(name, log, status, reason, cond, waypoints, traj.X, p)
    est = ctl.ident_estimate
    if est is not None:
        metrics["identification"] = {**est.as_dict(), **true_parameters(cond)}
    metrics["perception"] = fb.record()
    metrics["wall_s"] = wall
    metrics["real_time_factor"] = float(log["t"][-1] + p.Ts) / wall if wall > 0 else None
    # the process's CPU seconds (every thread): what the run costs, whatever else the machine
    # runs meanwhile (wall time on a shared machine moves with its load)
    metrics["cpu_s"] = cpu
    metrics["real_time_factor_cpu"] = float(log["t"][-1] + p.Ts) / cpu if cpu > 0 else None
    wps = tuple((float(w[0]), float(w[1])) for w in waypoints)
    return ScenarioRun(
        name, seed, log, metrics, wps, {"d": p.d, "H": p.H, "H_m": p.H_m, "epsilon": p.epsilon}
    )


def _view_centre(x0: Sequence[float], waypoints: Sequence[Sequence[float]]) -> tuple[float, float]:
    """Where the camera looks: the middle of the push's extent."""
    pts = np.array([list(x0[:2])] + [list(w) for w in waypoints], float)
    c = (pts.min(axis=0) + pts.max(axis=0)) / 2
    return float(c[0]), float(c[1])


def _switches(modes: Array) -> int:
    m = modes[np.isfinite(modes)]
    return int(np.count_nonzero(np.diff(m) != 0)) if m.size > 1 else 0


def recovery_times(t: Array, y: Array, shoves, threshold: float = 0.005) -> list[dict[str, Any]]:
    """Per shove: the |y| peak after it, and the time from that peak back to |y| < threshold."""
    out = []
    times = [s[0] for s in shoves] + [float("inf")]
    for i, (ts, dy) in enumerate(shoves):
        win = (t >= ts) & (t < times[i + 1])
        if not np.any(win):
            out.append({"t_shove": ts, "dy": dy, "peak_m": None, "recovery_s": None})
            continue
        tw, yw = t[win], np.abs(y[win])
        k = int(np.argmax(yw))
        after = np.nonzero(yw[k:] < threshold)[0]
        # on the period clock (t = k Ts): 100 periods are 5.0 s, not 5.000000000000007
        rec = round(float(tw[k + after[0]] - tw[k]), 9) if after.size else None
        out.append(
            {
                "t_shove": ts,
                "dy": dy,
                "t_peak": float(tw[k]),
                "peak_m": float(yw[k]),
                "recovery_s": rec,
                "recovered": rec is not None,
            }
        )
    return out


def compute_metrics(name, log, status, reason, cond: Conditions, waypoints, X, p) -> dict[str, Any]:
    """The metrics of one scenario run from its log: tracking errors, effort, switches, timing."""
    t = log["t"]
    err = log["err_true"]
    y, th = err[:, 1], err[:, 2]
    last10 = t >= t[-1] - 10.0
    u = log["u"]
    solve = log["solve_ms"][np.isfinite(log["solve_ms"])]
    modes = log["mode"]
    goal = np.asarray(waypoints[-1])
    xt_end = log["x_true"][-1]
    pos_err = float(np.hypot(*(xt_end[:2] - goal)))
    head_err = float(math.atan2(math.sin(xt_end[2] - X[-1, 2]), math.cos(xt_end[2] - X[-1, 2])))
    within = pos_err <= cond.goal_position_tol and abs(head_err) <= cond.goal_heading_tol
    m: dict[str, Any] = {
        "scenario": name,
        "completed": status == "goal_reached" and within,
        "final_position_error_m": pos_err,
        "final_heading_error_rad": head_err,
        "goal_position_tol_m": cond.goal_position_tol,
        "goal_heading_tol_rad": cond.goal_heading_tol,
        "status": status,
        "reason": reason,
        "duration_s": float(t[-1]),
        "rms_y_m": float(np.sqrt(np.mean(y**2))),
        "rms_y_last10s_m": float(np.sqrt(np.mean(y[last10] ** 2))),
        "final_y_m": float(y[-1]),
        "rms_theta_rad": float(np.sqrt(np.mean(th**2))),
        "final_theta_rad": float(th[-1]),
        "max_abs_py_m": float(np.max(np.abs(log["x_true"][:, 3]))),
        "mode_switches": _switches(modes),
        "mode_switches_after_2s": _switches(modes[t >= 2.0]),
        "u_total_variation": float(np.sum(np.abs(np.diff(u, axis=0)))) if len(u) > 1 else 0.0,
        "solve_ms_p50": float(np.percentile(solve, 50)) if solve.size else None,
        "solve_ms_p99": float(np.percentile(solve, 99)) if solve.size else None,
        "controller": controller_record(p),
        "conditions": {
            "pose_noise_xy_m": cond.pose_noise_xy,
            "pose_noise_theta_rad": cond.pose_noise_theta,
            "plant_delay_periods": cond.plant_delay,
            "plant_mu_p": plant_mu_p(cond),
            "model_mu_p": p.mu_p,
            "process_noise_v": cond.process_noise_v,
            "x0": list(cond.x0),
            "plant": cond.plant,
            **plant_record(cond),
        },
    }
    if name == "open-loop":
        # open loop tracks nothing: errors are against the initial straight line (world x axis)
        xt = log["x_true"]
        m["final_y_m"] = float(xt[-1, 1] - cond.x0[1])
        m["final_theta_rad"] = float(xt[-1, 2])
    if name == "disturbance":
        m["recovery"] = recovery_times(t, y, cond.shoves)
    if name == "trajectory":
        m["final_heading_rad"] = float(xt_end[2])
        m["planned_final_heading_rad"] = float(X[-1, 2])
        m["final_heading_error_vs_segment_rad"] = float(th[-1])
        m["pose_matrix_X"] = np.asarray(X).tolist()
    return m


def write_figures(run: ScenarioRun, out: Path) -> list[Path]:
    """The seed's layout: (a) x (b) y (c) θ (d) p_y vs references, (e) u, (f) mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = run.log
    t, xt, xr = log["t"], log["x_true"], log["x_ref"]
    fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    labels = [("x (m)", 0), ("y (m)", 1), ("θ (deg)", 2), ("p_y (mm)", 3)]
    scale = [1.0, 1.0, 180 / math.pi, 1000.0]
    for (lab, i), a in zip(labels, ax.flat[:4], strict=True):
        a.plot(t, xt[:, i] * scale[i], label="true")
        a.plot(t, log["x_meas"][:, i] * scale[i], lw=0.5, alpha=0.5, label="measured")
        a.plot(t, xr[:, i] * scale[i], "k--", lw=1, label="reference")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    ax[2, 0].plot(t, log["u"][:, 0] * 1000, label="u_n")
    ax[2, 0].plot(t, log["u"][:, 1] * 1000, label="u_t")
    ax[2, 0].set_ylabel("u (mm/s)")
    ax[2, 0].legend(fontsize=7)
    ax[2, 0].grid(alpha=0.3)
    ax[2, 1].step(t, log["mode"], where="post")
    ax[2, 1].set_yticks([-1, 0, 1], ["SR", "ST", "SL"])
    ax[2, 1].set_ylabel("mode")
    ax[2, 1].grid(alpha=0.3)
    for a in ax[2]:
        a.set_xlabel("t (s)")
    fig.suptitle(f"{run.name} (seed {run.seed}): {run.metrics['status']}")
    fig.tight_layout()
    paths = [out / "figure.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    # the path in the plane, with the waypoints
    fig, a = plt.subplots(figsize=(6, 5))
    a.plot(xt[:, 0], xt[:, 1], label="slider (true)")
    a.plot(xr[:, 0], xr[:, 1], "k--", lw=1, label="reference")
    w = np.array(run.waypoints)
    a.plot(w[:, 0], w[:, 1], "ro", label="waypoints")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x (m)")
    a.set_ylabel("y (m)")
    a.legend(fontsize=8)
    a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "path.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


# ---------------------------------------------------------------------- push jobs to targets
@dataclass(frozen=True)
class TargetsConfig:
    """Random push-job targets: what a REST ``push`` job asks of the controller."""

    n: int = 16
    distance_m: tuple[float, float] = (0.03, 0.15)
    bearing_rad: tuple[float, float] = (-math.pi / 4, math.pi / 4)  # off the face normal
    mu_p_scale: tuple[float, float] = (0.7, 1.3)  # plant μ_sp = scale · nominal μ_sp, per run
    tolerance_m: float = 0.012  # control_worker.push.execution.PushExecParams.target_tol_m


def run_push_targets(
    seed: int = 0,
    config: TargetsConfig | None = None,
    conditions: Conditions | None = None,
    params: PushControlParams | None = None,
    progress: Callable[[Iterable[int], int], Iterable[int]] | None = None,
    feedback: str = "tracker",
) -> dict[str, Any]:
    """Pushes from rest to random targets (one waypoint each) in closed loop with the plant.

    The controller turns the slider first when the target is off the face normal (§3.4),
    then pushes it along the line; the figure of merit is the final distance to the target.
    Pose noise, process noise and the delay are those of ``Conditions``; μ_sp is drawn per run.
    """
    cfg = config if config is not None else TargetsConfig()
    cond = conditions if conditions is not None else Conditions()
    p = params if params is not None else PushControlParams()
    compensate = p.d > 0
    p, cond = feedback_setup(feedback, p, cond)
    rng = np.random.default_rng(seed)
    runs: list[dict[str, Any]] = []
    paths: list[Array] = []
    it: Iterable[int] = range(cfg.n)
    if progress is not None:
        it = progress(it, cfg.n)
    for _ in it:
        r, b = rng.uniform(*cfg.distance_m), rng.uniform(*cfg.bearing_rad)
        target = (float(r * math.cos(b)), float(r * math.sin(b)))
        scale = float(rng.uniform(*cfg.mu_p_scale))
        plant = make_plant(
            p, cond, (0.0, 0.0, 0.0, 0.0), int(rng.integers(2**31)), mu_p_scale=scale
        )
        ctl = PushController(p)
        fb: NoisyTruth | TrackerFeedback = (
            NoisyTruth(plant)
            if feedback == "noisy-truth"
            else TrackerFeedback(plant, p, cond, seed, (target[0] / 2, target[1] / 2))
        )
        z, t_cap = fb.measure(0.0)
        ctl.reset(z, [target], t0=0.0)
        traj = ctl.trajectory
        assert traj is not None
        nominal = r / p.u_nom[0] + abs(float(traj.X[0, 2])) / p.alpha
        status, reason, path = "time_limit", "", [plant.true_state[:2].copy()]
        for k in range(int((cond.t_max_factor * nominal + 10.0) / p.Ts)):
            step = ctl.step(z, k * p.Ts, k * p.Ts - t_cap if compensate else 0.0)
            if step.done:
                status, reason = step.status, step.reason
                break
            if plant.failed:
                status, reason = "failed", plant.reason
                break
            plant.apply(step.v_WP)
            plant.step()
            z, t_cap = fb.measure((k + 1) * p.Ts)
            path.append(plant.true_state[:2].copy())
        xt = plant.true_state
        dist = float(math.hypot(xt[0] - target[0], xt[1] - target[1]))
        runs.append(
            {
                "target_m": list(target),
                "bearing_rad": float(b),
                "plant_mu_p": plant_mu_p(cond, scale),
                "status": status,
                "reason": reason,
                "final_distance_m": dist,
                "within_tolerance": dist <= cfg.tolerance_m,
                "duration_s": plant.t,
                "final_theta_rad": float(xt[2]),
                "perception": fb.record(),
            }
        )
        paths.append(np.asarray(path))
    d = np.array([run["final_distance_m"] for run in runs])
    statuses: dict[str, int] = {}
    for run in runs:
        statuses[run["status"]] = statuses.get(run["status"], 0) + 1
    summary = {
        "n": cfg.n,
        "seed": seed,
        "feedback": feedback,
        "final_distance_m_p50": float(np.median(d)),
        "final_distance_m_p90": float(np.percentile(d, 90)),
        "final_distance_m_max": float(d.max()),
        "within_tolerance": float(np.mean(d <= cfg.tolerance_m)),
        "tolerance_m": cfg.tolerance_m,
        "statuses": statuses,
        "config": {
            "distance_m": list(cfg.distance_m),
            "bearing_rad": list(cfg.bearing_rad),
            "mu_p_scale": list(cfg.mu_p_scale),
            "plant": cond.plant,
            **plant_record(cond),
        },
        "controller": controller_record(p),
        "runs": runs,
    }
    return {"metrics": summary, "paths": paths}


def write_targets_figure(result: dict[str, Any], out: Path) -> Path:
    """Plot the random-target pushes' paths and end points to ``out``; returns the file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, a = plt.subplots(figsize=(6, 6))
    for run, path in zip(result["metrics"]["runs"], result["paths"], strict=True):
        (line,) = a.plot(path[:, 0], path[:, 1], lw=1)
        a.plot(*run["target_m"], "o", color=line.get_color())
        if not run["within_tolerance"]:
            a.plot(*run["target_m"], "rx", ms=10)
    a.plot(0, 0, "k+", ms=12)
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x (m)")
    a.set_ylabel("y (m)")
    m = result["metrics"]
    a.set_title(f"{m['n']} pushes: median {m['final_distance_m_p50'] * 1e3:.1f} mm from the target")
    a.grid(alpha=0.3)
    fig.tight_layout()
    path_out = out / "targets.png"
    fig.savefig(path_out, dpi=110)
    plt.close(fig)
    return path_out

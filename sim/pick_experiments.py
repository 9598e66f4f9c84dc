"""The pick experiments of seed 001: tactile grasp force control (Section 4.1) and the
cluttered-scene picks (Section 6, wired by ``server.cli.pick`` through the pipeline).

``run_grasp_experiment`` holds N random fruits (unknown mass 0.1–0.3 kg and friction, grasped
off-centre) through close → lift → transport (with an external bump) → place, once with the
f_ns + f_nd controller and once with a fixed force chosen for the heaviest fruit, and reports
drops, peak slip and peak grip force against the force that would just have held each fruit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from control_worker.grasp.execution import GraspMotionParams, GraspSession, min_jerk
from control_worker.grasp.force import GraspForceParams
from sim.grasp_plant import G, GraspPlant, GraspPlantParams, draw_fruit

# pad-plane axes of a vertical grasp (azimuth 0): x_G = −x_W, z_G = −z_W
# (see control_worker.grasp.gripper)
X_G_W = np.array([-1.0, 0.0, 0.0])
Z_G_W = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class GraspExperimentConfig:
    n_runs: int = 50
    seed: int = 0
    mass_range: tuple[float, float] = (0.1, 0.3)
    mu_range: tuple[float, float] = (0.6, 0.75)  # the controller knows the lower bound (0.6)
    k_a_range: tuple[float, float] = (0.0032, 0.0038)
    offset_range: tuple[float, float] = (0.005, 0.025)
    bump_n: tuple[float, float] = (2.0, 4.0)  # N, peak of a 40 ms half-sine during transport
    bump_lever_m: tuple[float, float] = (
        0.0,
        0.01,
    )  # its line of action passes this far off the grasp axis
    bump_s: float = 0.04
    bruise_limit_n: float = 25.0  # N: our stated limit (≈0.1 MPa mean pad pressure on the apple)


def baseline_force(
    force: GraspForceParams, motion: GraspMotionParams, cfg: GraspExperimentConfig
) -> float:
    """Fixed grip force for the heaviest fruit at the largest offset and the peak accelerations,
    with the controller's nominal contact and margin (what an engineer without tactile
    feedback would set)."""
    a_lift = 5.7735 * motion.lift_m / motion.lift_s**2
    a_tr = 5.7735 * float(np.hypot(*motion.transport_W)) / motion.transport_s**2
    m = cfg.mass_range[1]
    F = m * float(np.hypot(G + a_lift, a_tr))
    tau = cfg.offset_range[1] * F
    return force.contact.min_normal_force(F / 2, tau / 2, force.margin, f_hi=force.f_max)


def _hold(
    fixed: float | None,
    cfg: GraspExperimentConfig,
    motion: GraspMotionParams,
    force: GraspForceParams,
    plant_params: GraspPlantParams,
    on_period: Callable[[int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Run all fruits once (same draws for both arms of the comparison: same seed)."""
    rng = np.random.default_rng(cfg.seed)
    fruits = [
        draw_fruit(
            rng, mass=cfg.mass_range, mu=cfg.mu_range, k_a=cfg.k_a_range, offset=cfg.offset_range
        )
        for _ in range(cfg.n_runs)
    ]
    n = cfg.n_runs
    sessions = [
        GraspSession(None, f"grasp{i}", motion, force, fixed_force_n=fixed) for i in range(n)
    ]
    plant = GraspPlant(fruits, plant_params, np.random.default_rng(cfg.seed + 1))
    b0 = sessions[0]._bounds
    t_bump = rng.uniform(b0[1] + 0.1 * motion.transport_s, b0[2] - 0.1 * motion.transport_s, n)
    mag = rng.uniform(*cfg.bump_n, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    lever = rng.uniform(*cfg.bump_lever_m, n) * rng.choice([-1.0, 1.0], n)
    dt = motion.control_period_s
    f_hold = np.zeros(n)
    steps = int(np.ceil(sessions[0].duration_s / dt))
    for k in range(steps):
        readings = plant.readings()
        cmds = [s.step(*r) for s, r in zip(sessions, readings, strict=True)]
        t = k * dt
        f_cmd = np.array([c.force_n for c in cmds])
        a_W = np.array([c.a_WG for c in cmds])
        a_pad = np.stack([a_W @ X_G_W, a_W @ Z_G_W], axis=1)
        lift = np.array([c.p_WG[2] for c in cmds])
        phase = cmds[0].phase
        if phase in ("release", "done"):
            break  # the fruit is back on the table
        s = (t - t_bump) / cfg.bump_s
        pulse = np.where((s >= 0) & (s <= 1), np.sin(np.pi * np.clip(s, 0, 1)), 0.0) * mag
        bump = np.stack([pulse * np.cos(ang), pulse * np.sin(ang), pulse * lever], axis=1)
        if phase in ("place",):
            lift = np.maximum(lift, plant.p.liftoff_m)  # support returns only at release
        plant.advance(dt, f_cmd, a_pad, lift, bump)
        if phase in ("lift", "transport", "place"):
            f_hold = np.maximum(f_hold, np.where(plant.dropped, 0.0, plant.holding_force_needed()))
        if on_period:
            on_period(k)
    return {
        "dropped": plant.dropped.copy(),
        "peak_slip_m": plant.peak_slip.copy(),
        "peak_rot_rad": plant.peak_rot.copy(),
        "peak_force_n": plant.peak_force.copy(),
        "f_hold_n": f_hold,
        "mass": plant.mass.copy(),
    }


def _summary(r: dict[str, np.ndarray], bruise: float) -> dict[str, float | int]:
    held = ~r["dropped"]
    ratio = r["peak_force_n"] / np.maximum(r["f_hold_n"], 1e-9)
    return {
        "runs": int(r["dropped"].size),
        "drops": int(r["dropped"].sum()),
        "peak_slip_mm_max": float(1e3 * r["peak_slip_m"][held].max())
        if held.any()
        else float("nan"),
        "peak_slip_mm_median": float(1e3 * np.median(r["peak_slip_m"][held]))
        if held.any()
        else float("nan"),
        "peak_rot_deg_max": float(np.rad2deg(r["peak_rot_rad"][held].max()))
        if held.any()
        else float("nan"),
        "force_ratio_median": float(np.median(ratio)),
        "force_ratio_max": float(ratio.max()),
        "peak_force_n_max": float(r["peak_force_n"].max()),
        "above_bruise_limit": int((r["peak_force_n"] > bruise).sum()),
    }


def run_grasp_experiment(
    cfg: GraspExperimentConfig,
    motion: GraspMotionParams | None = None,
    force: GraspForceParams | None = None,
    plant: GraspPlantParams | None = None,
    on_period: Callable[[int], None] | None = None,
) -> dict:
    """Controller vs fixed-force baseline over the same fruits; a JSON-ready dict."""
    motion = motion or GraspMotionParams()
    force = force or GraspForceParams()
    plant = plant or GraspPlantParams()
    f_base = baseline_force(force, motion, cfg)
    ctrl = _hold(None, cfg, motion, force, plant, on_period)
    base = _hold(f_base, cfg, motion, force, plant, on_period)
    return {
        "config": asdict(cfg),
        "bruise_limit_n": cfg.bruise_limit_n,
        "baseline_force_n": f_base,
        "controller": _summary(ctrl, cfg.bruise_limit_n),
        "baseline": _summary(base, cfg.bruise_limit_n),
        "per_run": {
            "mass_kg": ctrl["mass"],
            "controller_peak_force_n": ctrl["peak_force_n"],
            "controller_f_hold_n": ctrl["f_hold_n"],
            "controller_peak_slip_mm": 1e3 * ctrl["peak_slip_m"],
            "baseline_peak_force_n": base["peak_force_n"],
            "baseline_peak_slip_mm": 1e3 * base["peak_slip_m"],
            "controller_dropped": ctrl["dropped"],
            "baseline_dropped": base["dropped"],
        },
    }


__all__ = ["GraspExperimentConfig", "baseline_force", "run_grasp_experiment", "min_jerk"]

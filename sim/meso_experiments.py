"""The seed-000 experiments that need no orchestrator: Tables I–III, plan verification,
robustness (Lipschitz constants, μ-interval sweep) and their figures.

Everything runs the real planner and mechanics of ``control_worker.meso`` against worlds drawn
by ``sim.meso_plant``. Internal units µm, s, rad; JSON outputs say their units in the keys.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from control_worker.meso.mechanics import Probe, simulate
from control_worker.meso.params import MesoParams, MesoUncertainty
from control_worker.meso.planner import MesoPlan, MesoTask, plan_assembly
from control_worker.meso.primitives import (
    STANDOFF_UM,
    PushStep,
    dtp_start,
    first_two_point_step,
    run_step,
)
from sim.meso_plant import INTEGRATORS, draw_world, run_trials, scale_bounds

# --- the seed's own columns, transcribed (x µm, y µm, θ°; None = not given) --------------------
SEED_TABLES: dict[str, dict] = {
    "I": {
        "name": "y-translation",
        "simulation": (1443, 11, 0.0),
        "theory": (None, 11, 0.0),
        "experiment_avg": (1843, 19, 0.7),
    },
    "II": {
        "name": "rotation",
        "simulation": (295, 0.05, 90),
        "theory": None,
        "experiment_avg": (382, 27, 89),
    },
    "III": {
        "name": "x-translation",
        "simulation": (949, 0.2, 0.0),
        "theory": None,
        "experiment_avg": (955, 5, None),
    },
}

# inputs of the three table primitives (the seed does not list them; chosen to reproduce its setup)
Y_TILT_OFFSET = -350.0  # top tip below the centre: sticks for μ ≥ 0.265 (nominal 0.30)
Y_FLUSH_OFFSET = (
    100.0  # top tip above the centre for the t² push (sticks at the 10° tilt for μ ≥ 0.26)
)
Y_TILT_DEG = 10.0  # l_ag (1 − cos θ) = 450 µm × (1 − cos 10°) = 6.8 µm
ROT_SPREAD = 900.0  # STP-to-pushing-tip height of the couple rotation
X_PUSH_UM = 950.0  # the seed's "push of approximately 950 µm"
X_GAP_UM = 1.0  # DTP starts 1 µm from the part: 949 µm of the push move the part


def _disp(q0: np.ndarray, q1: np.ndarray) -> tuple[float, float, float]:
    return (float(q1[0] - q0[0]), float(q1[1] - q0[1]), math.degrees(float(q1[2] - q0[2])))


def _table_steps(
    which: str, q_hat: np.ndarray, params: MesoParams, step_um: float
) -> list[PushStep]:
    """The pushes of one table primitive, placed from the sensed pose ``q_hat``."""
    v = 140.0
    if which == "I":
        top = dtp_start(q_hat, Y_TILT_OFFSET, params)
        probe = PushStep(
            "y-translation",
            "tilt",
            (float(top[0]), float(top[1])),
            None,
            v,
            (STANDOFF_UM + 1500) / v,
            Y_TILT_OFFSET,
            (0, 0, 0),
        )
        tr = run_step(q_hat, probe, params, step_um=step_um, tol_um=0.0)
        target = q_hat[2] - math.radians(Y_TILT_DEG)
        i = int(np.nonzero(tr.q[:, 2] <= target)[0][0])
        tilt = PushStep(
            "y-translation",
            "tilt",
            probe.dtp_top,
            None,
            v,
            float(tr.t[i]),
            Y_TILT_OFFSET,
            tuple(tr.q[i]),
        )
        q1 = tr.q[i]
        top1 = dtp_start(q1, Y_FLUSH_OFFSET, params)
        flush = PushStep(
            "y-translation",
            "to-two-contact",
            (float(top1[0]), float(top1[1])),
            None,
            v,
            (STANDOFF_UM + 2000) / v,
            Y_FLUSH_OFFSET,
            (0, 0, 0),
        )
        tr = run_step(q1, flush, params, step_um=step_um, tol_um=0.0)
        j = first_two_point_step(tr)
        j = len(tr.t) - 2 if j is None else j
        flush = replace(
            flush, duration=float(tr.t[j + 1]) + 30.0 / v
        )  # 30 µm past nominal two-point contact
        return [tilt, flush]
    if which == "II":
        y_stp, y_b = q_hat[1] - ROT_SPREAD / 2, q_hat[1] + ROT_SPREAD / 2
        stp = (float(q_hat[0] - params.part.hx - STANDOFF_UM), float(y_stp))
        top_r = (float(q_hat[0] + params.part.hx + STANDOFF_UM), float(y_b + params.tip_spacing))
        return [
            PushStep(
                "rotation",
                "rotate",
                top_r,
                stp,
                v,
                (STANDOFF_UM + 1400) / v,
                top_r[1] - q_hat[1],
                (0, 0, 0),
            )
        ]
    # III: the part lies in the slot orientation; both tips centred on its right end
    d2 = params.tip_spacing / 2
    top = dtp_start(q_hat, d2, params, standoff=X_GAP_UM)
    return [
        PushStep(
            "x-translation",
            "insert",
            (float(top[0]), float(top[1])),
            None,
            v,
            X_PUSH_UM / v,
            d2,
            (0, 0, 0),
        )
    ]


def _run_table(
    which: str,
    q_true: np.ndarray,
    q_hat: np.ndarray,
    params: MesoParams,
    steps_params: MesoParams,
    dtp_errs,
    stp_errs,
    step_um: float,
) -> np.ndarray:
    # the Table I tilt duration is fixed from the sensed pose with nominal parameters (open loop)
    steps = _table_steps(which, q_hat, steps_params, step_um)
    q = q_true.copy()
    for k, st in enumerate(steps):
        # every push is placed from the sensed/predicted pose (open loop), run on the true one
        tr = run_step(
            q,
            st,
            params,
            (),
            (),
            np.array(dtp_errs[k]),
            np.array(stp_errs[k]),
            step_um=step_um,
            tol_um=0.0,
        )
        if not tr.success:
            return np.full(3, np.nan)
        q = tr.q_final
    return q


def tables(n_worlds: int = 100, seed: int = 0, step_um: float = 1.0) -> dict:
    """Tables I–III: nominal simulation, theory, mean ± std over uncertain worlds, seed columns."""
    nominal = MesoParams()
    bounds = MesoUncertainty()
    rng = np.random.default_rng(seed)
    out: dict = {
        "units": "x_um, y_um, theta_deg (net displacement of the part)",
        "n_worlds": n_worlds,
        "tables": {},
    }
    starts = {"I": np.zeros(3), "II": np.zeros(3), "III": np.array([0.0, 0.0, math.pi / 2])}
    for which in ("I", "II", "III"):
        q0 = starts[which]
        zeros = [(0.0, 0.0)] * 2
        qn = _run_table(which, q0, q0, nominal, nominal, zeros, zeros, step_um)
        nom = _disp(q0, qn)
        theory = None
        extra: dict = {}
        if which == "I":
            steps = _table_steps("I", q0, nominal, step_um)
            tilt = abs(steps[0].predicted[2] - q0[2])
            # l_ag is measured along the pushed edge, in the part frame: the flush tip's world
            # height above the tilted part's centre maps to (d2 + w sin θ) / cos θ along the edge
            half_w = nominal.part.hx
            s_b = (Y_FLUSH_OFFSET + half_w * math.sin(tilt)) / math.cos(tilt)
            l_ag = abs(Y_TILT_OFFSET) + s_b
            theory = (None, -l_ag * (1 - math.cos(tilt)), 0.0)
            extra = {
                "l_ag_um": l_ag,
                "tilt_deg": math.degrees(tilt),
                "nominal_minus_theory_y_um": nom[1] - theory[1],
            }
        mc = []
        for _ in range(n_worlds):
            world = draw_world(rng, nominal, bounds, 2)
            q_true = q0 - np.array(world.sense_err)
            mc.append(
                _disp(
                    q_true,
                    _run_table(
                        which,
                        q_true,
                        q0,
                        world.params,
                        nominal,
                        world.dtp_err,
                        world.stp_err,
                        step_um,
                    ),
                )
            )
        arr = np.array(mc)
        ok = np.all(np.isfinite(arr), axis=1)
        out["tables"][which] = {
            "primitive": SEED_TABLES[which]["name"],
            "simulation_nominal": nom,
            "theory": theory,
            "uncertain_mean": arr[ok].mean(axis=0).tolist() if ok.any() else None,
            "uncertain_std": arr[ok].std(axis=0).tolist() if ok.any() else None,
            "uncertain_failed": int((~ok).sum()),
            "seed": {k: v for k, v in SEED_TABLES[which].items() if k != "name"},
            **extra,
            "gap_to_seed_simulation": GAPS[which],
        }
    return out


GAPS = {
    "I": (
        "Signs: our part is lowered (y < 0) and pushed toward −x; the seed reports magnitudes. "
        "The seed's inputs are not given. With ρ = 614 µm and μ = 0.30 the t² stand-up push only "
        "sticks (which the theory l_ag(1 − cos θ) assumes) for small tilts and offsets, so we use "
        "θ = 10° and l_ag = 525 µm (along the edge): 8 µm instead of the seed's 11 µm; x is the "
        "tilt push plus the (slow, small-lever) stand-up push."
    ),
    "II": (
        "The seed's probe placement and push length are not given. Our couple rotation "
        "(STP 450 µm below, pushing tip 450 µm above the centre) stops when the tip slides off "
        "the corner, at ~84°, not 90°: the x-translation's t² push stands the part the rest of "
        "the way. The turn about a point inside the part moves x by ~350 µm (seed 295) and y by "
        "~−40 µm (seed 0.05): with rigid held probes a symmetric placement wedges the part "
        "(no quasi-static motion), so ours is asymmetric."
    ),
    "III": (
        "Two-point sticking translates the part rigidly with the tips: 950 µm of travel minus "
        "the 1 µm start gap gives 949 µm, y = 0, θ = 0 at nominal; the seed's 0.2 µm in y is a "
        "misalignment effect."
    ),
}


# --- verify ---------------------------------------------------------------------------------------


Result = tuple[bool, str, tuple[float, float, float]]  # success, reason, true final pose (µm, rad)


def _trial_chunk(args) -> list[Result]:
    plan, n, seed, step_um, mu_interval, bounds, integrator = args
    outs = run_trials(plan, n, seed, step_um, mu_interval, bounds, integrator)
    return [(o.success, o.reason, o.final) for o in outs]


def run_many(
    plan: MesoPlan,
    trials: int,
    seed: int,
    step_um: float,
    workers: int,
    mu_interval: tuple[float, float] | None = None,
    pool: ProcessPoolExecutor | None = None,
    bounds: MesoUncertainty | None = None,
    integrator: str = "rigid",
) -> list[Result]:
    """Trials in ``workers`` chunks with their own seeds (reproducible whatever runs them), in
    ``pool`` or in freshly spawned processes; worlds drawn in ``bounds`` (default the plan's)."""
    chunks = _chunk_futures(
        plan, trials, seed, step_um, workers, mu_interval, pool, bounds, integrator
    )
    return [r for chunk in chunks for r in chunk]


def _chunk_futures(
    plan: MesoPlan,
    trials: int,
    seed: int,
    step_um: float,
    workers: int,
    mu_interval: tuple[float, float] | None,
    pool: ProcessPoolExecutor | None,
    bounds: MesoUncertainty | None = None,
    integrator: str = "rigid",
):
    workers = max(1, min(workers, trials))
    sizes = [trials // workers + (1 if i < trials % workers else 0) for i in range(workers)]
    jobs = [
        (plan, n, seed * 1000 + i, step_um, mu_interval, bounds, integrator)
        for i, n in enumerate(sizes)
        if n > 0
    ]
    if workers == 1:
        return [_trial_chunk(jobs[0])]
    if pool is not None:
        return _Results([pool.submit(_trial_chunk, j) for j in jobs])
    with ProcessPoolExecutor(len(jobs), mp_context=get_context("spawn")) as own:
        return list(own.map(_trial_chunk, jobs))


class _Results:
    """Iterates submitted chunks' results in submission order (waits for each)."""

    def __init__(self, futures: list) -> None:
        self.futures = futures

    def __iter__(self):
        return (f.result() for f in self.futures)


def _summary(results: list[Result]) -> dict:
    n = len(results)
    ok = sum(1 for r in results if r[0])
    reasons = Counter(_reason_kind(r[1]) for r in results if not r[0])
    return {
        "trials": n,
        "successes": ok,
        "success_rate": ok / n if n else math.nan,
        "failures": dict(reasons),
    }


def _reason_kind(reason: str) -> str:
    if "collision" in reason:
        return "collision with the slot walls"
    if "outside tolerance" in reason:
        return "outside tolerance"
    if "LCP" in reason:
        return "jammed (no quasi-static motion)"
    return reason


def _verify_entry(plan: MesoPlan, results: list[Result] | None) -> dict:
    if results is None:
        return {"plan_reason": plan.reason, "trials": 0, "success_rate": None}
    return {"plan_reason": plan.reason, **_summary(results)}


BOX_SCALES = (1.25, 1.5, 2.0)


def _extra_jobs(
    plan: MesoPlan,
    seed: int,
    step_um: float,
    workers: int,
    pool: ProcessPoolExecutor | None,
    box_scales: tuple[float, ...],
    trials_scaled: int,
    trials_independent: int,
) -> dict:
    """Queue the robust plan's checks beyond its own model: worlds in scaled boxes, and the first
    worlds of the certified box integrated by the planner's stepper, 4× finer, and compliantly."""
    jobs: dict = {}
    for sc in box_scales:
        box = scale_bounds(plan.bounds, sc, plan.params.mu)
        jobs[("scaled", sc)] = _chunk_futures(
            plan, trials_scaled, seed, step_um, workers, None, pool, box
        )
    if trials_independent > 0:
        for integ in INTEGRATORS:
            jobs[("independent", integ)] = _chunk_futures(
                plan, trials_independent, seed, step_um, workers, None, pool, None, integ
            )
    return jobs


def _pose_diff(a: Result, b: Result) -> tuple[float, float]:
    """Largest position (µm) and orientation (rad, modulo π) difference of two final poses."""
    dp = max(abs(a[2][0] - b[2][0]), abs(a[2][1] - b[2][1]))
    return dp, abs(math.remainder(a[2][2] - b[2][2], math.pi))


def _extra_entries(plan: MesoPlan, jobs: dict) -> tuple[dict, dict]:
    """``scaled`` and ``independent`` sections of the verify metrics from the queued jobs."""
    scaled: dict = {}
    got = {k: [r for c in v for r in c] for k, v in jobs.items()}
    for (kind, key), res in got.items():
        if kind == "scaled":
            box = scale_bounds(plan.bounds, key, plan.params.mu)
            scaled[f"{key:g}"] = {
                **_summary(res),
                "mu_interval": [box.mu_lo, box.mu_hi],
                "sense_pos_um": box.sense_pos,
                "actuation_um": box.actuation,
            }
    independent: dict = {}
    base = got.get(("independent", "rigid"))
    if base is not None:
        independent["rigid"] = _summary(base)
        for integ in INTEGRATORS[1:]:
            res = got[("independent", integ)]
            diffs = [_pose_diff(r, b) for r, b in zip(res, base, strict=True)]
            independent[integ] = {
                **_summary(res),
                "same_outcome_as_rigid": sum(
                    1 for r, b in zip(res, base, strict=True) if r[0] == b[0]
                )
                / len(res),
                "max_final_position_diff_um": max(d[0] for d in diffs),
                "max_final_theta_diff_rad": max(d[1] for d in diffs),
            }
    return scaled, independent


def verify(
    trials: int = 1000,
    seed: int = 0,
    step_um: float = 4.0,
    workers: int | None = None,
    task: MesoTask | None = None,
    bounds: MesoUncertainty | None = None,
    box_scales: tuple[float, ...] = BOX_SCALES,
    trials_scaled: int = 200,
    trials_independent: int = 50,
) -> tuple[dict, MesoPlan, MesoPlan]:
    """Plan robustly and nominally, run both in ``trials`` sampled worlds; metrics and plans.

    Beyond the certified box, the robust plan also runs in ``trials_scaled`` worlds of each box
    ``box_scales`` × as wide (``scaled``), and in the first ``trials_independent`` worlds of the
    certified box integrated three ways (``independent``: the planner's stepper, the same at a
    4× finer step, penalty contacts instead of the LCP); 0 worlds skips a section.
    """
    t0 = time.perf_counter()
    task = task or MesoTask()
    bounds = bounds or MesoUncertainty()
    workers = workers or min(2, os.cpu_count() or 1)
    out: dict = {"trials": trials, "seed": seed, "step_um": step_um, "workers": workers}
    extra_args = (box_scales if trials_scaled > 0 else (), trials_scaled, trials_independent)
    extra: dict = {}
    if workers == 1:
        robust = plan_assembly(task, bounds, robust=True, step_um=step_um)
        nominal = plan_assembly(task, bounds, robust=False, step_um=step_um)
        t_plan = time.perf_counter() - t0
        for name, plan in (("robust", robust), ("nominal", nominal)):
            out[name] = _verify_entry(
                plan, run_many(plan, trials, seed, step_um, 1) if plan.success else None
            )
        if robust.success:
            extra = _extra_jobs(robust, seed, step_um, 1, None, *extra_args)
            scaled, independent = _extra_entries(robust, extra)
    else:
        # one pool for everything: the two plans are made side by side, then all trial chunks of
        # both plans are queued at once (each chunk keeps its own seed, so the worlds are the
        # same as with one pool per plan)
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            made = {
                name: pool.submit(
                    plan_assembly, task, bounds, robust=name == "robust", step_um=step_um
                )
                for name in ("robust", "nominal")
            }
            plans: dict[str, MesoPlan] = {}
            pending = {}
            for f in as_completed(made.values()):  # a plan's trials start as soon as it is made
                name = next(k for k, v in made.items() if v is f)
                plans[name] = plan = f.result()
                pending[name] = (
                    _chunk_futures(plan, trials, seed, step_um, workers, None, pool)
                    if plan.success
                    else None
                )
            t_plan = time.perf_counter() - t0
            robust, nominal = plans["robust"], plans["nominal"]
            if robust.success:  # queued after both plans' own trials, collected last
                extra = _extra_jobs(robust, seed, step_um, workers, pool, *extra_args)
            for name, plan in (("robust", robust), ("nominal", nominal)):
                chunks = pending[name]
                out[name] = _verify_entry(
                    plan, None if chunks is None else [r for c in chunks for r in c]
                )
            scaled, independent = _extra_entries(robust, extra) if extra else ({}, {})
    if not robust.success:
        scaled, independent = {}, {}
    out["scaled"] = scaled
    out["independent"] = independent
    out["plan_time_s"] = t_plan
    out["run_time_s"] = time.perf_counter() - t0
    return out, robust, nominal


# --- robustness: Lipschitz constants and the μ sweep ----------------------------------------------

LIP_PARAMS = ("x0_um", "y0_um", "theta0_rad", "d2_um", "E_rel", "mu")


def _push_final(
    kind: str, q0: np.ndarray, d2: float, params: MesoParams, push: float, step_um: float
) -> np.ndarray:
    """Final pose of a push along −x with the tip (STP) or top tip (DTP) at world height d2 above
    the nominal centre, same start, speed and duration for both probes."""
    w = params.part.hx
    x_tip = w + 5.0
    u = (-140.0, 0.0)
    probes = [Probe((x_tip, d2), u, params.mu, "dtp_top")]
    if kind == "DTP":
        a = params.misalign
        probes.append(
            Probe(
                (x_tip + params.tip_spacing * math.sin(a), d2 - params.tip_spacing * math.cos(a)),
                u,
                params.mu,
                "dtp_bottom",
            )
        )
    tr = simulate(q0, tuple(probes), (push + 5.0) / 140.0, params, step_um=step_um, tol_um=0.0)
    return tr.q_final if tr.success else np.full(3, np.nan)


def lipschitz(
    n_base: int = 8, seed: int = 0, push: float = 600.0, d2: float = 400.0, step_um: float = 2.0
) -> dict:
    """Finite-difference Lipschitz estimates of the final configuration (metric: µm, θ scaled by
    ρ) w.r.t. the initial configuration, d2, E and μ, for an STP and a DTP push with the same
    initial tip position, speed and duration. The max over seeded base points in the bounds.
    d2 = 400 µm puts the STP's sticking threshold (0.30) inside the μ interval, so μ matters."""
    nominal, bounds = MesoParams(), MesoUncertainty()
    rho = math.sqrt(nominal.rho2)
    rng = np.random.default_rng(seed)
    steps = {
        "x0_um": 2.0,
        "y0_um": 2.0,
        "theta0_rad": math.radians(0.2),
        "d2_um": 2.0,
        "E_rel": 0.02,
        "mu": 0.02,
    }
    out: dict = {
        "metric": "sqrt(dx^2 + dy^2 + (rho*dtheta)^2) in µm per unit of each parameter",
        "push_um": push,
        "d2_um": d2,
        "n_base": n_base,
    }
    for kind in ("STP", "DTP"):
        L = dict.fromkeys(LIP_PARAMS, 0.0)
        for _ in range(n_base):
            mu = float(rng.uniform(bounds.mu_lo, bounds.mu_hi - steps["mu"]))
            e_rel = float(
                rng.uniform(1 - bounds.damping_rel, 1 + bounds.damping_rel - steps["E_rel"])
            )
            q0 = np.array(
                [
                    rng.uniform(-5, 5),
                    rng.uniform(-5, 5),
                    rng.uniform(-bounds.sense_theta, bounds.sense_theta),
                ]
            )
            dd = float(rng.uniform(-5, 5))
            p = nominal.with_(mu=mu, e_theta=nominal.e_theta * e_rel)
            base = _push_final(kind, q0, d2 + dd, p, push, step_um)
            for name in LIP_PARAMS:
                h = steps[name]
                q1, d1, p1 = q0.copy(), d2 + dd, p
                if name == "x0_um":
                    q1[0] += h
                elif name == "y0_um":
                    q1[1] += h
                elif name == "theta0_rad":
                    q1[2] += h
                elif name == "d2_um":
                    d1 += h
                elif name == "E_rel":
                    p1 = p.with_(e_theta=nominal.e_theta * (e_rel + h))
                else:
                    p1 = p.with_(mu=mu + h)
                f = _push_final(kind, q1, d1, p1, push, step_um)
                dq = f - base
                dist = math.sqrt(dq[0] ** 2 + dq[1] ** 2 + (rho * dq[2]) ** 2)
                if math.isfinite(dist):
                    L[name] = max(L[name], dist / h)
        out[kind] = L
    out["dtp_smaller"] = {k: bool(out["DTP"][k] <= out["STP"][k] + 1e-9) for k in LIP_PARAMS}
    return out


def mu_sweep(
    plan: MesoPlan,
    half_widths: tuple[float, ...],
    trials: int,
    seed: int,
    step_um: float,
    workers: int,
) -> list[dict]:
    """The robust plan (made for the default interval) run in worlds whose μ interval widens."""
    rows = []
    for hw in half_widths:
        lo, hi = max(0.0, 0.30 - hw), 0.30 + hw
        s = _summary(run_many(plan, trials, seed, step_um, workers, (lo, hi)))
        rows.append({"mu_interval": [lo, hi], **s})
    return rows


# --- figures --------------------------------------------------------------------------------------


def _draw_part(ax, q, part, **kw) -> None:
    from matplotlib.patches import Polygon

    from control_worker.meso.mechanics import part_vertices

    ax.add_patch(Polygon(part_vertices(np.asarray(q, float), part), closed=True, **kw))


def plan_figure(plan: MesoPlan, path: Path, world_trajs=None) -> None:
    """Fig. 10–11 style: one panel per push with the slot, the part before/after, the probes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from control_worker.meso.primitives import dtp_bottom

    p = plan.params
    tol = plan.task.tol_position * 1e6
    n = max(1, len(plan.steps))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.4), squeeze=False)
    q = np.array([plan.task.start[0] * 1e6, plan.task.start[1] * 1e6, plan.task.start[2]])
    # one panel even for an empty plan, so axes[0] may be longer than the steps
    for k, (ax, st) in enumerate(zip(axes[0], plan.steps, strict=False)):
        for wall in plan.task.slot.walls(p, tol):
            ax.plot([wall.a[0], wall.b[0]], [wall.a[1], wall.b[1]], "k-", lw=2)
        _draw_part(ax, q, p.part, fill=False, ls="--", ec="gray")
        _draw_part(ax, st.predicted, p.part, fc="tab:blue", alpha=0.35, ec="tab:blue")
        top = np.array(st.dtp_top)
        bot = dtp_bottom(top, p)
        travel = st.speed * st.duration
        for tip, c in ((top, "tab:red"), (bot, "tab:orange")):
            ax.plot([tip[0], tip[0] - travel], [tip[1], tip[1]], ":", color=c)
            ax.plot(tip[0], tip[1], "o", color=c, ms=4)
            ax.plot(tip[0] - travel, tip[1], "s", color=c, ms=4)
        if st.stp is not None:
            ax.plot(st.stp[0], st.stp[1], "k^", ms=7)
        ax.set_title(f"{k + 1}. {st.primitive} ({st.phase})", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-1200, 3200)
        ax.set_ylim(-1500, 1700)
        ax.set_xlabel("x [µm]")
        q = np.array(st.predicted)
    axes[0][0].set_ylabel("y [µm]")
    fig.suptitle(
        f"{'robust' if plan.robust else 'nominal'} plan: dashed = before, blue = predicted after; "
        "DTP tips o→□ (red top, orange bottom), STP ▲",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_figure(rows: list[dict], lip: dict, path: Path) -> None:
    """Plot success against the μ interval width and the Lipschitz constants to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    widths = [r["mu_interval"][1] - r["mu_interval"][0] for r in rows]
    a1.plot(widths, [100 * r["success_rate"] for r in rows], "o-")
    a1.axvline(0.12, color="gray", ls=":", label="planned interval [0.24, 0.36]")
    a1.set_xlabel("width of the world's μ interval (centred on 0.30)")
    a1.set_ylabel("robust plan success [%]")
    a1.legend(fontsize=8)
    names = list(LIP_PARAMS)
    x = np.arange(len(names))
    a2.bar(x - 0.2, [lip["STP"][k] for k in names], 0.4, label="STP")
    a2.bar(x + 0.2, [lip["DTP"][k] for k in names], 0.4, label="DTP")
    a2.set_xticks(x, names, rotation=30, fontsize=8)
    a2.set_yscale("symlog", linthresh=1e-3)
    a2.set_ylabel("Lipschitz estimate")
    a2.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)

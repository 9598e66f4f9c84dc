"""CLI commands of the pushing-control area: ``sim push``, ``sim push-targets``, ``bench mpc``,
``validate mit-push``."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.cli._common import (
    SHARED_ENV,
    CliError,
    Groups,
    check_camera_scale,
    emit_json,
    info,
    out_dir,
    progress,
    shared_dir,
    write_json,
)

if TYPE_CHECKING:
    from control_worker.push.params import PushControlParams

SCENARIOS = ("open-loop", "std-mpc", "dc-mpc", "proposed", "disturbance", "trajectory")


def register(groups: Groups) -> None:
    """Add ``sim push``, ``sim push-targets``, ``bench mpc`` and ``validate mit-push``."""
    p = groups.command(
        "sim",
        "push",
        "closed-loop pushing experiment of seed 001 §5 against the simulated plant "
        "(pose noise 1 mm/0.5°, d=3 delay, plant μ_sp −20 %); writes DIR/metrics.json, "
        "DIR/figure.png (x, y, θ, p_y vs references; u_n, u_t; mode), DIR/path.png and "
        "DIR/log.npz (per-period arrays); with --scenario all, one subfolder per scenario",
        _sim_push,
    )
    p.add_argument("--scenario", required=True, choices=SCENARIOS + ("all",))
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plant's noise (default 0)")
    p.add_argument(
        "--json",
        action="store_true",
        help="print the metrics as one JSON object (with 'all': keyed by scenario)",
    )
    p.add_argument(
        "--plant-delay",
        type=int,
        default=None,
        metavar="D",
        help="actuation delay of the plant in periods (default 3; set the "
        "controller's with --set d=D)",
    )
    _add_plant_options(p)
    _add_set_option(p, "before the scenario's own settings; e.g. --set H=35 --set W_H=6,6000,6,0")
    _add_feedback_option(p)
    _add_no_figures_option(p)

    t = groups.command(
        "sim",
        "push-targets",
        "push jobs in closed loop with the simulated plant: N pushes from rest to random "
        "targets (3–15 cm away, within ±45° of the face normal, plant μ_sp × U(0.7, 1.3), "
        "pose noise 1 mm/0.5°, d=3); reports the final distance to the target; writes "
        "DIR/metrics.json (summary + every run) and DIR/targets.png (the paths)",
        _sim_push_targets,
    )
    t.add_argument("--n", type=int, default=16, help="number of pushes (default 16)")
    t.add_argument(
        "--seed", type=int, default=0, help="seed of targets, friction and noise (default 0)"
    )
    t.add_argument(
        "--out",
        default="out/push_targets",
        metavar="DIR",
        help="output folder (default out/push_targets)",
    )
    t.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _add_plant_options(t, mismatch=False)
    _add_set_option(t, "e.g. --set riccati_terminal=false")
    _add_feedback_option(t)
    _add_no_figures_option(t)

    b = groups.command(
        "bench",
        "mpc",
        "time one control period of the family-of-modes MPC (three condensed QPs, updates "
        "included) over a closed-loop run of the 'proposed' scenario; writes nothing",
        _bench_mpc,
    )
    b.add_argument("--horizon", type=int, default=20, help="prediction horizon H (default 20)")
    b.add_argument("--steps", type=int, default=600, help="control periods to time (default 600)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print one JSON object (default: also)")

    r = groups.command(
        "bench",
        "push",
        "the speed of a lockstep `sim push` with perception in the loop: every period the "
        "brick and the pusher rod are rendered (320 x 240) and tracked, the MPC steps and the "
        "plant moves; prints the real-time factor (simulated s per wall s, and per CPU s of the "
        "process) and the renderer's, tracker's and controller's medians; writes nothing",
        _bench_push,
    )
    r.add_argument("--scenario", choices=SCENARIOS, default="proposed", help="(default proposed)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--json", action="store_true", help="print one JSON object (default: also)")

    v = groups.command(
        "validate",
        "mit-push",
        "replay real MIT Push recordings through the quasi-static model (contact found "
        "geometrically, probe radius included), fit μ_p and c, and report final position/"
        "orientation errors against the object-stays-still baseline; writes nothing "
        "unless --out is given (DIR/mit_push.json)",
        _validate_mit_push,
    )
    v.add_argument(
        "files",
        nargs="*",
        help="MIT Push JSON files or folders holding them (default: the shared folder's "
        f"data/mit_push: ../shared beside the checkout, or ${SHARED_ENV})",
    )
    v.add_argument("--mu-p", type=float, default=0.3, help="μ_p before fitting (default 0.3)")
    v.add_argument("--no-fit", action="store_true", help="only replay with --mu-p and exact c")
    v.add_argument(
        "--cv",
        action="store_true",
        help="also 2-fold cross-validate the fit (alternate files; ~2× the time)",
    )
    v.add_argument("--out", metavar="DIR", help="also write the report to DIR/mit_push.json")
    v.add_argument("--json", action="store_true", help="print the report as one JSON object")


def _add_no_figures_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="write no PNG figure (drawing them costs seconds of CPU a run; the metrics are "
        "the same)",
    )


def _add_plant_options(p: argparse.ArgumentParser, mismatch: bool = True) -> None:
    p.add_argument(
        "--plant",
        choices=("model", "mujoco"),
        default="model",
        help="the world: 'model' integrates the quasi-static equations, 'mujoco' is the "
        "physics plant (sim/mujoco_plant.py: brick on point supports, real contact; default model)",
    )
    p.add_argument(
        "--support",
        choices=("corners", "patch"),
        default="corners",
        help="mujoco: the brick rests on its bottom corners or a centred patch (default corners)",
    )
    p.add_argument(
        "--split-friction",
        default=None,
        metavar="MU_LEFT,MU_RIGHT",
        help="mujoco: table friction of the halves y >= 0 and y < 0 (default: uniform μ_g)",
    )
    if mismatch:
        p.add_argument(
            "--c-scale",
            type=float,
            default=1.0,
            metavar="S",
            help="model plant: its limit-surface c = S × the nominal brick's (default 1)",
        )
        p.add_argument(
            "--mu-p-scale",
            type=float,
            default=0.8,
            metavar="S",
            help="plant μ_sp = S × the nominal brick's 0.19 (default 0.8, the seed's −20 %%); "
            "--set mu_p changes only the controller's",
        )


def _conditions_from_args(args: argparse.Namespace):
    """Conditions() with the plant options; a bad one is a CLI error."""
    from dataclasses import replace

    from sim.push_experiments import Conditions

    split = None
    if args.split_friction is not None:
        try:
            mu_l, mu_r = (float(v) for v in args.split_friction.split(","))
        except ValueError as exc:
            raise CliError("--split-friction takes two numbers: MU_LEFT,MU_RIGHT") from exc
        if min(mu_l, mu_r) < 0:
            raise CliError("--split-friction values must be >= 0")
        split = (mu_l, mu_r)
    if split is not None and args.plant != "mujoco":
        raise CliError("--split-friction needs --plant mujoco")
    changes: dict[str, Any] = {"plant": args.plant, "support": args.support, "mu_g_split": split}
    if getattr(args, "camera_scale", None) is not None:
        if getattr(args, "feedback", "tracker") != "tracker":
            raise CliError("--camera-scale needs --feedback tracker")
        changes["camera_scale"] = check_camera_scale(args.camera_scale)
    if hasattr(args, "c_scale"):
        if not (0.1 <= args.c_scale <= 10 and 0.1 <= args.mu_p_scale <= 10):
            raise CliError("--c-scale and --mu-p-scale must be in [0.1, 10]")
        changes.update(c_scale=args.c_scale, mu_p_mismatch=args.mu_p_scale - 1.0)
    return replace(Conditions(), **changes)


def _add_feedback_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--feedback",
        choices=("tracker", "noisy-truth"),
        default="tracker",
        help="slider measurement: 'tracker' renders every period and runs the perception "
        "worker's tracker (320 × 240 unless --camera-scale, 1 period camera latency measured "
        "from the stamps, 2 of actuation); 'noisy-truth' is the seed's σ = 1 mm / 0.5° "
        "(default tracker)",
    )
    p.add_argument(
        "--camera-scale",
        type=float,
        default=None,
        metavar="S",
        help="tracker: the rendered stream as a scale of the 640 × 480 sensor (default 0.5, "
        "320 × 240: the sim cell's stream profile; 0.3 is 192 × 144)",
    )


def _add_set_option(p: argparse.ArgumentParser, example: str) -> None:
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a controller parameter of control_worker.push.params.PushControlParams "
        f"(repeatable; {example})",
    )


def _params_from_set(args: argparse.Namespace) -> PushControlParams:
    """The controller parameters with the ``--set`` overrides; a bad one is a CLI error."""
    from control_worker.push.params import PushControlParams

    try:
        return PushControlParams.from_strings(args.set)
    except ValueError as exc:
        raise CliError(str(exc)) from exc


# ---------------------------------------------------------------------- sim push
def _sim_push(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from sim.push_experiments import run_scenario, write_figures

    base = _params_from_set(args)
    cond = _conditions_from_args(args)
    if args.plant_delay is not None:
        if not 0 <= args.plant_delay <= 100:
            raise CliError("--plant-delay must be in [0, 100] periods")
        cond = replace(cond, plant_delay=args.plant_delay)
    root = out_dir(args.out)
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    summary: dict[str, Any] = {}
    for name in names:
        folder = root / name if args.scenario == "all" else root
        folder.mkdir(parents=True, exist_ok=True)

        def bar(it, total, _name=name):
            return progress(it, desc=f"sim push {_name}", total=total)

        run = run_scenario(
            name, seed=args.seed, conditions=cond, params=base, progress=bar, feedback=args.feedback
        )
        write_json(folder / "metrics.json", run.metrics)
        if not args.no_figures:
            write_figures(run, folder)
        _save_log(run, folder / "log.npz")
        m = run.metrics
        info(
            f"{name} ({cond.plant} plant): {m['status']} after {m['duration_s']:.1f} s, "
            f"completed {m['completed']} (final error {m['final_position_error_m'] * 1e3:.1f} mm, "
            f"{math.degrees(m['final_heading_error_rad']):+.1f}°); "
            f"final y {m['final_y_m'] * 1e3:+.2f} mm, "
            f"RMS y (last 10 s) {m['rms_y_last10s_m'] * 1e3:.2f} mm, final θ "
            f"{math.degrees(m['final_theta_rad']):+.2f}°, mode switches after 2 s "
            f"{m['mode_switches_after_2s']}, input TV {m['u_total_variation']:.3f} m/s → {folder}"
        )
        summary[name] = m
    if args.json:
        emit_json(summary[names[0]] if len(names) == 1 else summary)
    return 0


def _sim_push_targets(args: argparse.Namespace) -> int:
    from sim.push_experiments import TargetsConfig, run_push_targets, write_targets_figure

    if not 1 <= args.n <= 10000:
        raise CliError("--n must be in [1, 10000]")
    params = _params_from_set(args)
    root = out_dir(args.out)
    result = run_push_targets(
        seed=args.seed,
        config=TargetsConfig(n=args.n),
        params=params,
        conditions=_conditions_from_args(args),
        progress=lambda it, total: progress(it, desc="sim push-targets", total=total),
        feedback=args.feedback,
    )
    m = result["metrics"]
    write_json(root / "metrics.json", m)
    if not args.no_figures:
        write_targets_figure(result, root)
    info(
        f"{m['n']} pushes: final distance to the target"
        f" median {m['final_distance_m_p50'] * 1e3:.1f} mm,"
        f" p90 {m['final_distance_m_p90'] * 1e3:.1f} mm,"
        f" max {m['final_distance_m_max'] * 1e3:.1f} mm;"
        f" {m['within_tolerance']:.0%} within {m['tolerance_m'] * 1e3:.0f} mm;"
        f" {m['statuses']} → {root}"
    )
    if args.json:
        emit_json({k: v for k, v in m.items() if k != "runs"})
    return 0


def _save_log(run, path: Path) -> None:
    import numpy as np

    np.savez_compressed(path, **run.log)


# ---------------------------------------------------------------------- bench mpc
def _bench_push(args: argparse.Namespace) -> int:
    from sim.push_experiments import run_scenario

    run = run_scenario(args.scenario, seed=args.seed, feedback="tracker")
    m, perc = run.metrics, run.metrics["perception"]
    sim_s = float(run.log["t"][-1]) + float(run.log["t"][1] - run.log["t"][0])
    out = {
        "scenario": args.scenario,
        "seed": args.seed,
        "feedback": "tracker",
        "clock": "lockstep",
        "completed": m["completed"],
        "sim_s": sim_s,
        "wall_s": m["wall_s"],
        "cpu_s": m["cpu_s"],
        "real_time_factor": m["real_time_factor"],
        "real_time_factor_cpu": m["real_time_factor_cpu"],
        "periods": len(run.log["t"]),
        "image": perc["image"],
        "render_ms_p50": perc["render_ms_p50"],
        "render_cpu_ms_p50": perc["render_cpu_ms_p50"],
        "tracker_ms_p50": perc["tracker_ms_p50"],
        "tracker_cpu_ms_p50": perc["tracker_cpu_ms_p50"],
        "mpc_solve_ms_p50": m["solve_ms_p50"],
        "load_average_1min": os.getloadavg()[0],
    }
    emit_json(out)
    return 0


def _bench_mpc(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    import numpy as np

    from control_worker.push.control import PushController
    from control_worker.push.params import PushControlParams
    from sim.push_experiments import Conditions, make_plant

    if args.horizon < 2 or args.horizon > 200:
        raise CliError("--horizon must be in [2, 200]")
    if args.steps < 10:
        raise CliError("--steps must be >= 10")
    try:
        p = replace(PushControlParams(), H=args.horizon)
    except ValueError as exc:
        raise CliError(str(exc)) from exc

    class Loop:
        """One closed loop (plant + controller) stepped from outside, with its timings."""

        def __init__(self, p: PushControlParams, cond: Conditions):
            self.plant = make_plant(p, cond, cond.x0, args.seed)
            self.ctl = ctl = PushController(p)
            # time the three QPs (updates included) inside the controller's real closed loop
            self.mpc_ms: list[float] = []
            self.mpc_cpu_ms: list[float] = []
            inner = ctl.mpc.solve

            def timed(*a, **k):
                t0, c0 = time.perf_counter(), time.process_time()
                out = inner(*a, **k)
                self.mpc_ms.append((time.perf_counter() - t0) * 1e3)
                self.mpc_cpu_ms.append((time.process_time() - c0) * 1e3)  # excludes preemption
                return out

            ctl.mpc.solve = timed  # type: ignore[method-assign]
            self.x = self.plant.measure()
            length = args.steps * p.Ts * p.u_nom[0] * 1.5 + 0.05  # long enough never to finish
            ctl.reset(self.x, [(length, 0.0)], 0.0)
            self.step_ms: list[float] = []
            self.step_cpu_ms: list[float] = []
            self.statuses: dict[str, int] = {}
            self.done = False

        def step(self, k: int) -> None:
            if self.done:
                return
            t0, c0 = time.perf_counter(), time.process_time()
            s = self.ctl.step(self.x, k * self.ctl.params.Ts)
            self.step_ms.append((time.perf_counter() - t0) * 1e3)
            self.step_cpu_ms.append((time.process_time() - c0) * 1e3)
            for st in s.statuses:
                self.statuses[st] = self.statuses.get(st, 0) + 1
            self.done = s.done
            if not s.done:
                self.plant.apply(s.v_WP)
                self.plant.step()
                self.x = self.plant.measure()

        def result(self) -> dict[str, Any]:
            return {
                "mpc_ms": np.asarray(self.mpc_ms),
                "mpc_cpu_ms": np.asarray(self.mpc_cpu_ms),
                "step_ms": np.asarray(self.step_ms),
                "step_cpu_ms": np.asarray(self.step_cpu_ms),
                "statuses": self.statuses,
                "ident": self.ctl.ident_estimate,
            }

    # the default loop (identification on), and a pair without and with it against one plant whose
    # c is 30 % off (there is something to learn; the pair differs by identification only,
    # not by the plant its MPCs answer), all stepped alternately: a drift of the machine's
    # speed (measured: medians of 1.1–1.9 ms for the same loop run after run) falls on all
    loops = (
        Loop(p, Conditions()),
        Loop(replace(p, identify=False), Conditions(c_scale=1.3)),
        Loop(replace(p, identify=True), Conditions(c_scale=1.3)),
    )
    for k in progress(range(args.steps), desc=f"bench mpc H={p.H}", total=args.steps):
        for loop in loops:
            loop.step(k)
    base, without, ident = (loop.result() for loop in loops)
    mpc_ms, mpc_cpu_ms, step_ms = base["mpc_ms"], base["mpc_cpu_ms"], base["step_ms"]
    statuses = base["statuses"]
    a, b = np.asarray(mpc_ms), np.asarray(step_ms)
    emit_json(
        {
            "horizon": p.H,
            "families": 3,
            "step_ms_p50": float(np.percentile(a, 50)),
            "step_ms_p99": float(np.percentile(a, 99)),
            "step_ms_max": float(a.max()),
            "steps": int(a.size),
            "period_ms": p.Ts * 1e3,
            "step_cpu_ms_p50": float(np.percentile(mpc_cpu_ms, 50)),
            "step_cpu_ms_p99": float(np.percentile(mpc_cpu_ms, 99)),
            "controller_step_ms_p50": float(np.percentile(b, 50)),
            "controller_step_ms_p99": float(np.percentile(b, 99)),
            "qp_statuses": statuses,
            "ident": {
                "controller_step_cpu_ms_p50": float(np.percentile(ident["step_cpu_ms"], 50)),
                "controller_step_cpu_ms_p99": float(np.percentile(ident["step_cpu_ms"], 99)),
                "controller_step_cpu_ms_mean": float(np.mean(ident["step_cpu_ms"])),
                "without_controller_step_cpu_ms_p50": float(
                    np.percentile(without["step_cpu_ms"], 50)
                ),
                "without_controller_step_cpu_ms_mean": float(np.mean(without["step_cpu_ms"])),
                "ratio_p50": float(
                    np.percentile(ident["step_cpu_ms"], 50)
                    / np.percentile(without["step_cpu_ms"], 50)
                ),
                "ratio_mean": float(
                    np.mean(ident["step_cpu_ms"]) / np.mean(without["step_cpu_ms"])
                ),
                "estimate": None if ident["ident"] is None else ident["ident"].as_dict(),
                "note": "the closed loop against a plant with c × 1.3, with identification on "
                "and off, stepped alternately; CPU time of the whole controller step",
            },
            "note": "step_ms = wall time of the three QPs with their updates; step_cpu_ms = the "
            "process's CPU time for the same (robust to a busy machine); controller_step_ms adds "
            "the pose filter, the delay predictor and the trajectory bookkeeping",
        }
    )
    return 0


# ---------------------------------------------------------------------- validate mit-push
def _validate_mit_push(args: argparse.Namespace) -> int:
    from control_worker.push import mit_push

    paths: list[Path] = []
    files = args.files
    if not files:
        default = shared_dir() / "data" / "mit_push"
        if not default.is_dir():
            raise CliError(
                f"{default}: no MIT Push folder there; pass the folder, or set {SHARED_ENV} to "
                "the shared folder that holds data/mit_push"
            )
        files = [str(default)]
    for f in files:
        p = Path(f)
        if p.is_dir():
            found = sorted(p.glob("*.json"))
            if not found:
                raise CliError(f"{p}: no .json files in this folder")
            paths.extend(found)
        elif p.is_file():
            paths.append(p)
        else:
            raise CliError(f"{p}: no such file")
    if not 0 < args.mu_p < 2:
        raise CliError("--mu-p must be in (0, 2)")
    recs = []
    for p in paths:
        try:
            recs.append(mit_push.load_recording(p))
        except ValueError as exc:
            raise CliError(str(exc)) from exc
    report: dict[str, Any] = {
        "object": "rect1 0.09 × 0.09 m",
        "probe_radius_m": mit_push.PROBE_RADIUS,
    }
    c_exact = mit_push.rectangle_mean_distance(*mit_push.RECT1)
    base = [mit_push.replay(r, args.mu_p) for r in progress(recs, desc="replay", total=len(recs))]
    report["initial"] = {"mu_p": args.mu_p, "c_m": c_exact, "aggregate": mit_push.aggregate(base)}
    final = base
    if not args.no_fit:
        fr = _fit_with_bar(mit_push, recs, args.mu_p, "fit μ_p, c")
        final = [mit_push.replay(r, fr.mu_p, fr.c) for r in recs]
        report["fitted"] = {
            "mu_p": fr.mu_p,
            "c_m": fr.c,
            "loss_m2": fr.loss,
            "evaluations": fr.evaluations,
            "aggregate": mit_push.aggregate(final),
            "note": "fitted and evaluated on the same files (no held-out split)",
        }
        if args.cv:
            if len(recs) < 4:
                raise CliError("--cv needs at least 4 files")
            held: list = [None] * len(recs)
            folds = []
            for k in (0, 1):
                train = [r for i, r in enumerate(recs) if i % 2 != k]
                fk = _fit_with_bar(mit_push, train, args.mu_p, f"cross-validation fold {k + 1}/2")
                folds.append({"mu_p": fk.mu_p, "c_m": fk.c, "trained_on": len(train)})
                for i, r in enumerate(recs):
                    if i % 2 == k:
                        held[i] = mit_push.replay(r, fk.mu_p, fk.c)
            report["cross_validated"] = {"folds": folds, "aggregate": mit_push.aggregate(held)}
    report["per_file"] = [r.as_dict() for r in final]
    agg = (report.get("fitted") or report["initial"])["aggregate"]
    info(
        f"{len(recs)} files: median final position error"
        f" {agg['final_position_error_m']['median'] * 1e3:.1f} mm"
        f" (baseline {agg['baseline_position_error_m']['median'] * 1e3:.1f} mm),"
        " median orientation error "
        f"{math.degrees(agg['final_orientation_error_rad']['median']):.1f}° (baseline "
        f"{math.degrees(agg['baseline_orientation_error_rad']['median']):.1f}°)"
    )
    if args.out:
        write_json(out_dir(args.out) / "mit_push.json", report)
    if args.json:
        emit_json(report)
    return 0


def _fit_with_bar(mit_push, recs, mu_p0: float, desc: str):
    """Nelder–Mead fit with a progress bar on stderr (at most 120 loss evaluations)."""
    import sys

    from tqdm import tqdm

    with tqdm(total=120, desc=desc, file=sys.stderr, leave=False, dynamic_ncols=True) as bar:
        return mit_push.fit(recs, mu_p0=mu_p0, on_eval=lambda: bar.update(1))

"""`pushpick meso ...`: seed 000 — robust peg-in-slot planning for meso-scale parts.

Inputs and outputs in µm / degrees on the command line (the seed's units); the JSON written is
SI unless a key says otherwise.
"""

from __future__ import annotations

import argparse
import math
import time

from server.cli._common import (
    CliError,
    Groups,
    add_out_and_json,
    emit_json,
    info,
    out_dir,
    write_json,
)


def _add_bounds(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--mu-lo",
        type=float,
        default=0.24,
        help="lower end of the probe–part friction interval (default 0.24)",
    )
    p.add_argument(
        "--mu-hi",
        type=float,
        default=0.36,
        help="upper end of the friction interval (default 0.36)",
    )
    p.add_argument(
        "--sense-um",
        type=float,
        default=5.0,
        help="± sensing error of the position, µm (default 5)",
    )
    p.add_argument(
        "--sense-deg",
        type=float,
        default=0.3,
        help="± sensing error of the orientation, deg (default 0.3)",
    )
    p.add_argument(
        "--actuation-um", type=float, default=5.0, help="± probe placement error, µm (default 5)"
    )
    p.add_argument(
        "--damping-rel", type=float, default=0.10, help="± relative error of E (default 0.10)"
    )
    p.add_argument(
        "--misalign-deg", type=float, default=0.5, help="± DTP tip-line angle α, deg (default 0.5)"
    )


def _add_task(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--x-um", type=float, default=2060.4, help="sensed start x, µm (default: the seed's 2060.4)"
    )
    p.add_argument("--y-um", type=float, default=92.0, help="sensed start y, µm (default 92)")
    p.add_argument(
        "--theta-deg",
        type=float,
        default=5.0,
        help="sensed start tilt from upright, deg (default 5)",
    )
    p.add_argument(
        "--tol-um", type=float, default=76.0, help="position tolerance in the slot, µm (default 76)"
    )
    p.add_argument(
        "--tol-deg", type=float, default=5.0, help="orientation tolerance, deg (default 5)"
    )
    p.add_argument(
        "--slot-clearance-um",
        type=float,
        default=120.0,
        help="slot clearance per side, µm (default 120)",
    )


def _bounds(args: argparse.Namespace):
    from control_worker.meso.params import MesoUncertainty

    b = MesoUncertainty(
        args.sense_um,
        math.radians(args.sense_deg),
        args.actuation_um,
        args.mu_lo,
        args.mu_hi,
        args.damping_rel,
        math.radians(args.misalign_deg),
    )
    bad = b.check()
    if bad:
        raise CliError(bad)
    return b


def _task(args: argparse.Namespace):
    from control_worker.meso.planner import MesoTask, SlotGeometry

    t = MesoTask(
        start=(args.x_um * 1e-6, args.y_um * 1e-6, math.radians(args.theta_deg)),
        tol_position=args.tol_um * 1e-6,
        tol_theta=math.radians(args.tol_deg),
        slot=SlotGeometry(clearance=args.slot_clearance_um),
    )
    bad = t.check()
    if bad:
        raise CliError(bad)
    return t


def _positive(v: int, name: str) -> int:
    if v <= 0:
        raise CliError(f"{name} must be > 0, got {v}")
    return v


def cmd_plan(args: argparse.Namespace) -> int:
    """``pushpick meso plan``: plan the peg-in-slot pushes and write plan.json and plan.png."""
    from control_worker.meso.planner import plan_assembly
    from sim.meso_experiments import plan_figure

    task, bounds = _task(args), _bounds(args)
    d = out_dir(args.out)
    t0 = time.perf_counter()
    plan = plan_assembly(task, bounds, robust=not args.nominal)
    dt = time.perf_counter() - t0
    res = plan.as_dict() | {"plan_time_s": dt}
    write_json(d / "plan.json", res)
    if plan.steps:
        plan_figure(plan, d / "plan.png")
    info(
        f"{'robust' if plan.robust else 'nominal'} plan: {plan.reason}"
        f" ({len(plan.steps)} pushes, {dt:.1f} s) -> {d}"
    )
    if args.json:
        emit_json(res)
    return 0 if plan.success else 1


def cmd_verify(args: argparse.Namespace) -> int:
    """``pushpick meso verify``: Monte-Carlo success of the robust and the nominal plan."""
    from sim.meso_experiments import plan_figure, verify

    task, bounds = _task(args), _bounds(args)
    trials = _positive(args.trials, "--trials")
    if args.trials_scaled < 0 or args.trials_independent < 0:
        raise CliError("--trials-scaled and --trials-independent must be >= 0 (0 skips)")
    d = out_dir(args.out)
    res, robust, nominal = verify(
        trials,
        args.seed,
        args.step_um,
        args.workers,
        task,
        bounds,
        tuple(args.box_scales),
        args.trials_scaled,
        args.trials_independent,
    )
    write_json(d / "metrics.json", res)
    for name, plan in (("robust", robust), ("nominal", nominal)):
        if plan.steps:
            plan_figure(plan, d / f"plan_{name}.png")
    r, n = res["robust"].get("success_rate"), res["nominal"].get("success_rate")
    info(f"robust plan success {r}, nominal plan success {n}, {res['run_time_s']:.1f} s -> {d}")
    for sc, e in res["scaled"].items():
        info(f"robust plan in a {sc}x box: success {e['success_rate']} over {e['trials']} worlds")
    for integ, e in res["independent"].items():
        info(f"robust plan integrated {integ}: success {e['success_rate']} over {e['trials']}")
    if args.json:
        emit_json(res)
    return 0


def cmd_tables(args: argparse.Namespace) -> int:
    """``pushpick meso tables``: the seed's Tables I–III, nominal and over uncertain worlds."""
    from sim.meso_experiments import tables

    worlds = _positive(args.worlds, "--worlds")
    d = out_dir(args.out)
    t0 = time.perf_counter()
    res = tables(worlds, args.seed, args.step_um)
    res["run_time_s"] = time.perf_counter() - t0
    write_json(d / "metrics.json", res)
    info(f"Tables I–III over {worlds} worlds -> {d / 'metrics.json'}")
    if args.json:
        emit_json(res)
    return 0


def _box_scales(text: str) -> list[float]:
    """``--box-scales``: comma-separated factors >= 1 and <= 10 (argparse reports a bad one)."""
    try:
        scales = [float(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not scales or any(not (1.0 <= w <= 10.0) for w in scales):
        raise argparse.ArgumentTypeError(f"each must lie in [1, 10], got {text!r}")
    return scales


def _half_widths(text: str) -> list[float]:
    """``--half-widths``: comma-separated numbers in (0, 0.3] (argparse reports a bad one)."""
    try:
        widths = [float(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not widths or any(not (0 < w <= 0.3) for w in widths):
        raise argparse.ArgumentTypeError(f"each must lie in (0, 0.3], got {text!r}")
    return widths


def cmd_robustness(args: argparse.Namespace) -> int:
    """``pushpick meso robustness``: Lipschitz constants and the μ sweep."""
    from control_worker.meso.params import MesoUncertainty
    from control_worker.meso.planner import MesoTask, plan_assembly
    from sim.meso_experiments import lipschitz, mu_sweep, sweep_figure

    trials = _positive(args.trials, "--trials")
    widths = args.half_widths
    d = out_dir(args.out)
    t0 = time.perf_counter()
    lip = lipschitz(seed=args.seed)
    plan = plan_assembly(MesoTask(), MesoUncertainty())
    rows = (
        mu_sweep(plan, tuple(widths), trials, args.seed, args.step_um, args.workers)
        if plan.success
        else []
    )
    res = {
        "lipschitz": lip,
        "robust_plan": plan.reason,
        "mu_sweep": rows,
        "run_time_s": time.perf_counter() - t0,
    }
    write_json(d / "metrics.json", res)
    if rows:
        sweep_figure(rows, lip, d / "robustness.png")
    info(f"Lipschitz constants and μ sweep ({len(rows)} widths × {trials} worlds) -> {d}")
    if args.json:
        emit_json(res)
    return 0


def register(groups: Groups) -> None:
    """Add this area's commands to `groups`."""
    p = groups.command(
        "meso",
        "plan",
        "plan the robust peg-in-slot pushes from a sensed start; writes OUT/plan.json "
        "(steps with inputs, predicted configurations, geometry in metres) and OUT/plan.png "
        "(Fig. 10–11 style)",
        cmd_plan,
    )
    _add_task(p)
    _add_bounds(p)
    p.add_argument(
        "--nominal",
        action="store_true",
        help="build the nominal plan (inputs checked at nominal values only)",
    )
    add_out_and_json(p, "out/meso_plan", "the plan")

    p = groups.command(
        "meso",
        "verify",
        "run the robust and the nominal plan open-loop in uncertain worlds; prints the "
        "success rates and the run time, writes OUT/metrics.json and OUT/plan_{robust,nominal}.png",
        cmd_verify,
    )
    _add_task(p)
    _add_bounds(p)
    p.add_argument(
        "--trials", type=int, default=1000, help="uncertain worlds per plan (default 1000)"
    )
    p.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    p.add_argument(
        "--step-um", type=float, default=4.0, help="probe travel per time step, µm (default 4)"
    )
    p.add_argument("--workers", type=int, default=2, help="processes for the trials (default 2)")
    p.add_argument(
        "--box-scales",
        type=_box_scales,
        default=_box_scales("1.25,1.5,2"),
        help="also run the robust plan in worlds of boxes this many times as wide as the "
        "certified one, comma-separated, each in [1, 10] (default 1.25,1.5,2)",
    )
    p.add_argument(
        "--trials-scaled",
        type=int,
        default=200,
        help="worlds per scaled box (default 200, 0 skips)",
    )
    p.add_argument(
        "--trials-independent",
        type=int,
        default=50,
        help="worlds of the certified box integrated three ways: the planner's stepper, 4x "
        "finer, penalty contacts (default 50, 0 skips)",
    )
    add_out_and_json(p, "out/meso_verify", "the metrics")

    p = groups.command(
        "meso",
        "tables",
        "reproduce the seed's Tables I–III in simulation (nominal, theory, mean ± std over "
        "uncertain worlds, the seed's columns); writes OUT/metrics.json",
        cmd_tables,
    )
    p.add_argument(
        "--worlds", type=int, default=100, help="uncertain worlds per table (default 100)"
    )
    p.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    p.add_argument(
        "--step-um", type=float, default=1.0, help="probe travel per time step, µm (default 1)"
    )
    add_out_and_json(p, "out/meso_tables", "the tables")

    p = groups.command(
        "meso",
        "robustness",
        "Lipschitz constants of STP and DTP pushes, and the robust plan's success as "
        "the world's μ interval widens; writes OUT/metrics.json and OUT/robustness.png",
        cmd_robustness,
    )
    p.add_argument(
        "--half-widths",
        type=_half_widths,
        default=_half_widths("0.06,0.09,0.12,0.15,0.18,0.21"),
        help="μ half-widths around 0.30 to sweep, comma-separated, each in (0, 0.3]",
    )
    p.add_argument("--trials", type=int, default=200, help="worlds per sweep point (default 200)")
    p.add_argument("--seed", type=int, default=0, help="RNG seed (default 0)")
    p.add_argument(
        "--step-um", type=float, default=4.0, help="probe travel per time step, µm (default 4)"
    )
    p.add_argument("--workers", type=int, default=2, help="processes for the trials (default 2)")
    add_out_and_json(p, "out/meso_robustness", "the metrics")

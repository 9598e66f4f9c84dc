"""CLI of the pick area: `pushpick sim grasp` and `pushpick sim pick-scenes`.

Seed 001, §4.1 and §6.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from server.cli._common import (
    CliError,
    Groups,
    check_camera_scale,
    emit_json,
    info,
    out_dir,
    write_json,
)


def register(groups: Groups) -> None:
    """Add the pick experiments (``sim grasp``, ``sim pick-scenes``) to the parser."""
    p = groups.command(
        "sim",
        "grasp",
        "tactile grasp force control (f_ns + f_nd) vs a fixed-force baseline over random fruits "
        "(unknown mass 0.1-0.3 kg, off-centre grasp, lift/transport/place with a bump); writes "
        "metrics.json and grasp_forces.png to --out",
        _grasp,
    )
    p.add_argument("--n", type=int, default=50, help="fruits (runs) per arm (default 50)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--mu-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="fruit friction range (default 0.6 0.75)",
    )
    p.add_argument(
        "--mu-hat",
        type=float,
        default=None,
        metavar="MU",
        help="the friction lower bound the controller (and the fixed-force baseline) assume "
        "(default 0.6, calibrated for the default range)",
    )
    p.add_argument("--out", default="out/grasp", help="output folder (default out/grasp)")
    p.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object on stdout"
    )

    q = groups.command(
        "sim",
        "pick-scenes",
        "the seed's cluttered-scene experiment: random scenes (one apple, three juice bricks) "
        "through the whole pipeline in simulation (render, perceive, plan, push with the MPC, "
        "grasp), with pushing and grasp-only; writes metrics.json, scenes.json and "
        "sample_scenes.png to --out",
        _pick_scenes,
    )
    q.add_argument("--n", type=int, default=200, help="scenes (default 200)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--max-pushes", type=int, default=3)
    q.add_argument(
        "--band-runs",
        type=int,
        default=6,
        help="Monte-Carlo runs of each push plan's outcome band (0 = none)",
    )
    q.add_argument(
        "--perception",
        choices=("camera", "truth"),
        default="camera",
        help="camera: render RGB-D and run the weight-free detectors (default); "
        "truth: noisy ground truth",
    )
    q.add_argument(
        "--feedback",
        choices=("tracker", "noisy-truth"),
        default="tracker",
        help="what a push measures the brick by: tracker = the camera stream (320x240, the "
        "pusher rod in view) tracked by the perception worker's code, its delay measured from "
        "the capture stamps (default); noisy-truth = the true pose with the tracker's noise, "
        "at once (for comparison)",
    )
    q.add_argument(
        "--sigma",
        type=float,
        nargs=2,
        default=None,
        metavar=("SX", "SY"),
        help="std (m) of the bricks' Gaussian around the apple "
        "(the seed gives none; default: sim.scene's)",
    )
    q.add_argument(
        "--plant",
        choices=("model", "mujoco"),
        default="model",
        help="the pushed brick's physics: 'model' integrates the quasi-static equations, "
        "'mujoco' the physics plant (sim/mujoco_plant.py: on its corners; default model)",
    )
    q.add_argument(
        "--camera-scale",
        type=float,
        default=1.0,
        help="image size factor of the 640x480 camera (default 1)",
    )
    q.add_argument(
        "--out", default="out/pick_scenes", help="output folder (default out/pick_scenes)"
    )
    q.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object on stdout"
    )


def _grasp(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise CliError("--n must be >= 1")
    from dataclasses import replace

    from control_worker.grasp.force import GraspForceParams
    from sim.pick_experiments import GraspExperimentConfig, run_grasp_experiment

    cfg = GraspExperimentConfig(n_runs=args.n, seed=args.seed)
    if args.mu_range is not None:
        lo, hi = args.mu_range
        if not 0 < lo <= hi:
            raise CliError("--mu-range needs 0 < LO <= HI")
        cfg = replace(cfg, mu_range=(lo, hi))
    force = GraspForceParams()
    if args.mu_hat is not None:
        if not 0 < args.mu_hat <= 2:
            raise CliError("--mu-hat must be in (0, 2]")
        force = replace(force, contact=replace(force.contact, mu=args.mu_hat))
    out = out_dir(args.out)
    info(f"grasp: {args.n} fruits, controller and fixed-force baseline …")
    res = run_grasp_experiment(cfg, force=force)
    res["mu_hat"] = force.contact.mu
    write_json(out / "metrics.json", res)
    _grasp_figure(res, out / "grasp_forces.png")
    summary = {
        k: res[k]
        for k in ("bruise_limit_n", "baseline_force_n", "mu_hat", "controller", "baseline")
    }
    summary["out"] = str(out)
    if args.json:
        emit_json(summary)
    else:
        info(
            f"controller: {res['controller']}\n"
            f"baseline:   {res['baseline']}\n"
            f"wrote {out}/metrics.json"
        )
    return 0


def _grasp_figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    pr = res["per_run"]
    hold = np.asarray(pr["controller_f_hold_n"])
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].scatter(hold, pr["controller_peak_force_n"], s=12, label="f_ns + f_nd")
    ax[0].scatter(hold, pr["baseline_peak_force_n"], s=12, marker="x", label="fixed force")
    lim = max(float(np.max(hold)) * 1.1, 1.0)
    xs = np.linspace(0, lim, 2)
    ax[0].plot(xs, xs, "k-", lw=0.8, label="minimal holding force")
    ax[0].plot(xs, 1.5 * xs, "k--", lw=0.8, label="1.5 × minimal")
    ax[0].axhline(res["bruise_limit_n"], color="r", lw=0.8, label="bruise limit")
    ax[0].set_xlabel("force that would just have held the fruit (N)")
    ax[0].set_ylabel("peak grip force (N)")
    ax[0].legend(fontsize=7)
    ax[1].scatter(pr["mass_kg"], pr["controller_peak_slip_mm"], s=12, label="f_ns + f_nd")
    ax[1].scatter(pr["mass_kg"], pr["baseline_peak_slip_mm"], s=12, marker="x", label="fixed force")
    ax[1].set_xlabel("fruit mass (kg)")
    ax[1].set_ylabel("peak slip (mm)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pick_scenes(args: argparse.Namespace) -> int:
    if args.n < 1:
        raise CliError("--n must be >= 1")
    if not 0 <= args.max_pushes <= 10:
        raise CliError("--max-pushes must be in 0..10")
    if args.band_runs < 0:
        raise CliError("--band-runs must be >= 0")
    if args.sigma is not None and min(args.sigma) <= 0:
        raise CliError("--sigma needs two positive numbers")
    check_camera_scale(args.camera_scale)
    from server.cli.inprocess import run_pick_scenes

    out = out_dir(args.out)
    res = run_pick_scenes(
        n=args.n,
        seed=args.seed,
        max_pushes=args.max_pushes,
        band_runs=args.band_runs,
        perception=args.perception,
        out=out,
        camera_scale=args.camera_scale,
        sigma_xy=None if args.sigma is None else (args.sigma[0], args.sigma[1]),
        plant=args.plant,
        feedback=args.feedback,
    )
    if args.json:
        emit_json(res)
    else:
        info(f"{res}\nwrote {out}/metrics.json")
    return 0

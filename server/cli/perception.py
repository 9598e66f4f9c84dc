"""Perception commands (seed 001 §2): Tables 2–3, pose accuracy, and the perception bench."""

from __future__ import annotations

import argparse

from server.cli._common import Groups, emit_json, info, out_dir, progress, write_json


def _positive(kind: type, lo: float):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be ≥ {lo}, got {text}")
        return v

    return parse


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not 0.0 <= v < 0.5:
        raise argparse.ArgumentTypeError(f"must be in [0, 0.5), got {text}")
    return v


def _scales(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not vals or any(not 0.3 <= v <= 3.0 for v in vals):
        raise argparse.ArgumentTypeError("apple scales must lie in [0.3, 3.0]")
    return vals


def _summary_table(m: dict) -> str:
    lines = ["success rate (%)  without refinement | with refinement"]
    for i, (a, b) in enumerate(
        zip(m["success_rate_without_refinement"], m["success_rate_with_refinement"], strict=True)
    ):
        lines.append(
            f"apple {i + 1} x{m['apple_scales'][i]:.2f}: "
            + " ".join(f"{v * 100:4.0f}" for v in a)
            + "  | "
            + " ".join(f"{v * 100:4.0f}" for v in b)
        )
    lines.append(
        f"overall: {m['overall_without'] * 100:.0f}% without, {m['overall_with'] * 100:.0f}% with"
    )
    return "\n".join(lines)


def _table(args: argparse.Namespace) -> int:
    out = out_dir(args.out)
    from sim.perception_experiments import plot_table, run_table

    n = len(args.scales) * 5 * args.attempts
    m = run_table(
        seed=args.seed,
        scales=args.scales,
        attempts=args.attempts,
        progress=lambda it: progress(it, "grasp attempts", n),
    )
    write_json(out / "metrics.json", m)
    plot_table(m, out / "perception_table.png")
    summary = {k: v for k, v in m.items() if k != "trials"}
    summary["files"] = [str(out / "metrics.json"), str(out / "perception_table.png")]
    if args.json:
        emit_json(summary)
    else:
        print(_summary_table(m))
    info(f"wrote {out / 'metrics.json'} and {out / 'perception_table.png'}")
    return 0


def _accuracy(args: argparse.Namespace) -> int:
    out = out_dir(args.out)
    from sim.perception_experiments import plot_accuracy, run_accuracy

    m = run_accuracy(
        n_scenes=args.scenes,
        seed=args.seed,
        pixel_sigma=args.pixel_sigma,
        weight_free=not args.no_weight_free,
        shape_jitter=args.shape_jitter,
        progress=lambda it: progress(it, "scenes", args.scenes),
    )
    plot_accuracy(m, out / "perception_accuracy.png")
    m.pop("_raw_mm")
    m["files"] = [str(out / "metrics.json"), str(out / "perception_accuracy.png")]
    write_json(out / "metrics.json", m)
    if args.json:
        emit_json(m)
    else:
        p = m["position_error_mm"]
        for k, v in p.items():
            print(
                f"{k:15s} position error median {v['median']:.2f} mm,"
                f" p95 {v['p95']:.2f} mm (n={v['n']})"
            )
        for k, v in m["dimension_error_pct"].items():
            print(f"{k:15s} dimension error median {v['median']:.2f} %, p95 {v['p95']:.2f} %")
        print(f"AUC of ADD(-S) < 10 cm: {m['auc_add_10cm']}")
        t = m["tracking"]
        print(
            f"tracking (depth): {t['depth_position_mm']['median']:.2f} mm,"
            f" {t['depth_yaw_deg']['median']:.2f} deg median"
        )
        print(
            f"tracking (marker): {t['marker_position_mm']['median']:.2f} mm,"
            f" {t['marker_yaw_deg']['median']:.2f} deg median"
        )
        print(f"targets: {m['targets']}")
    info(f"wrote {out / 'metrics.json'} and {out / 'perception_accuracy.png'}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sim.perception_experiments import run_bench

    m = run_bench(repeat=args.repeat, seed=args.seed)
    if args.json:
        emit_json(m)
    else:
        for k, v in m.items():
            print(f"{k}: {v}")
    return 0


def register(groups: Groups) -> None:
    """Add this area's commands to `groups`."""
    p = groups.command(
        "sim",
        "perception-table",
        "Tables 2-3 of seed 001 in simulation: 5 apples of different sizes x 5 table locations x 3 "
        "grasp attempts, grasp success rate from the simulated DOPE pose without and with depth "
        "refinement. Writes OUT/metrics.json and OUT/perception_table.png.",
        _table,
    )
    p.add_argument(
        "--out", default="out/perception-table", help="output folder (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument(
        "--attempts",
        type=_positive(int, 1),
        default=3,
        help="grasp attempts per cell (default: %(default)s)",
    )
    p.add_argument(
        "--scales",
        type=_scales,
        default=(1.00, 0.93, 1.03, 0.86, 0.80),
        help="apple sizes as scales of the CAD apple, comma-separated "
        "(default: 1.00,0.93,1.03,0.86,0.80)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the metrics (without per-trial rows) as one JSON object",
    )

    p = groups.command(
        "sim",
        "perception-accuracy",
        "Pose accuracy over random cluttered scenes (seed 001 section 6 layout): position error of "
        "PnP alone and after refinement (median, p95), dimension error, AUC of ADD-S/ADD up to "
        "10 cm, slider-tracking error (depth and marker), weight-free detectors. Writes "
        "OUT/metrics.json and OUT/perception_accuracy.png.",
        _accuracy,
    )
    p.add_argument(
        "--out", default="out/perception-accuracy", help="output folder (default: %(default)s)"
    )
    p.add_argument(
        "--scenes",
        type=_positive(int, 1),
        default=200,
        help="number of random scenes (default: %(default)s)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument(
        "--pixel-sigma",
        type=_positive(float, 0.0),
        default=1.5,
        help="keypoint noise of the simulated DOPE, px (default: %(default)s)",
    )
    p.add_argument(
        "--no-weight-free", action="store_true", help="skip the weight-free detectors (faster)"
    )
    p.add_argument(
        "--shape-jitter",
        type=_fraction,
        default=0.0,
        help="real apples' proportions differ from the CAD's by up to this fraction per axis "
        "(default: %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")

    p = groups.command(
        "bench",
        "perception",
        "Median times (ms) of one depth refinement (closed form, and the seed's search), PnP, one "
        "slider-tracking update, a whole scene estimate (1 apple + 3 bricks) and a frame render. "
        "Writes nothing.",
        _bench,
    )
    p.add_argument(
        "--repeat",
        type=_positive(int, 1),
        default=30,
        help="timed repetitions (default: %(default)s)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")

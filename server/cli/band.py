"""CLI commands of the outcome band: ``sim band-calibration`` and ``bench band``."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from typing import TYPE_CHECKING

from server.cli._common import CliError, Groups, emit_json, info, out_dir, progress, write_json

if TYPE_CHECKING:
    from control_worker.push.planner import PushPlannerParams


def register(groups: Groups) -> None:
    """Add ``sim band-calibration`` and ``bench band``."""
    c = groups.command(
        "sim",
        "band-calibration",
        "is the push planner's outcome band calibrated? N random push jobs (brick, target "
        "3–15 cm away within ±45° of a face normal, 1–3 objects near the path) planned with "
        "their Monte-Carlo band and executed in a sim world with its own μ_sp, c and delay; "
        "writes DIR/metrics.json (reliability table, Brier score, every job) and "
        "DIR/reliability.png (DIR/runs.jsonl: each job as it finishes)",
        _sim_band_calibration,
    )
    c.add_argument("--n", type=int, default=100, help="number of push jobs (default 100)")
    c.add_argument("--seed", type=int, default=0, help="seed of jobs, bands and worlds (default 0)")
    c.add_argument(
        "--out",
        default="out/band_calibration",
        metavar="DIR",
        help="output folder (default out/band_calibration)",
    )
    c.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c.add_argument(
        "--distance",
        default="0.03,0.15",
        metavar="LO,HI",
        help="push lengths are drawn uniformly in [LO, HI] m (default 0.03,0.15)",
    )
    c.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes running jobs (default 1; the result does not depend on it)",
    )
    _add_band_options(c)

    b = groups.command(
        "bench",
        "band",
        "time the outcome band of random push jobs (16 runs by default) with its controller "
        "deciding every K periods for each K of --subsamples, on the same sampled worlds, and "
        "report how far the runs' final poses and success fractions move against the "
        "smallest K (1 = the executing controller); writes nothing",
        _bench_band,
    )
    b.add_argument("--n", type=int, default=4, help="number of push jobs (default 4)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument(
        "--subsamples",
        default=None,
        metavar="K,K",
        help="decision periods to compare (default: 1, 4 and --subsample if given)",
    )
    b.add_argument("--json", action="store_true", help="print one JSON object (default: also)")
    _add_band_options(b)


def _add_band_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--band-runs",
        type=int,
        default=None,
        metavar="R",
        help="Monte-Carlo runs per band (default: the planner's band_runs, 16)",
    )
    p.add_argument(
        "--subsample",
        type=int,
        default=None,
        metavar="K",
        help="the band's controller decides every K control periods (default: the planner's "
        "band_subsample; 1 = the executing controller)",
    )


def _planner_params(args: argparse.Namespace) -> PushPlannerParams:
    from control_worker.push.planner import PushPlannerParams

    pp = PushPlannerParams()
    if args.band_runs is not None:
        if not 1 <= args.band_runs <= 1000:
            raise CliError("--band-runs must be in [1, 1000]")
        pp = replace(pp, band_runs=args.band_runs)
    if args.subsample is not None:
        if not 1 <= args.subsample <= 10:
            raise CliError("--subsample must be in [1, 10]")
        pp = replace(pp, band_subsample=args.subsample)
    return pp


def _sim_band_calibration(args: argparse.Namespace) -> int:
    from sim.band_experiments import (
        BandJobsConfig,
        run_band_calibration,
        write_reliability_figure,
    )

    if not 1 <= args.n <= 10000:
        raise CliError("--n must be in [1, 10000]")
    if not 1 <= args.workers <= 32:
        raise CliError("--workers must be in [1, 32]")
    try:
        lo, hi = (float(v) for v in args.distance.split(","))
    except ValueError as exc:
        raise CliError(f"--distance: expected LO,HI in m, got {args.distance!r}") from exc
    if not 0.01 <= lo <= hi <= 0.3:
        raise CliError("--distance must satisfy 0.01 <= LO <= HI <= 0.3")
    cfg = BandJobsConfig(n=args.n, distance_m=(lo, hi))
    pp = _planner_params(args)
    root = out_dir(args.out)
    partial = root / "runs.jsonl"  # each job as it finishes: a long run's results survive it
    partial.write_text("")

    def record(rec: dict) -> None:
        with partial.open("a") as f:
            f.write(json.dumps(rec) + "\n")

    res = run_band_calibration(
        args.n,
        seed=args.seed,
        planner_params=pp,
        config=cfg,
        workers=args.workers,
        on_job=record,
        progress=lambda it, total: progress(it, desc="sim band-calibration", total=total),
    )
    m = res["metrics"]
    write_json(root / "metrics.json", {**m, "runs": res["runs"]})
    write_reliability_figure(m, root)
    info(
        f"{m['n']} push jobs: Brier {m['brier_score']:.3f} "
        f"(base rate {m['brier_score_base_rate']:.3f}); "
        f"mean predicted {m['mean_predicted']:.2f}, observed {m['observed_success']:.2f}; flagged "
        f"{m['flagged']['count']} (observed {m['flagged']['observed_success']}), not flagged "
        f"{m['not_flagged']['count']} (observed {m['not_flagged']['observed_success']}) → {root}"
    )
    if args.json:
        emit_json(m)
    return 0


def _bench_band(args: argparse.Namespace) -> int:
    from sim.band_experiments import compare_subsample

    if not 1 <= args.n <= 1000:
        raise CliError("--n must be in [1, 1000]")
    pp = _planner_params(args)
    if args.subsamples is None:
        ks = sorted({1, 4, pp.band_subsample})
    else:
        try:
            ks = sorted({int(v) for v in args.subsamples.split(",")})
        except ValueError as exc:
            raise CliError(
                f"--subsamples: expected integers like 1,4, got {args.subsamples!r}"
            ) from exc
        if not ks or ks[0] < 1 or ks[-1] > 10:
            raise CliError("--subsamples must lie in [1, 10]")
    out = compare_subsample(
        args.n,
        seed=args.seed,
        subsamples=ks,
        planner_params=pp,
        progress=lambda it, total: progress(it, desc="bench band", total=total),
    )
    out["default_subsample"] = pp.band_subsample
    out["note"] = (
        "band_cpu_s = process CPU time of one band (its nominal run + runs_per_band runs) on a "
        "plannable random push job; *_diff against reference_subsample on the same sampled worlds"
    )
    emit_json(out)
    return 0

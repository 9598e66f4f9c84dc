"""`pushpick report [--quick] [--out DIR]`: the figures the README quotes, regenerated.

The experiment list below is the single place that says which command prints which figure and
what its target is; ``server/report.py`` runs it and writes ``DIR/results.md``.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from control_worker.push.params import TABLE4_MU_P, TABLE4_W
from server.cli._common import CliError, Groups, info
from server.report import (
    Experiment,
    Figure,
    Headline,
    Outcome,
    at,
    doc_markers,
    ge,
    headline_table,
    le,
    load,
    one,
    render,
    run_all,
    share,
    splice,
    splice_readme,
    table_row,
    worst,
)

MM = 1e3
DEG = 180.0 / math.pi


def _straight_ok(r: dict) -> bool:
    return abs(r["final_y_m"]) <= 0.003 and r["mode_switches_after_2s"] <= 4


def _shoves_ok(r: dict) -> bool:
    rec = r["recovery"]
    return bool(rec) and all(s["recovery_s"] is not None and s["recovery_s"] <= 5.0 for s in rec)


def _median(path: str):
    return lambda runs: statistics.median(at(r, path) for r in runs)


def _fewest(path: str):
    return lambda runs: min(at(r, path) for r in runs)


def _ident_error(key: str, truth: str):
    """The worst relative error of the identified parameter against the plant's."""

    def value(runs: list[dict]) -> float:
        errs = [at(r, f"identification.{key}") / at(r, f"identification.{truth}") - 1 for r in runs]
        return max(errs, key=abs)

    return value


def _meso_scaled(scale: str):
    return lambda runs: runs[0]["scaled"][scale]["success_rate"]


def _meso_same(integrator: str):
    return lambda runs: runs[0]["independent"][integrator]["same_outcome_as_rigid"]


def _worst_recovery(runs: list[dict]) -> float:
    times = [s["recovery_s"] for r in runs for s in r["recovery"]]
    return math.inf if any(t is None for t in times) else max(times)


def _push(
    key: str,
    what: str,
    args: str,
    figures: tuple[Figure, ...],
    seeds: tuple[int, ...] = (0, 1, 2),
    quick: tuple[int, ...] = (0,),
    area: str = "Pushing MPC",
    in_quick: bool = True,
) -> Experiment:
    """One `sim push` scenario over seeds; `args` carries the scenario, plant and feedback."""
    return Experiment(
        key=key,
        area=area,
        what=what,
        command=f"sim push {args} --seed {{seed}} --no-figures --out {{out}} --json",
        seeds=seeds,
        quick_seeds=quick,
        figures=figures,
        in_quick=in_quick,
    )


STRAIGHT = (
    Figure(
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        share(_straight_ok),
        "{}",
        "≥ 90 % of runs",
        ge(0.9),
    ),
    Figure(
        "worst final |y|", worst("final_y_m", absolute=True), "{:.2f} mm", "≤ 3 mm", le(0.003), MM
    ),
    Figure("most mode switches after 2 s", worst("mode_switches_after_2s"), "{:d}", "≤ 4", le(4)),
)
TRACKING = (
    Figure(
        "tracking error, position (median of the runs' medians)",
        _median("perception.track_error_position_m_p50"),
        "{:.2f} mm",
        "",
        None,
        MM,
    ),
    Figure(
        "tracking error, position (worst p95)",
        worst("perception.track_error_position_m_p95"),
        "{:.2f} mm",
        "",
        None,
        MM,
    ),
    Figure(
        "tracking error, heading (median of the runs' medians)",
        _median("perception.track_error_theta_rad_p50"),
        "{:.2f}°",
        "",
        None,
        DEG,
    ),
    Figure(
        "tracking error, heading (worst p95)",
        worst("perception.track_error_theta_rad_p95"),
        "{:.2f}°",
        "",
        None,
        DEG,
    ),
)
DISTURBANCE = (
    Figure(
        "runs with every shove back under 5 mm within 5 s",
        share(_shoves_ok),
        "{}",
        "all runs",
        ge(1.0),
    ),
    Figure("slowest recovery", _worst_recovery, "{:.2f} s", "≤ 5 s", le(5.0)),
)
TRAJECTORY = (
    Figure(
        "worst distance from P2",
        worst("final_position_error_m"),
        "{:.1f} mm",
        "≤ 5 mm",
        le(0.005),
        MM,
    ),
    Figure(
        "worst heading error at P2",
        worst("final_heading_error_rad", absolute=True),
        "{:.2f}°",
        "≤ 3°",
        le(math.radians(3.0)),
        DEG,
    ),
    Figure(
        "runs completed (within 5 mm and 3°)",
        share(lambda r: bool(r["completed"])),
        "{}",
        "all runs",
        ge(1.0),
    ),
)
BASELINE = (
    Figure("fewest mode switches after 2 s", _fewest("mode_switches_after_2s"), "{:d}"),
    Figure("smallest input total variation", _fewest("u_total_variation"), "{:.3f} m/s"),
    Figure("worst final |y|", worst("final_y_m", absolute=True), "{:.2f} mm", "", None, MM),
)
# each scenario's figures, for the tables that run every scenario
SCENARIOS = {"proposed": STRAIGHT, "disturbance": DISTURBANCE, "trajectory": TRAJECTORY}


@dataclass(frozen=True)
class IdentWorld:
    """A world every push scenario runs in with identification off and on."""

    slug: str  # in the rows' keys
    what: str  # in results.md's rows
    label: str  # in docs/control.md's table
    before: str  # the plant's options before the feedback's…
    after: str  # …and after them
    seeds: dict[str, tuple[int, ...]]  # per scenario run


# The MuJoCo brick on its corners, the same brick on a table whose halves differ in friction
# (its straight push and its shoves), and the model plant with c + 30 % (μ_p − 20 %, like
# every plant here); the MuJoCo corner-support targets are stated over seeds 0–4.
IDENT_WORLDS = (
    IdentWorld(
        "mujoco",
        "MuJoCo plant",
        "MuJoCo",
        "--plant mujoco",
        "",
        dict.fromkeys(SCENARIOS, tuple(range(5))),
    ),
    IdentWorld(
        "split",
        "MuJoCo plant, table μ 0.40 / 0.25 left / right",
        "MuJoCo, split table",
        "--plant mujoco",
        " --split-friction 0.4,0.25",
        {"proposed": (0, 1, 2), "disturbance": (0, 1, 2)},
    ),
    IdentWorld(
        "mismatch",
        "model plant with c +30 % and μ_p −20 %",
        "model, c × 1.3, μ_p × 0.8",
        "--plant model --c-scale 1.3",
        "",
        {"proposed": tuple(range(5)), "disturbance": (0, 1, 2), "trajectory": (0, 1, 2)},
    ),
)

IDENTIFIED = (
    Figure(
        "identified c ÷ the plant's c (worst)",
        _ident_error("c", "plant_c"),
        "{:+.1%}",
        "within ±10 %",
        lambda v: abs(v) <= 0.10,
    ),
    Figure(
        "identified μ_p ÷ the plant's μ_p (worst)",
        _ident_error("mu_p", "plant_mu_p"),
        "{:+.1%}",
        "within ±10 %",
        lambda v: abs(v) <= 0.10,
    ),
)

# Each of our contributions switched off on its own, on noisy-truth feedback so that the row
# shows the controller and not the tracker.
ABLATIONS = (
    ("none (proposed)", ""),
    ("pose filter off", "--set pose_filter_gain=1 --set contact_filter_gain=1"),
    ("Algorithm 1's ε off", "--set epsilon=0"),
    ("H_m = 1", "--set H_m=1"),
    ("d = 0", "--set d=0"),
    ("Table 4's W_H", "--set riccati_terminal=false"),
    ("Table 4's W", "--set W=" + ",".join(f"{v:g}" for v in TABLE4_W)),
    ("Table 4's μ_sp", f"--set mu_p={TABLE4_MU_P:g}"),
    ("the clock's lead uncapped", "--set max_lead=inf"),
)


def _ablations() -> list[Experiment]:
    out = []
    for plant, seeds in (("model", (0, 1, 2)), ("mujoco", (0, 1))):
        for label, sets in ABLATIONS:
            slug = "".join(ch if ch.isalnum() else "-" for ch in label.lower()).strip("-")
            out.append(
                _push(
                    f"ablation-{plant}-{slug}",
                    f"{label}, {plant} plant",
                    f"--scenario proposed --plant {plant} --feedback noisy-truth {sets}".strip(),
                    (
                        Figure(
                            "worst final |y|",
                            worst("final_y_m", absolute=True),
                            "{:.2f} mm",
                            "",
                            None,
                            MM,
                        ),
                        Figure(
                            "most mode switches after 2 s", worst("mode_switches_after_2s"), "{:d}"
                        ),
                        Figure(
                            "largest input total variation",
                            worst("u_total_variation"),
                            "{:.3f} m/s",
                        ),
                    ),
                    seeds=seeds,
                    area="Pushing MPC: one contribution off at a time (`proposed`, noisy-truth)",
                    in_quick=plant == "model",
                )
            )
    return out


def experiments() -> list[Experiment]:
    """Every experiment and bench the README quotes, in the order results.md shows them."""
    seeds20 = tuple(range(20))
    ident = "--set identify=true"
    exps: list[Experiment] = [
        _push(
            "push-proposed-model-tracker",
            "`proposed`, model plant, tracker",
            "--scenario proposed --plant model --feedback tracker",
            STRAIGHT + TRACKING,
            seeds=seeds20,
        ),
        _push(
            "push-proposed-model-noisy-truth",
            "`proposed`, model plant, noisy-truth",
            "--scenario proposed --plant model --feedback noisy-truth",
            STRAIGHT,
            seeds=(0, 1, 2, 3, 4),
        ),
        _push(
            "push-disturbance-model-tracker",
            "`disturbance`, model plant, tracker",
            "--scenario disturbance --plant model --feedback tracker",
            DISTURBANCE,
        ),
        _push(
            "push-trajectory-model-tracker",
            "`trajectory`, model plant, tracker",
            "--scenario trajectory --plant model --feedback tracker",
            TRAJECTORY,
        ),
        _push(
            "push-std-mpc-model-tracker",
            "`std-mpc` (the seed's baseline), model plant, tracker",
            "--scenario std-mpc --plant model --feedback tracker",
            BASELINE,
            seeds=(0, 1),
        ),
        _push(
            "push-dc-mpc-model-tracker",
            "`dc-mpc`, model plant, tracker",
            "--scenario dc-mpc --plant model --feedback tracker",
            BASELINE,
            seeds=(0, 1),
        ),
    ]
    for on, flag in (("off", " --set identify=false"), ("on", f" {ident}")):
        for w in IDENT_WORLDS:
            for scenario, scenario_seeds in w.seeds.items():
                key = f"push-{scenario}-{w.slug}-ident-{on}"
                # the quick run has the MuJoCo rows at the default (identification on), and the
                # identified values through the mismatch's `trajectory`
                quick_row = key == "push-trajectory-mismatch-ident-on" or (
                    on == "on" and w.slug != "mismatch"
                )
                exps.append(
                    _push(
                        key,
                        f"`{scenario}`, {w.what}, ident {on}",
                        f"--scenario {scenario} {w.before} --feedback tracker{flag}{w.after}",
                        SCENARIOS[scenario]
                        + (IDENTIFIED if w.slug == "mismatch" and on == "on" else ()),
                        seeds=scenario_seeds,
                        in_quick=quick_row,
                    )
                )
    # the reference's clock held (max_lead = inf) where the cap trades: the split table's
    # straight push and shoves against μ_p's reading with c × 1.3
    worlds = {w.slug: w for w in IDENT_WORLDS}
    split, mismatch = worlds["split"], worlds["mismatch"]
    for w, scenario in ((split, "proposed"), (split, "disturbance"), (mismatch, "disturbance")):
        exps.append(
            _push(
                f"push-{scenario}-{w.slug}-clock-held",
                f"`{scenario}`, {w.what}, ident on, the slider's lead on the clock uncapped",
                f"--scenario {scenario} {w.before} --feedback tracker {ident}"
                f" --set max_lead=inf{w.after}",
                SCENARIOS[scenario] + (IDENTIFIED if w is mismatch else ()),
                seeds=w.seeds[scenario],
                in_quick=False,
            )
        )
    # the MuJoCo straight push with the tracker reading a 192 × 144 stream instead of the sim
    # cell's 320 × 240: what the tracked pose's error costs the controller
    mujoco = worlds["mujoco"]
    exps.append(
        _push(
            "push-proposed-mujoco-stream-192",
            f"`proposed`, {mujoco.what}, ident on, the tracker at 192 × 144",
            f"--scenario proposed {mujoco.before} --feedback tracker --camera-scale 0.3"
            f" {ident}{mujoco.after}",
            STRAIGHT + TRACKING,
            seeds=mujoco.seeds["proposed"],
            in_quick=False,
        )
    )
    exps += _ablations()
    exps += [
        _push_targets(plant, fb)
        for plant, fb in (("model", "tracker"), ("model", "noisy-truth"), ("mujoco", "tracker"))
    ]
    exps += [
        Experiment(
            key="validate-mit-push",
            area="Pushing MPC",
            what="the model against 20 real MIT Push recordings",
            command="validate mit-push --cv --json",
            quick_command="validate mit-push --json",
            figures=(
                Figure(
                    "median final position error, fitted",
                    one("fitted.aggregate.final_position_error_m.median"),
                    "{:.1f} mm",
                    "",
                    None,
                    MM,
                ),
                Figure(
                    "median final position error, cross-validated",
                    one("cross_validated.aggregate.final_position_error_m.median"),
                    "{:.1f} mm",
                    "",
                    None,
                    MM,
                ),
                Figure(
                    "the same for the object staying still",
                    one("fitted.aggregate.baseline_position_error_m.median"),
                    "{:.1f} mm",
                    "",
                    None,
                    MM,
                ),
            ),
        ),
    ]
    exps += _perception_and_pick()
    exps += _meso()
    exps += _speed()
    return exps


def _push_targets(plant: str, feedback: str) -> Experiment:
    n = {"tracker": 30, "noisy-truth": 100}[feedback] if plant == "model" else 20
    args = f"--plant {plant} --feedback {feedback} --seed 1 --no-figures --out {{out}} --json"
    return Experiment(
        key=f"push-targets-{plant}-{feedback}",
        area="Pushing MPC",
        what=f"push jobs to random targets, {plant} plant, {feedback}",
        command=f"sim push-targets --n {n} {args}",
        quick_command=f"sim push-targets --n 4 {args}",
        figures=(
            Figure(
                "median final distance to the target",
                one("final_distance_m_p50"),
                "{:.2f} mm",
                "",
                None,
                MM,
            ),
            Figure("p90 final distance", one("final_distance_m_p90"), "{:.2f} mm", "", None, MM),
            Figure(
                "within the 12 mm tolerance", one("within_tolerance"), "{:.0%}", "100 %", ge(1.0)
            ),
        ),
    )


# Scenes per pick-scenes row: a scene costs ~13 s of CPU here (perception, the band, the pushes
# on the camera stream). The MuJoCo row runs the n = 200 its target is stated over (about 45 min
# of one core); the other two keep 40. The quick run's 4 scenes of seed 1 are two that need a
# push and two that do not.
PICK_SCENES = 40
PICK_SCENES_MUJOCO = 200
PICK_SCENES_QUICK = 4


def _pick_scenes(feedback: str, plant: str = "model", n: int = PICK_SCENES) -> Experiment:
    """``n`` cluttered-scene picks, the pushes measuring the brick by ``feedback`` on ``plant``."""
    key = "pick-scenes" + ("" if feedback == "tracker" else f"-{feedback}")
    key += "" if plant == "model" else f"-{plant}"
    where = "" if plant == "model" else ", the pushed brick in MuJoCo"
    args = (
        f"--seed 1 --band-runs 2 --camera-scale 0.5 --feedback {feedback} --plant {plant} "
        "--out {out} --json"
    )
    return Experiment(
        key=key,
        area="Pick pipeline",
        what=f"cluttered-scene picks (seed §6), camera perception, pushes on {feedback} "
        f"feedback{where}",
        command=f"sim pick-scenes --n {n} {args}",
        quick_command=f"sim pick-scenes --n {PICK_SCENES_QUICK} {args}",
        timeout_s=max(3600.0, 36.0 * n),  # 200 scenes took 54 min of wall time beside other work
        figures=(
            Figure("scenes that needed a push", one("needed_push_fraction"), "{:.1%}"),
            Figure("success with pushing", one("success_with_push"), "{:.1%}", "≥ 95 %", ge(0.95)),
            Figure("success grasp-only", one("success_grasp_only"), "{:.1%}"),
            Figure("scenes with a missed detection", one("scenes_with_a_missed_detection"), "{:d}"),
            *(
                (
                    Figure(
                        "tracking error during the pushes (median)",
                        one("tracking.error_position_m_p50"),
                        "{:.2f} mm",
                        "",
                        None,
                        MM,
                    ),
                    Figure(
                        "pushes stopped: slider track lost",
                        one("tracking.pushes_stopped_track_lost"),
                        "{:d}",
                    ),
                )
                if feedback == "tracker"
                else ()
            ),
        ),
    )


def _perception_and_pick() -> list[Experiment]:
    return [
        Experiment(
            key="perception-table",
            area="Perception",
            what="the seed's Tables 2–3: grasp success by apple size and place",
            command="sim perception-table --out {out} --json",
            quick_command="sim perception-table --attempts 1 --out {out} --json",
            figures=(
                Figure("grasp success without depth refinement", one("overall_without"), "{:.0%}"),
                Figure(
                    "grasp success with depth refinement",
                    one("overall_with"),
                    "{:.0%}",
                    "100 %",
                    ge(1.0),
                ),
            ),
        ),
        Experiment(
            key="perception-accuracy",
            area="Perception",
            what="6D pose accuracy over random scenes",
            command="sim perception-accuracy --scenes 200 --out {out} --json",
            quick_command="sim perception-accuracy --scenes 20 --out {out} --json",
            figures=(
                Figure(
                    "apple position, PnP alone (median)",
                    one("position_error_mm.apple_pnp.median"),
                    "{:.1f} mm",
                ),
                Figure(
                    "apple position, refined (median)",
                    one("position_error_mm.apple_refined.median"),
                    "{:.2f} mm",
                    "≤ 5 mm",
                    le(5.0),
                ),
                Figure(
                    "apple position, refined (p95)",
                    one("position_error_mm.apple_refined.p95"),
                    "{:.2f} mm",
                    "≤ 10 mm",
                    le(10.0),
                ),
                Figure(
                    "apple dimensions (p95)",
                    one("dimension_error_pct.apple_dim.p95"),
                    "{:.2f} %",
                    "≤ 3 %",
                    le(3.0),
                ),
            ),
        ),
        Experiment(
            key="grasp",
            area="Pick pipeline",
            what="tactile grasp force control over random fruits",
            command="sim grasp --n 50 --seed {seed} --out {out} --json",
            quick_command="sim grasp --n 10 --seed {seed} --out {out} --json",
            seeds=(0, 1, 2),
            quick_seeds=(0,),
            figures=(
                Figure(
                    "drops",
                    lambda runs: sum(at(r, "controller.drops") for r in runs),
                    "{:d}",
                    "0",
                    le(0),
                ),
                Figure(
                    "peak force ÷ minimal holding force (worst median)",
                    worst("controller.force_ratio_median"),
                    "{:.2f}×",
                ),
                Figure(
                    "largest peak force",
                    worst("controller.peak_force_n_max"),
                    "{:.1f} N",
                    "< 25 N (bruise limit)",
                    le(25.0),
                ),
                Figure(
                    "fixed-force baseline (worst median)",
                    worst("baseline.force_ratio_median"),
                    "{:.2f}×",
                ),
            ),
        ),
        _pick_scenes("tracker"),
        _pick_scenes("noisy-truth"),
        _pick_scenes("tracker", "mujoco", PICK_SCENES_MUJOCO),
        Experiment(
            key="bench-perception",
            area="Speed",
            what="perception steps on one frame",
            command="bench perception --json",
            quick_command="bench perception --repeat 10 --json",
            figures=(
                Figure(
                    "depth refinement, closed form (median)",
                    one("refine_closed_form_ms"),
                    "{:.1f} ms",
                ),
                Figure(
                    "slider tracker update on a streamed frame (median, wall)",
                    one("track_update_stream_ms"),
                    "{:.2f} ms",
                    "≤ 5 ms",
                    le(5.0),
                ),
                Figure(
                    "slider tracker update on a streamed frame (median, CPU)",
                    one("track_update_stream_cpu_ms"),
                    "{:.2f} ms",
                    "≤ 5 ms",
                    le(5.0),
                ),
                Figure(
                    "rendering one streamed frame (median, wall)",
                    one("render_stream_frame_ms"),
                    "{:.1f} ms",
                ),
            ),
        ),
    ]


def _meso() -> list[Experiment]:
    return [
        Experiment(
            key="meso-verify",
            area="Meso-scale assembly",
            what="the robust plan in uncertain worlds: the certified box, wider boxes, and the "
            "same worlds integrated independently",
            command="meso verify --trials 1000 --out {out} --json",
            quick_command="meso verify --trials 100 --trials-scaled 20 --trials-independent 5 "
            "--out {out} --json",
            figures=(
                Figure(
                    "robust plan success, certified box",
                    one("robust.success_rate"),
                    "{:.1%}",
                    "100 %",
                    ge(1.0),
                ),
                Figure(
                    "nominal plan success, certified box", one("nominal.success_rate"), "{:.1%}"
                ),
                Figure("robust plan success, box × 1.5", _meso_scaled("1.5"), "{:.1%}"),
                Figure("robust plan success, box × 2", _meso_scaled("2"), "{:.1%}"),
                Figure("same outcome with a 4× finer step", _meso_same("fine_step"), "{:.0%}"),
                Figure("same outcome with compliant contact", _meso_same("compliant"), "{:.0%}"),
            ),
        ),
    ]


def _band_calibration(
    key: str, what: str, options: str = "", timeout_s: float = 3600.0, in_quick: bool = True
) -> Experiment:
    """The band's calibration over 100 push jobs (``options``: the band's, e.g. its subsample)."""
    cmd = "sim band-calibration --n {n} --seed 0 --workers 2 " + options + "--out {out} --json"
    return Experiment(
        key=key,
        area="Service and safety",
        what=what,
        command=cmd.format(n=100, out="{out}"),
        quick_command=cmd.format(n=4, out="{out}"),
        timeout_s=timeout_s,
        in_quick=in_quick,
        figures=(
            Figure("Brier score", one("brier_score"), "{:.3f}"),
            Figure("Brier score of the base rate", one("brier_score_base_rate"), "{:.3f}"),
            Figure(
                "Brier score less the base rate's",
                lambda runs: at(runs[0], "brier_score") - at(runs[0], "brier_score_base_rate"),
                "{:+.3f}",
                "< 0",
                lambda v: v < 0.0,
            ),
            Figure("mean predicted success", one("mean_predicted"), "{:.0%}"),
            Figure("observed success", one("observed_success"), "{:.0%}"),
            Figure("flagged plans that succeeded", one("flagged.observed_success"), "{:.0%}"),
            Figure("unflagged plans that succeeded", one("not_flagged.observed_success"), "{:.0%}"),
            Figure(
                "outcomes inside the band's 95 % interval",
                one("outcome_within_interval_share"),
                "{:.0%}",
            ),
            Figure(
                "band planning CPU time (median)",
                one("plan_cpu_s_p50"),
                "{:.2f} s",
                "≤ 5 s",
                le(5.0),
            ),
        ),
    )


def _speed() -> list[Experiment]:
    return [
        _band_calibration(
            "band-calibration",
            "the outcome band's predicted success against executed push jobs",
            timeout_s=7200.0,  # the executing controller's band: about 4 × the shortcut's CPU
        ),
        _band_calibration(
            "band-calibration-subsample-4",
            "the same with the band's runs on a controller deciding every 4 periods (a shortcut)",
            "--subsample 4 ",
            in_quick=False,
        ),
        Experiment(
            key="bench-mpc",
            area="Speed",
            what="one control period (three condensed QPs with their updates), H = 20",
            command="bench mpc --json",
            quick_command="bench mpc --steps 300 --json",
            figures=(
                Figure("median (wall)", one("step_ms_p50"), "{:.2f} ms", "≤ 1 ms", le(1.0)),
                Figure("median (CPU time)", one("step_cpu_ms_p50"), "{:.2f} ms", "≤ 1 ms", le(1.0)),
                Figure("p99", one("step_ms_p99"), "{:.2f} ms", "≤ 3 ms", le(3.0)),
                Figure(
                    "controller step with identification ÷ without (CPU, median)",
                    one("ident.ratio_p50"),
                    "{:.2f}×",
                    "≤ 1.2×",
                    le(1.2),
                ),
            ),
        ),
        Experiment(
            key="bench-plant",
            area="Speed",
            what="the pusher-slider plants inside a closed-loop `proposed` push, against real time",
            command="bench plant --json",
            quick_command="bench plant --seconds 5 --repeat 2 --json",
            figures=(
                Figure(
                    "MuJoCo plant, real-time factor (wall, median)",
                    one("mujoco.realtime_factor_p50"),
                    "{:.1f}×",
                    "≥ 5×",
                    ge(5.0),
                ),
                Figure(
                    "MuJoCo plant, real-time factor (CPU, median)",
                    one("mujoco.realtime_factor_cpu_p50"),
                    "{:.1f}×",
                    "≥ 5×",
                    ge(5.0),
                ),
                Figure(
                    "MuJoCo push loop (plant + controller), real-time factor (wall, median)",
                    one("mujoco.loop_realtime_factor_p50"),
                    "{:.1f}×",
                ),
                Figure(
                    "model plant, real-time factor (CPU, median)",
                    one("model.realtime_factor_cpu_p50"),
                    "{:.1f}×",
                ),
            ),
        ),
        Experiment(
            key="bench-push",
            area="Speed",
            what="a lockstep `sim push` (proposed, 60 s) with perception in the loop: each period "
            "a 320 × 240 frame rendered and tracked, the MPC step, the plant",
            command="bench push --json",
            figures=(
                Figure(
                    "real-time factor (simulated s per CPU s of the process)",
                    one("real_time_factor_cpu"),
                    "{:.2f}×",
                    "≥ 2×",
                    ge(2.0),
                ),
                Figure(
                    "real-time factor (per wall s)",
                    one("real_time_factor"),
                    "{:.2f}×",
                    "≥ 2×",
                    ge(2.0),
                ),
                Figure("render one frame (CPU, median)", one("render_cpu_ms_p50"), "{:.1f} ms"),
                Figure(
                    "tracker update (CPU, median)",
                    one("tracker_cpu_ms_p50"),
                    "{:.1f} ms",
                    "≤ 5 ms",
                    le(5.0),
                ),
            ),
        ),
        Experiment(
            key="bench-service-stops",
            area="Service and safety",
            what="a real `pushpick up`: jobs over REST, then three pushes stopped mid-way",
            command="bench service --stops --json",
            figures=(
                Figure(
                    "a lockstep push job through `pushpick up`: real-time factor (simulated s "
                    "per CPU s of the whole service)",
                    one("push.execution.real_time_factor_cpu"),
                    "{:.2f}×",
                    "≥ 2×",
                    ge(2.0),
                ),
                Figure(
                    "… per wall s of its executing state",
                    one("push.execution.real_time_factor"),
                    "{:.2f}×",
                ),
                Figure(
                    "pusher travel after a confirmed e-stop (cell truth)",
                    one("stops.estop.travel_m"),
                    "{:.2f} mm",
                    "≤ 0.1 mm",
                    le(0.0001),
                    MM,
                ),
                Figure(
                    "pusher travel after the control worker is SIGKILLed",
                    one("stops.control_worker_lost.travel_m"),
                    "{:.2f} mm",
                    "",
                    None,
                    MM,
                ),
                Figure(
                    "periods the pusher moves after the orchestrator is SIGKILLed",
                    one("stops.orchestrator_lost.moving_periods"),
                    "{:d}",
                    "≤ 2",
                    le(2),
                ),
                Figure(
                    "pusher travel after the orchestrator is SIGKILLed",
                    one("stops.orchestrator_lost.travel_m"),
                    "{:.2f} mm",
                    "",
                    None,
                    MM,
                ),
            ),
        ),
        Experiment(
            key="bench-estop-browser",
            area="Service and safety",
            what="the dashboard's E-STOP in headless Chromium (software WebGL), two CPU burners",
            command="bench estop-browser --clicks 20 --burners 2 --json",
            quick_command="bench estop-browser --clicks 3 --burners 2 --json",
            figures=(
                Figure(
                    "click to cell latch (median)", one("click_to_latch_median_ms"), "{:.0f} ms"
                ),
                Figure(
                    "click to cell latch (p95)",
                    one("click_to_latch_p95_ms"),
                    "{:.0f} ms",
                    "≤ 100 ms",
                    le(100.0),
                ),
                Figure(
                    "click to the page's click event (median)",
                    one("click_to_page_event_ms.median"),
                    "{:.0f} ms",
                ),
            ),
        ),
    ]


# The README's figures table, in its order: experiment key, figure label, the README's words.
HEADLINE = (
    Headline(
        "push-proposed-model-tracker",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "straight push `proposed`, tracker in the loop, model plant: within 3 mm, ≤ 4 switches",
    ),
    Headline(
        "push-proposed-model-tracker",
        "tracking error, position (median of the runs' medians)",
        "slider tracking error during the push (position, median)",
    ),
    Headline(
        "push-proposed-model-tracker",
        "tracking error, heading (median of the runs' medians)",
        "slider tracking error during the push (heading, median)",
    ),
    Headline(
        "push-proposed-model-noisy-truth",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "the same with the seed's noisy truth instead of the tracker",
    ),
    Headline(
        "push-disturbance-model-tracker",
        "slowest recovery",
        "shove recovery (model plant, tracker), slowest",
    ),
    Headline(
        "push-trajectory-model-tracker",
        "worst distance from P2",
        "frame-switching trajectory, distance from P2 (model plant)",
    ),
    # identification is on by default: each world's line is the default, the line below it
    # the same runs without identification
    Headline(
        "push-proposed-mujoco-ident-on",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "straight push on the MuJoCo plant (corner support)",
    ),
    Headline(
        "push-proposed-mujoco-stream-192",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "the same with the tracker at 192 × 144 (`--camera-scale 0.3`)",
    ),
    Headline(
        "push-disturbance-mujoco-ident-on",
        "slowest recovery",
        "shove recovery on the MuJoCo plant, slowest",
    ),
    Headline(
        "push-disturbance-mujoco-ident-off",
        "slowest recovery",
        "the same without online identification",
    ),
    Headline(
        "push-trajectory-mujoco-ident-on",
        "worst distance from P2",
        "trajectory on the MuJoCo plant, distance from P2",
    ),
    Headline(
        "push-trajectory-mujoco-ident-on",
        "worst heading error at P2",
        "trajectory on the MuJoCo plant, heading error at P2",
    ),
    Headline(
        "push-proposed-split-ident-on",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "straight push, MuJoCo split-friction table",
    ),
    Headline(
        "push-disturbance-split-ident-on",
        "slowest recovery",
        "shove recovery, MuJoCo split-friction table",
    ),
    Headline(
        "push-disturbance-split-ident-off",
        "slowest recovery",
        "the same without online identification",
    ),
    Headline(
        "push-proposed-mismatch-ident-on",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "straight push on the model plant with c +30 % and μ_p −20 %",
    ),
    Headline(
        "push-proposed-mismatch-ident-off",
        "runs with final |y| ≤ 3 mm and ≤ 4 switches after 2 s",
        "the same without online identification",
    ),
    Headline(
        "push-disturbance-mismatch-ident-on",
        "slowest recovery",
        "shove recovery on the same plant, slowest",
    ),
    Headline(
        "push-trajectory-mismatch-ident-on",
        "worst distance from P2",
        "trajectory on the same plant, distance from P2",
    ),
    Headline(
        "push-trajectory-mismatch-ident-on",
        "identified c ÷ the plant's c (worst)",
        "identified c against the plant's (model plant, c +30 %, trajectory)",
    ),
    Headline(
        "push-trajectory-mismatch-ident-on",
        "identified μ_p ÷ the plant's μ_p (worst)",
        "identified μ_p against the plant's (the same runs)",
    ),
    Headline(
        "push-disturbance-mismatch-ident-on",
        "identified c ÷ the plant's c (worst)",
        "identified c against the plant's (the same plant, shoves)",
    ),
    Headline(
        "push-disturbance-mismatch-ident-on",
        "identified μ_p ÷ the plant's μ_p (worst)",
        "identified μ_p against the plant's (the same runs)",
    ),
    Headline(
        "ablation-model-pose-filter-off",
        "most mode switches after 2 s",
        "`proposed` without the pose filter: mode switches",
    ),
    Headline(
        "push-targets-model-tracker",
        "median final distance to the target",
        "push jobs to random targets (tracker): median final distance",
    ),
    Headline(
        "perception-accuracy",
        "apple position, refined (median)",
        "apple position after depth refinement (median)",
    ),
    Headline(
        "perception-table",
        "grasp success with depth refinement",
        "grasp success with depth refinement (seed Tables 2–3)",
    ),
    Headline(
        "grasp",
        "drops",
        "tactile grasps: fruit dropped",
    ),
    Headline(
        "pick-scenes",
        "success with pushing",
        "cluttered-scene picks, tracker: success with pushing",
    ),
    Headline(
        "pick-scenes",
        "success grasp-only",
        "cluttered-scene picks: success grasp-only",
    ),
    Headline(
        "pick-scenes-mujoco",
        "success with pushing",
        "cluttered-scene picks, MuJoCo plant: success with pushing",
    ),
    Headline(
        "meso-verify",
        "robust plan success, certified box",
        "meso peg-in-slot: robust plan in uncertain worlds",
    ),
    Headline(
        "meso-verify",
        "robust plan success, box × 2",
        "the same in a box twice the certified one",
    ),
    Headline(
        "bench-service-stops",
        "pusher travel after a confirmed e-stop (cell truth)",
        "pusher travel after a confirmed e-stop",
    ),
    Headline(
        "bench-service-stops",
        "periods the pusher moves after the orchestrator is SIGKILLed",
        "periods the pusher moves after the orchestrator dies",
    ),
    Headline(
        "bench-estop-browser",
        "click to cell latch (p95)",
        "dashboard E-STOP, click to cell latch (p95, two CPU burners)",
    ),
    Headline(
        "band-calibration",
        "Brier score less the base rate's",
        "outcome band over 100 push jobs: Brier score less the base rate's (< 0: informative)",
    ),
    Headline(
        "band-calibration",
        "band planning CPU time (median)",
        "a push plan with its 16-run outcome band, median CPU time",
    ),
    Headline(
        "band-calibration-subsample-4",
        "Brier score less the base rate's",
        "the same band on a controller deciding every 4 periods: Brier score less the base rate's",
    ),
    Headline(
        "band-calibration-subsample-4",
        "band planning CPU time (median)",
        "… and its plan's median CPU time",
    ),
    Headline(
        "bench-mpc",
        "median (CPU time)",
        "one MPC period (three QPs), median CPU time",
    ),
    Headline(
        "bench-perception",
        "slider tracker update on a streamed frame (median, CPU)",
        "slider tracker update per frame, median CPU time",
    ),
    Headline(
        "bench-push",
        "real-time factor (per wall s)",
        "lockstep `sim push` with perception in the loop: real-time factor",
    ),
    Headline(
        "bench-plant",
        "MuJoCo plant, real-time factor (wall, median)",
        "MuJoCo plant: real-time factor",
    ),
)


# ---------------------------------------------------------------------- the docs' tables
def _span(values: list[float], fmt: str) -> str:
    """'lo–hi' of the values (one value when they agree), '—' without any."""
    if not values:
        return "—"
    lo, hi = min(values), max(values)
    return fmt.format(lo) if hi - lo < 1e-12 else f"{fmt.format(lo)}–{fmt.format(hi)}"


def _push_summary(o: Outcome | None, scenario: str) -> str:
    """One cell of the identification table: the runs of a push row, side by side."""
    if o is None or o.error:
        return "not run" if o is None else f"failed: {o.error}"
    runs = o.runs
    if scenario == "trajectory":
        text = f"{sum(bool(r['completed']) for r in runs)} of {len(runs)}"
        worst_mm = max(abs(r["final_position_error_m"]) for r in runs) * 1e3
        heading = [abs(r["final_heading_error_rad"]) * DEG for r in runs]
        text += f"; ≤ {worst_mm:.1f} mm, {_span(heading, '{:.2f}°')}"
    elif scenario == "proposed":
        text = f"{sum(_straight_ok(r) for r in runs)} of {len(runs)}"
        worst_y = max(abs(r["final_y_m"]) for r in runs) * 1e3
        switches = [r["mode_switches_after_2s"] for r in runs]
        text += f"; |y| ≤ {worst_y:.2f} mm, switches {_span(switches, '{:d}')}"
    else:
        text = f"{sum(_shoves_ok(r) for r in runs)} of {len(runs)}"
        for i, name in enumerate(("first", "second")):
            times = [r["recovery"][i]["recovery_s"] for r in runs]
            done = [t for t in times if t is not None]
            never = len(times) - len(done)
            text += f"; {name} shove {_span(done, '{:.2f} s')}"
            text += f", {never} of {len(times)} never" if never else ""
    ident = [r["identification"] for r in runs if r.get("identification")]
    if ident:
        text += f"; c {_span([i['c'] * 1e3 for i in ident], '{:.1f}')} mm"
        text += f", o_y {_span([i['offset_y'] * 1e3 for i in ident], '{:+.1f}')} mm"
        if "plant_mu_p" in ident[0]:
            mu = [(i["mu_p"] / i["plant_mu_p"] - 1) * 100 for i in ident]
            text += f", μ_p {_span(mu, '{:+.0f}')} % against the plant's"
    return text + f" ({o.stamp.get('commit', '?')})"


def identification_table(done: dict[str, Outcome]) -> str:
    """docs/control.md: every push scenario with identification off and on, side by side."""
    lines = ["| plant | scenario | identify off | identify on |", "|---|---|---|---|"]
    for w in IDENT_WORLDS:
        for scenario in SCENARIOS:
            off = done.get(f"push-{scenario}-{w.slug}-ident-off")
            on = done.get(f"push-{scenario}-{w.slug}-ident-on")
            if off is None and on is None:
                continue
            cells = [w.label, f"`{scenario}`", _push_summary(off, scenario)]
            lines.append(table_row([*cells, _push_summary(on, scenario)]))
    return "\n".join(lines)


def reliability_table(o: Outcome | None, predicted: str) -> str:
    """docs/pick.md: a band-calibration row's reliability bins (``predicted`` heads the first
    column)."""
    lines = [
        f"| {predicted} | jobs | mean predicted | executed success | 95 % interval |",
        "|---|---|---|---|---|",
    ]
    if o is None or o.error:
        return "\n".join([*lines, table_row(["not run" if o is None else o.error, "", "", "", ""])])
    for b in o.runs[0]["reliability"]:
        if b["count"]:
            (lo, hi), (ilo, ihi) = b["bin"], b["observed_interval"]
            cells = [f"{lo:.1f}–{hi:.1f}", str(b["count"]), f"{b['mean_predicted']:.2f}"]
            cells += [f"{b['observed_frequency']:.2f}", f"{ilo:.2f}–{ihi:.2f}"]
            lines.append(table_row(cells))
    return "\n".join(lines)


# docs/perception.md's bench table: (step, the bench's field without its _ms / _cpu_ms);
# {stream} is the stream frame's size
PERCEPTION_BENCH = (
    ("refinement, closed form (1 ROI render + trimmed LS)", "refine_closed_form"),
    ("refinement, the seed's search (7 renders)", "refine_search"),
    ("PnP", "pnp"),
    ("slider tracking update, 640 × 480 frame", "track_update_depth"),
    ("slider tracking update, {stream} frame of the cell's stream", "track_update_stream"),
    ("scene estimate, 1 apple + 3 bricks, simulated DOPE", "scene_estimate_sim_dope"),
    ("scene estimate, weight-free detectors", "scene_estimate_weight_free"),
    ("render one 640 × 480 RGB-D frame (sim)", "render_frame"),
    ("render one {stream} stream frame with the pusher rod (sim)", "render_stream_frame"),
)


def perception_bench_table(o: Outcome | None) -> str:
    """docs/perception.md: the bench-perception row's medians, wall and CPU, per step."""
    lines = ["| step | wall median | CPU median |", "|---|---|---|"]
    if o is None or o.error:
        return "\n".join([*lines, table_row(["not run" if o is None else o.error, "", ""])])
    r = o.runs[0]
    stream = "{} × {}".format(*r["stream_image"])
    for what, key in PERCEPTION_BENCH:
        ms, cpu = f"{r[key + '_ms']:.2f} ms", f"{r[key + '_cpu_ms']:.2f} ms"
        lines.append(table_row([what.format(stream=stream), ms, cpu]))
    apart = f"{r['closed_form_vs_search_mm']:.1g} mm apart"
    lines.append(table_row(["closed form vs search, same frame", apart, ""]))
    return "\n".join(lines)


# (document in docs/, table name, its rendering from the experiments' outcomes)
DOC_TABLES: tuple[tuple[str, str, Callable[[dict[str, Outcome]], str]], ...] = (
    ("control.md", "identification", identification_table),
    (
        "perception.md",
        "perception-bench",
        lambda done: perception_bench_table(done.get("bench-perception")),
    ),
    (
        "pick.md",
        "band-reliability",
        lambda done: reliability_table(done.get("band-calibration"), "predicted (band)"),
    ),
    (
        "pick.md",
        "band-reliability-subsample-4",
        lambda done: reliability_table(
            done.get("band-calibration-subsample-4"), "predicted (every 4 periods)"
        ),
    ),
)


def splice_doc_tables(docs: Path, done: dict[str, Outcome]) -> dict[Path, str]:
    """Each document of ``DOC_TABLES`` in ``docs`` with its generated tables replaced (the
    documents' texts, not written; ValueError if a document lacks a table's markers)."""
    texts: dict[Path, str] = {}
    for name, table, rendering in DOC_TABLES:
        path = docs / name
        text = texts.get(path) or path.read_text()
        texts[path] = splice(text, *doc_markers(table), rendering(done))
    return texts


def register(groups: Groups) -> None:
    """Add `pushpick report`."""
    p = groups.command(
        None,
        "report",
        "run the experiments and benches the README quotes; writes one JSON per experiment and "
        "DIR/results.md (a table per area: command, figure, target, met or missed)",
        _report,
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="one seed, fewer scenes and trials, and no MuJoCo rows with identification on or "
        "ablations (≤ 10 minutes): what a contributor runs before a change",
    )
    p.add_argument("--out", default="docs/results", help="output folder (default docs/results)")
    p.add_argument("--jobs", type=int, default=2, help="experiments run at once (default 2)")
    p.add_argument(
        "--render-only",
        action="store_true",
        help="run nothing: rewrite DIR/results.md from the experiments' JSON already in DIR",
    )
    p.add_argument(
        "--only",
        metavar="KEY",
        action="append",
        help="run only experiments whose key starts with KEY (repeatable)",
    )
    p.add_argument(
        "--readme",
        metavar="PATH",
        help="also rewrite the figures table between PATH's markers (make figures: README.md)",
    )
    p.add_argument(
        "--docs",
        metavar="DIR",
        help="also rewrite the tables generated from the results in DIR's documents "
        "(make figures: docs)",
    )


def _report(args: argparse.Namespace) -> int:
    if not 1 <= args.jobs <= 64:
        raise CliError("--jobs must be in [1, 64]")
    if args.readme:  # refused before hours of experiments, not after
        try:
            splice_readme(Path(args.readme).read_text(), "")
        except (OSError, ValueError) as exc:
            raise CliError(f"--readme {args.readme}: {exc}") from exc
    if args.docs:
        try:
            splice_doc_tables(Path(args.docs), {})
        except (OSError, ValueError) as exc:
            raise CliError(f"--docs {args.docs}: {exc}") from exc
    every = experiments()
    exps = every
    if args.only:
        exps = [e for e in every if any(e.key.startswith(k) for k in args.only)]
        if not exps:
            raise CliError(f"--only {args.only}: no experiment key starts with that")
    out = Path(args.out)
    if args.render_only:
        exps = []
    left_out = [e.key for e in exps if not e.in_quick] if args.quick else []
    exps = [e for e in exps if e.key not in left_out]
    t0 = time.perf_counter()
    ran = {o.experiment.key: o for o in run_all(exps, out, args.quick, args.jobs, info)}
    if ran:
        cpu = sum(o.cpu_s for o in ran.values())
        info(
            f"{len(ran)} experiments in {time.perf_counter() - t0:.0f} s, {cpu:.0f} CPU s "
            f"({cpu / (os.cpu_count() or 1):.0f} s spread over {os.cpu_count()} CPUs)"
        )
    # results.md shows every experiment: the ones just run, and (with --only) what earlier runs
    # wrote for the others, each row under the commit it was run at.
    outcomes = [ran.get(e.key) or load(e, out) for e in every]
    (out / "results.md").write_text(render([o for o in outcomes if o], args.quick, left_out))
    info(f"wrote {out / 'results.md'}")
    if args.readme:
        readme = Path(args.readme)
        done = {o.experiment.key: o for o in outcomes if o}
        table, missing = headline_table(HEADLINE, done, every)
        readme.write_text(splice_readme(readme.read_text(), table))
        for m in missing:
            info(f"{readme}: no figure from {m}")
        info(f"wrote the figures table of {readme}")
    if args.docs:
        done = {o.experiment.key: o for o in outcomes if o}
        for path, text in splice_doc_tables(Path(args.docs), done).items():
            path.write_text(text)
            info(f"wrote the generated tables of {path}")
    return 0

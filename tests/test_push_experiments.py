"""The seed's pushing experiments: scenario wiring, metrics, figures, the CLI command."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from control_worker.push.params import TABLE4_MU_P, PushControlParams
from sim.camera import STREAM_SCALE
from sim.push_experiments import (
    Conditions,
    TargetsConfig,
    compute_metrics,
    make_plant,
    recovery_times,
    run_push_targets,
    run_scenario,
    scenario_params,
    write_figures,
    write_targets_figure,
)

SHORT = Conditions(
    line_length=0.04, trajectory_points=((0.02, 0.0), (0.03, 0.02)), shoves=((3.0, 0.01),)
)
FAST = replace(PushControlParams(), H=10)
# The CLI tests check the command's plumbing (options, files, JSON), not the loop: the seed's
# noisy-truth feedback spares them rendering every period of a whole run; so do the scenario
# tests of a control property or of the metrics' plumbing. The tracker loop (the default) runs in
# test_proposed_short_run_metrics_and_figures.
TRUTH = "noisy-truth"
PLUMBING = ("--feedback", TRUTH)


def sim_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    """``pushpick sim ARGV`` in a child process (its exit code and streams are under test)."""
    cmd = [sys.executable, "-m", "server.cli", "sim", *argv]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240)


KEYS = {
    "completed",
    "rms_y_m",
    "final_y_m",
    "rms_theta_rad",
    "final_theta_rad",
    "max_abs_py_m",
    "mode_switches",
    "mode_switches_after_2s",
    "u_total_variation",
    "solve_ms_p50",
    "solve_ms_p99",
}


def test_scenario_controller_settings():
    assert (scenario_params("std-mpc").d, scenario_params("std-mpc").H_m) == (0, 1)
    assert scenario_params("std-mpc").epsilon == 0.0
    dc = scenario_params("dc-mpc")
    assert (dc.d, dc.H_m, dc.epsilon) == (3, 1, 0.0)
    # the seed's baselines see raw measurements: our pose filter is not part of them
    assert scenario_params("std-mpc").pose_filter_gain == 1.0 and dc.pose_filter_gain == 1.0
    # …and Table 4's diagonal W_H, not our Riccati cost-to-go
    assert not scenario_params("std-mpc").riccati_terminal and not dc.riccati_terminal
    assert scenario_params("proposed").riccati_terminal
    # …and the reference's own clock, the slider's lead on it not capped
    assert scenario_params("std-mpc").max_lead == math.inf == dc.max_lead
    pr = scenario_params("proposed")
    assert (pr.d, pr.H_m, pr.epsilon, pr.H) == (3, 3, 0.001, 20)
    assert pr.pose_filter_gain == PushControlParams().pose_filter_gain
    with pytest.raises(ValueError):
        scenario_params("nope")


def test_proposed_short_run_metrics_and_figures(tmp_path):
    run = run_scenario("proposed", seed=0, conditions=SHORT, params=FAST)
    assert KEYS <= set(run.metrics)
    assert run.metrics["completed"], run.metrics["reason"]
    # the loop delay is 3 periods: with the default tracker feedback one of them is the
    # camera's (measured from the frame stamps), the rest the actuation's
    assert run.metrics["perception"]["feedback"] == "tracker"
    latency = run.metrics["perception"]["frame_latency_periods"]
    assert run.metrics["conditions"]["plant_delay_periods"] + latency == 3
    assert run.metrics["conditions"]["plant_mu_p"] == pytest.approx(0.19 * 0.8)
    paths = write_figures(run, tmp_path)
    assert all(p.stat().st_size > 10_000 for p in paths)
    again = run_scenario("proposed", seed=0, conditions=SHORT, params=FAST)
    assert again.metrics["final_y_m"] == run.metrics["final_y_m"]  # seeded, deterministic


def test_open_loop_diverges_more_than_closed_loop():
    cond = replace(SHORT, line_length=0.08)
    ol = run_scenario("open-loop", seed=0, conditions=cond, params=FAST, feedback=TRUTH).metrics
    cl = run_scenario("proposed", seed=0, conditions=cond, params=FAST, feedback=TRUTH).metrics
    assert abs(ol["final_theta_rad"]) > 5 * abs(cl["final_theta_rad"])
    assert ol["mode_switches"] == 0 and ol["solve_ms_p50"] is None


def test_trajectory_and_disturbance_extras():
    tr = run_scenario("trajectory", seed=0, conditions=SHORT, params=FAST, feedback=TRUTH).metrics
    assert {"final_position_error_m", "final_heading_error_rad", "pose_matrix_X"} <= set(tr)
    assert len(tr["pose_matrix_X"]) == 3
    ds = run_scenario("disturbance", seed=0, conditions=SHORT, params=FAST, feedback=TRUTH).metrics
    assert len(ds["recovery"]) == 1 and ds["recovery"][0]["peak_m"] > 0.005


def test_recovery_times():
    t = np.arange(0, 20, 0.05)
    y = np.where(t < 5, 0.0, 0.02 * np.exp(-(t - 5)))
    rec = recovery_times(t, y, [(5.0, 0.02)])
    assert rec[0]["peak_m"] == pytest.approx(0.02)
    assert rec[0]["recovery_s"] == pytest.approx(math.log(4), abs=0.06)
    # the log's clock is k · Ts: a recovery of 100 periods is 5 s, within a 5 s target
    t = np.arange(1200) * 0.05
    assert t[833] - t[733] > 5.0  # 41.65 and 36.65 s: float arithmetic
    y = np.where((t >= 36.65) & (t < 41.625), 0.02, 0.0)
    assert recovery_times(t, y, [(36.0, 0.02)])[0]["recovery_s"] == 5.0


def test_cli_sim_push_writes_metrics_and_figures(tmp_path):
    proc = sim_cli("push", "--scenario", "open-loop", *PLUMBING, "--out", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["scenario"] == "open-loop"
    assert json.loads((tmp_path / "metrics.json").read_text())["scenario"] == "open-loop"
    assert (tmp_path / "figure.png").exists() and (tmp_path / "log.npz").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["push", "--scenario", "bogus", "--out", "/tmp/x"],
        ["push-targets", "--n", "0", "--out", "/tmp/x"],
        ["push-targets", "--set", "nope=1", "--out", "/tmp/x"],
        ["push", "--scenario", "proposed", "--camera-scale", "0.1", "--out", "/tmp/x"],
        ["push", "--feedback", "noisy-truth", "--camera-scale", "0.5", "--out", "/tmp/x"],
    ],
)
def test_cli_rejects_bad_input_with_one_line(argv):
    proc = sim_cli(*argv)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1


def test_push_targets_off_axis_riccati_lands_closer_than_table_4(tmp_path):
    # noisy-truth feedback: a property of the terminal weight, not of perception (the tracker's
    # figure is the report's push-targets row)
    cfg = TargetsConfig(n=3, distance_m=(0.08, 0.10), bearing_rad=(0.4, 0.6))
    ours = run_push_targets(seed=0, config=cfg, feedback="noisy-truth")
    table4 = run_push_targets(
        seed=0,
        config=cfg,
        params=replace(PushControlParams(), riccati_terminal=False),
        feedback="noisy-truth",
    )
    m = ours["metrics"]
    assert m["statuses"] == {"goal_reached": 3} and len(m["runs"]) == 3
    assert m["within_tolerance"] == 1.0 and m["final_distance_m_max"] < 0.005
    assert m["final_distance_m_p50"] < table4["metrics"]["final_distance_m_p50"]
    assert [r["target_m"] for r in m["runs"]] == [r["target_m"] for r in table4["metrics"]["runs"]]
    assert write_targets_figure(ours, tmp_path).stat().st_size > 10_000


def _log(x_end, n=10):
    x = np.tile(np.asarray(x_end, float), (n, 1))
    return {
        "t": np.arange(n) * 0.05,
        "x_true": x,
        "err_true": np.zeros((n, 4)),
        "u": np.zeros((n, 2)),
        "solve_ms": np.ones(n),
        "mode": np.zeros(n),
    }


def test_completed_means_within_tolerance_of_the_goal():
    """A run the controller called goal_reached but that ends 8 mm off (or 5° turned) is not
    completed; its final errors are measured against the goal and the planned heading."""
    X = np.array([[0.30, 0.0, 0.0]])
    args = (Conditions(), ((0.30, 0.0),), X, PushControlParams())
    near = compute_metrics("proposed", _log([0.299, 0.002, 0.01, 0.0]), "goal_reached", "", *args)
    assert near["completed"]
    assert near["final_position_error_m"] == pytest.approx(math.hypot(0.001, 0.002))
    assert near["final_heading_error_rad"] == pytest.approx(0.01)
    off = compute_metrics("proposed", _log([0.299, 0.008, 0.0, 0.0]), "goal_reached", "", *args)
    assert not off["completed"] and off["final_position_error_m"] > 0.005
    turned = compute_metrics(
        "proposed", _log([0.3, 0.0, math.radians(5), 0.0]), "goal_reached", "", *args
    )
    assert not turned["completed"]


def test_scenario_on_the_mujoco_plant(tmp_path):
    cond = replace(SHORT, plant="mujoco")
    run = run_scenario("proposed", seed=0, conditions=cond, params=FAST)
    m = run.metrics
    assert m["conditions"]["plant"] == "mujoco" and m["conditions"]["support"] == "corners"
    assert m["completed"], m["reason"]
    assert m["final_position_error_m"] < 0.005
    with pytest.raises(ValueError, match="plant"):
        Conditions(plant="drake")


NOMINAL = replace(PushControlParams(), mu_p=TABLE4_MU_P)  # the juice brick's
TOLD = replace(NOMINAL, mu_p=0.1, c=0.05, a=0.08, b=0.07, mass=2.0, mu_g=0.5)


@pytest.mark.parametrize("world", ["model", "mujoco"])
def test_the_plant_is_the_world_s_brick_whatever_the_controller_is_told(world):
    """`--set mu_p=…` (or c, a, b) changes what the controller assumes, not the world it
    pushes: the plant was built from the controller's parameters, so "the controller given the
    plant's μ_p" moved the plant's μ_p by the same factor and compared nothing."""
    cond = Conditions(plant=world)
    plant = make_plant(TOLD, cond, cond.x0, seed=0).params
    assert plant.mu_p == pytest.approx(0.8 * NOMINAL.mu_p)
    assert (plant.a, plant.b, plant.mass, plant.mu_g) == (
        NOMINAL.a,
        NOMINAL.b,
        NOMINAL.mass,
        NOMINAL.mu_g,
    )
    assert make_plant(TOLD, cond, cond.x0, 0, mu_p_scale=1.2).params.mu_p == pytest.approx(
        1.2 * NOMINAL.mu_p
    )


def test_the_model_plant_s_c_is_the_brick_s_times_c_scale_whatever_the_controller_is_told():
    cond = Conditions(c_scale=1.3)
    plant = make_plant(TOLD, cond, cond.x0, seed=0).params
    assert plant.c == pytest.approx(1.3 * NOMINAL.model().c)


def test_cli_sim_push_plant_option(tmp_path):
    argv = ["--scenario", "open-loop", "--plant", "mujoco", "--split-friction", "0.4,0.25"]
    proc = sim_cli("push", *argv, *PLUMBING, "--out", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["conditions"]["plant"] == "mujoco"
    assert out["conditions"]["table_mu_g_split"] == [0.4, 0.25]
    assert {"final_position_error_m", "final_heading_error_rad"} <= set(out)
    bad = sim_cli(
        "push", "--scenario", "proposed", "--split-friction", "0.4", "--out", str(tmp_path)
    )
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_trajectory_ends_at_p2_on_its_heading_on_a_plant_the_model_gets_wrong():
    """c +30 % (a harder turn than the model's): the seed's rotation in place at P1 carried
    the slider ~40 mm beside the last line, which was re-aimed at P2 and ended 30° off Θ;
    the turn as an arc reaches P2 within the scenario's 5 mm and 3°."""
    m = run_scenario(
        "trajectory", seed=0, conditions=Conditions(c_scale=1.3), feedback="noisy-truth"
    ).metrics
    assert m["status"] == "goal_reached", m["reason"]
    assert m["final_position_error_m"] <= 0.005
    assert abs(m["final_heading_error_rad"]) <= math.radians(3.0)
    assert m["completed"]


def test_a_capped_lead_brings_the_split_table_s_shoves_back_within_5_s():
    """params.max_lead: held to the clock, a shoved slider that ran ahead of it was slowed
    for seconds and the split table's first shove took over 6 s to come back under 5 mm; with
    the lead the MPC sees capped at 6 mm (the default) every shove is back within 5 s."""
    split = Conditions(plant="mujoco", mu_g_split=(0.4, 0.25))
    capped_at = PushControlParams().max_lead
    assert capped_at == 0.006
    for seed in (0, 1):
        runs = {
            lead: run_scenario(
                "disturbance",
                seed=seed,
                conditions=split,
                params=replace(PushControlParams(), max_lead=lead),
                feedback=TRUTH,
            ).metrics["recovery"]
            for lead in (math.inf, capped_at)
        }
        capped = [r["recovery_s"] for r in runs[capped_at]]
        assert all(t is not None and t <= 5.0 for t in capped), (seed, capped)
        clock = runs[math.inf][0]["recovery_s"]
        assert clock is None or clock > capped[0], (seed, clock, capped)


def test_the_corner_supported_brick_s_straight_push_holds_through_the_cell_s_stream():
    """On the MuJoCo brick with the tracker reading the sim cell's stream (320 × 240) the
    straight push meets its target. At 192 × 144 (seed 1: 9 switches after 2 s) the tracked
    position's error let a slide re-centre a contact the estimate could not tell from
    centred, and each slide overshot into the next correction."""
    m = run_scenario(
        "proposed", seed=1, conditions=Conditions(plant="mujoco"), feedback="tracker"
    ).metrics
    assert m["completed"], m["reason"]
    assert m["mode_switches_after_2s"] <= 4
    assert abs(m["final_y_m"]) <= 0.003


def test_camera_scale_sets_the_tracker_s_stream():
    """``--camera-scale``: the tracker reads the plant rendered at that scale of the 640 × 480
    sensor (the default is the sim cell's 320 × 240 stream)."""
    from server.cli.control import _conditions_from_args

    args = argparse.Namespace(plant="model", support="corners", split_friction=None)
    assert _conditions_from_args(args).camera_scale == Conditions().camera_scale == STREAM_SCALE
    cond = _conditions_from_args(argparse.Namespace(**vars(args), camera_scale=0.3))
    m = run_scenario("proposed", seed=0, conditions=replace(SHORT, camera_scale=cond.camera_scale))
    assert m.metrics["perception"]["image"] == [192, 144]

"""The outcome band: its success interval, its default size, the flagging rule on the interval,
the controller it runs, and the calibration experiment (on a tiny n)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError
from test_grasp_selection import scene

from control_worker.grasp.selection import obstacles_from_scene
from control_worker.pick_planning import plan_push_job
from control_worker.push.execution import PushSession
from control_worker.push.planner import (
    BandResult,
    PushPlanner,
    PushPlannerParams,
    band_flag,
    wilson_interval,
)
from control_worker.push.pusher_slider import PusherSlider
from server.protocol import OutcomeBand, PushJobSpec, PushTarget


def test_wilson_interval_pinned_against_newcombe() -> None:
    # Newcombe (1998), Stat. Med. 17:857, Table I, method 3 (score interval, no correction)
    for k, n, lo, hi in (
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
    ):
        assert wilson_interval(k, n) == pytest.approx((lo, hi), abs=6e-5)
    # the bounds of a 16-run band: z = 1.96, all or none succeed
    z2 = 1.959964**2
    assert wilson_interval(16, 16) == pytest.approx((16 / (16 + z2), 1.0), abs=1e-6)
    assert wilson_interval(0, 16) == pytest.approx((0.0, z2 / (16 + z2)), abs=1e-6)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    from scipy.stats import binomtest

    for k, n in ((13, 16), (7, 9), (3, 40)):
        ci = binomtest(k, n).proportion_ci(0.9, method="wilson")
        assert wilson_interval(k, n, 0.9) == pytest.approx((ci.low, ci.high), abs=1e-12)


def _band(successes: int, runs: int, hits: tuple[str, ...] = ()) -> BandResult:
    ok = [True] * successes + [False] * (runs - successes)
    return BandResult(
        trajectories=[np.zeros((2, 3))] * runs,
        success=ok,
        collides_with=list(hits),
        nominal=np.zeros((2, 3)),
        nominal_pusher=np.zeros((2, 2)),
        duration_s=1.0,
        success_interval=wilson_interval(successes, runs),
    )


def test_plans_are_flagged_on_the_lower_bound_of_the_interval() -> None:
    # 13 of 16: 81 % succeed, but the interval reaches down to 57 %: below 60 %, flagged
    assert band_flag(_band(13, 16), 0.6)[0]
    assert "13 of 16" in band_flag(_band(13, 16), 0.6)[1]
    assert "57%" in band_flag(_band(13, 16), 0.6)[1]
    assert band_flag(_band(14, 16), 0.6) == (False, "")  # lower bound 64 %
    # 4 of 4 succeed, yet 4 runs cannot show 60 % (lower bound 51 %)
    assert band_flag(_band(4, 4), 0.6)[0]
    assert band_flag(_band(16, 16, ("brick_1",)), 0.6) == (True, "outcome band touches brick_1")
    assert band_flag(_band(0, 0), 0.6) == (False, "")


def test_the_planner_flags_by_the_interval(monkeypatch: pytest.MonkeyPatch) -> None:
    geom = obstacles_from_scene(scene((0.15, 0.0)))
    planner = PushPlanner(PushPlannerParams(band_runs=0))
    plan = planner.plan_to(geom, "brick_0", np.array([0.2, 0.0]), None)
    assert plan.success and plan.candidate is not None
    monkeypatch.setattr(planner, "outcome_band", lambda *a, **k: _band(13, 16))
    flagged = planner._finish(geom, plan.candidate, partial=False)
    assert flagged.flagged and "interval" in flagged.flag_reason
    msg = flagged.to_msg()
    assert msg.band is not None and msg.band.runs == 16
    assert msg.band.success_fraction == pytest.approx(13 / 16)
    assert msg.band.success_interval == pytest.approx(wilson_interval(13, 16))
    monkeypatch.setattr(planner, "outcome_band", lambda *a, **k: _band(15, 16))
    assert not planner._finish(geom, plan.candidate, partial=False).flagged


def test_the_default_band_has_16_runs_and_an_interval_on_the_wire() -> None:
    assert PushPlannerParams().band_runs >= 16
    spec = PushJobSpec(object_id="brick_0", target=PushTarget(x=0.18, y=0.0))
    msg = plan_push_job(scene((0.15, 0.0)), spec)
    assert msg.success and msg.band is not None
    assert msg.band.runs == 16 and len(msg.band.trajectories) == 16
    k = round(msg.band.success_fraction * 16)
    assert msg.band.success_interval is not None
    assert msg.band.success_interval == pytest.approx(wilson_interval(k, 16))
    lo, hi = msg.band.success_interval
    assert 0.0 <= lo <= msg.band.success_fraction <= hi <= 1.0


def test_outcome_band_interval_is_bounded_and_ordered() -> None:
    ok = OutcomeBand(trajectories=[], success_fraction=0.5, success_interval=(0.2, 0.8), runs=4)
    assert json.loads(ok.model_dump_json())["success_interval"] == [0.2, 0.8]
    assert OutcomeBand(trajectories=[], success_fraction=0.5, runs=0).success_interval is None
    for bad in ((0.8, 0.2), (-0.1, 0.5), (0.2, 1.2)):
        with pytest.raises(ValidationError):
            OutcomeBand(trajectories=[], success_fraction=0.5, success_interval=bad, runs=4)


def test_band_at_subsample_1_runs_the_executing_controller() -> None:
    spec = PushJobSpec(object_id="brick_0", target=PushTarget(x=0.18, y=0.0))
    msg = plan_push_job(scene((0.15, 0.0)), spec, mc_runs=0)
    executing = PushSession(msg).control
    planner = PushPlanner()
    full = planner.band_control(executing.a, executing.b, subsample=1)
    assert full == executing  # period, horizon, delay, filter gains: everything
    short = planner.band_control(executing.a, executing.b, subsample=4)
    assert short.Ts == pytest.approx(4 * executing.Ts) and short.H == executing.H // 4
    assert short.d == 1 and short.H_m == 1  # the sliding families' 3 periods: 1 of 4
    # the filter keeps its time constant: 4 periods at gain K are one at 1 − (1 − K)^4
    k4 = 1 - (1 - executing.pose_filter_gain) ** 4
    assert short.pose_filter_gain == pytest.approx(k4)
    assert short.contact_filter_gain == pytest.approx(1 - (1 - executing.contact_filter_gain) ** 4)


def test_bands_on_the_same_worlds_differ_only_by_the_controller() -> None:
    geom = obstacles_from_scene(scene((0.15, 0.0)))
    planner = PushPlanner(PushPlannerParams(band_runs=0))
    plan = planner.plan_to(geom, "brick_0", np.array([0.18, 0.0]), None)
    assert plan.candidate is not None
    worlds = planner.band_worlds(runs=2, seed=5)
    assert worlds == planner.band_worlds(runs=2, seed=5)
    a = planner.outcome_band(geom, plan.candidate, plan.waypoints_W, worlds, subsample=2)
    b = planner.outcome_band(geom, plan.candidate, plan.waypoints_W, worlds, subsample=2)
    for ta, tb in zip(a.trajectories, b.trajectories, strict=True):
        np.testing.assert_array_equal(ta, tb)  # deterministic given the worlds
    c = planner.outcome_band(geom, plan.candidate, plan.waypoints_W, worlds, subsample=1)
    assert c.subsample == 1 and a.subsample == 2 and len(c.trajectories) == 2
    # the same worlds pushed by another controller: other paths, the same push
    for ta, tc in zip(a.trajectories, c.trajectories, strict=True):
        assert not np.array_equal(ta[: len(tc)], tc[: len(ta)])
        assert np.linalg.norm(ta[-1, :2] - tc[-1, :2]) < 0.004


def test_float_integration_is_the_vector_rk4() -> None:
    """The band's inner loop on floats does the arithmetic of the array form, bit for bit."""
    m = PusherSlider(0.062, 0.082, 0.19)
    rng = np.random.default_rng(1)

    def rk4(x, u, dt, n, world):  # noqa: ANN001, ANN202 - the vector form it replaced
        f = m.xdot_world if world else m.xdot
        x = np.array(x, dtype=float)
        h = dt / n
        for _ in range(n):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    for i in range(300):
        x = rng.normal(0.0, [0.1, 0.1, 1.0, 0.03])
        u = rng.normal(0.0, [0.01, 0.02])
        u[0] = abs(u[0]) if i % 3 else -abs(u[0])
        n, world = int(rng.integers(1, 6)), bool(i % 2)
        np.testing.assert_array_equal(m.integrate(x, u, 0.05, n, world), rk4(x, u, 0.05, n, world))


def test_reliability_table_and_brier_pinned() -> None:
    from sim.band_experiments import brier_score, reliability_table

    p = [0.05, 0.15, 0.95, 1.0, 1.0, 0.5]
    o = [False, True, True, True, False, True]
    assert brier_score(p, o) == pytest.approx((0.05**2 + 0.85**2 + 0.05**2 + 0.0 + 1.0 + 0.25) / 6)
    rows = reliability_table(p, o, bins=10)
    assert [r["count"] for r in rows] == [1, 1, 0, 0, 0, 1, 0, 0, 0, 3]
    top = rows[-1]
    assert top["mean_predicted"] == pytest.approx(2.95 / 3)
    assert top["observed_frequency"] == pytest.approx(2 / 3)
    assert top["observed_interval"] == pytest.approx(list(wilson_interval(2, 3)))
    assert rows[2]["observed_frequency"] is None


def test_band_calibration_cli_writes_metrics_and_figure(tmp_path, capsys) -> None:  # noqa: ANN001
    from server.cli import main

    out = tmp_path / "cal"
    rc = main(
        [
            "sim",
            "band-calibration",
            "--n",
            "2",
            "--seed",
            "3",
            "--out",
            str(out),
            "--band-runs",
            "2",
            "--subsample",
            "4",
            "--distance",
            "0.03,0.035",
            "--json",
        ]
    )
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    m = json.loads((out / "metrics.json").read_text())
    assert (out / "reliability.png").stat().st_size > 10_000
    assert len((out / "runs.jsonl").read_text().splitlines()) == 2
    for k in (
        "brier_score",
        "brier_score_base_rate",
        "reliability",
        "flagged",
        "not_flagged",
        "refused_plans",
        "plan_cpu_s_p50",
        "band",
    ):
        assert k in m and k in printed
    assert m["n"] == 2 and len(m["runs"]) == 2 and sum(r["count"] for r in m["reliability"]) == 2
    assert m["band"] == {"runs": 2, "subsample": 4, "confidence": 0.95, "min_band_success": 0.6}
    for r in m["runs"]:
        assert r["runs"] == 2 and 0.0 <= r["predicted"] <= 1.0
        assert isinstance(r["executed"]["success"], bool) and r["executed"]["reason"]
        assert set(r["truth"]) == {"mu_p", "c_scale", "delay_periods"}
    o = [float(r["executed"]["success"]) for r in m["runs"]]
    p = [r["predicted"] for r in m["runs"]]
    assert m["brier_score"] == pytest.approx(float(np.mean((np.array(p) - o) ** 2)))


def test_calibration_jobs_are_seeded_and_put_objects_near_the_path() -> None:
    from sim.band_experiments import BandJobsConfig, random_push_job, scene_estimate

    cfg = BandJobsConfig()
    a = [random_push_job(np.random.default_rng(7), cfg) for _ in range(2)]
    assert a[0].target_xy == a[1].target_xy and a[0].scene.ids == a[1].scene.ids
    rng = np.random.default_rng(0)
    for _ in range(20):
        job = random_push_job(rng, cfg)
        assert 0.03 <= job.distance_m <= 0.15 and abs(job.bearing_rad) <= math.pi / 4
        assert 2 <= len(job.scene.objects) <= 4 and job.scene.objects[0].id == job.object_id
        est = scene_estimate(job.scene, rng, cfg)
        assert [o.id for o in est.objects] == list(job.scene.ids)


def test_band_cli_refuses_bad_options(capsys) -> None:  # noqa: ANN001
    from server.cli import main

    assert main(["sim", "band-calibration", "--n", "0"]) == 2
    assert main(["sim", "band-calibration", "--distance", "0.2,0.1"]) == 2
    assert main(["bench", "band", "--subsamples", "1,x"]) == 2
    assert main(["bench", "band", "--subsample", "0"]) == 2
    err = capsys.readouterr().err
    assert (
        "--n must be" in err
        and "--distance must" in err
        and "--subsamples" in err
        and "--subsample must be" in err
    )


def test_flagging_threshold_default_and_wilson_at_16() -> None:
    """The documented rule: at 16 runs a plan passes with ≥ 14 successes (lower bound ≥ 60 %)."""
    p = PushPlannerParams()
    passing = [k for k in range(17) if wilson_interval(k, 16)[0] >= p.min_band_success]
    assert passing[0] == 14 and math.isclose(p.band_confidence, 0.95)
    assert replace(p, band_runs=16).band_runs == 16


def test_a_band_run_is_an_execution_from_the_pusher_start() -> None:
    """A run starts where the executor places the pusher, standoff_m behind the face, and the
    slider stays put until the pusher has crossed the gap; it is judged by the session's
    verdict (its reason is the executor's). The slider starts where planned (no start-estimate
    error: the next test draws it)."""
    geom = obstacles_from_scene(scene((0.15, 0.0)))
    planner = PushPlanner(
        PushPlannerParams(band_runs=0, start_noise_xy_m=0.0, start_noise_theta_rad=0.0)
    )
    plan = planner.plan_to(geom, "brick_0", np.array([0.18, 0.0]), None)
    assert plan.candidate is not None
    cand = plan.candidate
    band = planner.outcome_band(
        geom, cand, plan.waypoints_W, planner.band_worlds(runs=2, seed=3), subsample=4
    )
    np.testing.assert_allclose(band.nominal_pusher[0], cand.pusher_start_W)
    # the first periods move the pusher, not the slider (5 mm at ≤ 20 mm/s: ≥ 5 periods)
    np.testing.assert_allclose(band.nominal[:5], np.repeat(band.nominal[:1], 5, axis=0))
    assert np.linalg.norm(band.nominal_pusher[5] - band.nominal_pusher[0]) > 0.0
    assert np.linalg.norm(band.nominal[-1, :2] - cand.target[:2]) < 0.005
    assert band.success == [True, True]
    assert len(band.reasons) == 2 and all(r.startswith("reached the target") for r in band.reasons)


def test_a_band_run_starts_off_the_planned_pose_by_its_start_estimate_error() -> None:
    """The plan is made on an estimated pose; each run's slider starts where its world's draw of
    the estimate's error puts it (the nominal where planned), so the band spreads by it."""
    geom = obstacles_from_scene(scene((0.15, 0.0)))
    exact = PushPlannerParams(
        band_runs=0,
        pose_noise_xy_m=0.0,
        pose_noise_theta_rad=0.0,
        mu_p_range=(0.19, 0.19),
        c_scale_range=(1.0, 1.0),
        delay_periods=(3,),
        start_noise_xy_m=0.0,
        start_noise_theta_rad=0.0,
    )
    plan = PushPlanner(exact).plan_to(geom, "brick_0", np.array([0.18, 0.0]), None)
    assert plan.candidate is not None
    cand = plan.candidate

    def band(params: PushPlannerParams) -> BandResult:
        planner = PushPlanner(params)
        worlds = planner.band_worlds(runs=3, seed=4)
        out = planner.outcome_band(geom, cand, plan.waypoints_W, worlds, subsample=4)
        for w, run in zip(worlds, out.trajectories, strict=True):
            np.testing.assert_allclose(run[0], cand.start + np.asarray(w.start_offset), atol=1e-12)
        return out

    same = band(exact)
    assert all(np.array_equal(t, same.trajectories[0]) for t in same.trajectories)
    spread = band(replace(exact, start_noise_xy_m=0.003, start_noise_theta_rad=0.02))
    np.testing.assert_allclose(spread.nominal[0], cand.start)
    finals = np.array([t[-1, :2] for t in spread.trajectories])
    assert np.ptp(finals, axis=0).max() > 1e-4  # the runs end apart
    assert len({tuple(t[0]) for t in spread.trajectories}) == 3

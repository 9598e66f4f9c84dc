"""Unit tests of the dashboard's pure parts: plan checks, charts, geometry, the REST client."""

from __future__ import annotations

import math

import httpx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_web_fakes import MESO_PLAN, fake_plan, fake_scene, free_port

from server import protocol as P
from web.charts import CHARTS, MODE_LEVEL, TelemetryBuffer, step_series
from web.client import ApiClient, parse_job, parse_plan
from web.config import DashboardConfig
from web.panels.jobs import workers_from
from web.panels.plan import check_plan
from web.scene import (
    depth_to_points,
    fov_from_K,
    meso_geometry,
    rot_wxyz,
    table_extent,
    wxyz_from_theta,
    yaw_of,
)

RNG = np.random.default_rng(3)


# -- plan checks -----------------------------------------------------------------------------------


def test_plan_checks_pass_flag_and_fail_with_reasons() -> None:
    ok = check_plan(fake_plan("apple_0", RNG))  # blocked grasp, good push
    assert ok.ok and ok.reason == ""
    figs = dict(ok.figures)
    assert figs["predicted success"] == "92% of 12 runs" and figs["push length"] == "12.0 cm"
    assert figs["expected duration"] == "2.4 s" and figs["grasp candidates feasible"] == "0 / 8"

    flagged = check_plan(fake_plan("apple_2", RNG))
    assert not flagged.ok and flagged.reason == "flagged: predicted success 40% is below 80%"

    direct = fake_plan("apple_1", RNG)
    assert check_plan(direct).ok and check_plan(direct.grasp).ok
    blocked = fake_plan("apple_0", RNG).grasp  # every candidate blocked and no push
    assert not check_plan(P.PickPlanMsg(target_id="apple_0", grasp=blocked, success=True)).ok
    assert check_plan(blocked).reason == "every candidate blocked by brick_0"
    failed_push = fake_plan("apple_0", RNG).push.model_copy(
        update={"success": False, "reason": "no contact face"}
    )  # type: ignore[union-attr]
    assert (
        check_plan(failed_push) == check_plan(failed_push)
        and check_plan(failed_push).reason == "no contact face"
    )
    assert not check_plan(None).ok

    asm = P.AssemblyPlanMsg(success=False, reason="start outside the workspace", plan={"steps": []})
    assert check_plan(asm).reason == "start outside the workspace"
    assert check_plan(asm.model_copy(update={"success": True, "reason": ""})).ok


def test_parse_plan_finds_the_wire_model() -> None:
    pick = fake_plan("apple_0", RNG)
    assert parse_plan(pick.model_dump(mode="json", by_alias=True)) == pick
    assert parse_plan(pick.push.model_dump(mode="json")) == pick.push  # type: ignore[union-attr]
    assert parse_plan(pick.grasp.model_dump(mode="json")) == pick.grasp
    asm = P.AssemblyPlanMsg(success=True, plan={"steps": [1]})
    assert parse_plan(asm.model_dump(mode="json")) == asm
    assert parse_plan({"nonsense": 1}) is None and parse_plan(None) is None


def test_parse_job_reads_the_usual_names() -> None:
    j = parse_job(
        {
            "job_id": "a1",
            "status": "awaiting_approval",
            "request": {"cell": "cell3", "spec": {"kind": "pick", "target": "apple_2"}},
        }
    )
    assert (j.id, j.state, j.cell, j.kind, j.target, j.waiting, j.terminal) == (
        "a1",
        "awaiting_approval",
        "cell3",
        "pick",
        "apple_2",
        True,
        False,
    )
    j = parse_job(
        {
            "id": "b",
            "state": "estopped",
            "kind": "push",
            "cell": "c",
            "spec": {"kind": "push", "object_id": "brick_1"},
            "progress": 0.4,
            "reason": "e-stop",
        }
    )
    assert j.target == "brick_1" and j.terminal and j.progress == 0.4 and j.reason == "e-stop"


def test_workers_from_lists_maps_and_alive_keys() -> None:
    want = [("cell0", "control", "c1"), ("cell0", "perception", "p1")]
    assert (
        workers_from(
            [
                {"cell": "cell0", "role": "control", "id": "c1"},
                {"cell": "cell0", "role": "perception", "id": "p1"},
            ]
        )
        == want
    )
    assert (
        workers_from(
            {
                "workers": [
                    P.alive_key("cell0", "control", "c1"),
                    P.alive_key("cell0", "perception", "p1"),
                ]
            }
        )
        == want
    )
    assert (
        workers_from(
            {
                "cell0": [
                    {"cell": "cell0", "role": "control", "id": "c1", "alive": True},
                    {"cell": "cell0", "role": "cell", "id": "x", "alive": False},
                ]
            }
        )
        == want[:1]
    )
    assert workers_from("nothing") == []


# -- charts ----------------------------------------------------------------------------------------


def test_step_series_holds_each_value_until_the_next_sample() -> None:
    t, v = step_series(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, -1.0]))
    assert t.tolist() == [0.0, 1.0, 1.0, 2.0, 2.0] and v.tolist() == [0.0, 0.0, 1.0, 1.0, -1.0]


def _tel(job: str, seq: int, mode: str = "ST", sr: float | None = 2.0) -> P.TelemetryMsg:
    return P.TelemetryMsg(
        job_id=job,
        seq=seq,
        t_s=0.05 * seq,
        x=[0.1 * seq, 0.0, 0.01, 0.002],
        x_ref=[0.1 * seq, 0.0, 0.0, 0.0],
        u=[0.05, -0.01],
        mode=mode,
        costs={"ST": 1.0, "SL": 1.5, "SR": sr},
        statuses={},
        solve_ms=2.5,
        progress=min(1.0, seq / 10),
    )


def test_telemetry_buffer_orders_resets_and_fills_charts() -> None:
    b = TelemetryBuffer(maxlen=5)
    assert (
        len(b.chart("x")[0]) == 2 and np.isnan(b.chart("x")[1]).all()
    )  # placeholder: nothing drawn
    assert b.append(_tel("j", 0)) and b.append(_tel("j", 1, "SL", None))
    assert not b.append(_tel("j", 1)) and not b.append(_tel("j", 0))  # repeated / late
    for k in range(2, 8):
        b.append(_tel("j", k, "SR"))
    assert len(b) == 5 and b.last is not None and b.last.seq == 7
    t, x, xr = b.chart("x")
    assert np.allclose(t, 0.05 * np.arange(3, 8)) and np.allclose(x, xr)
    _, th, th_ref = b.chart("theta")
    assert np.allclose(th - th_ref, 0.01)
    _, un, ut = b.chart("u")
    assert np.allclose(un, 0.05) and np.allclose(ut, -0.01)
    for name in CHARTS:
        data = b.chart(name)
        assert len(data) == 1 + len(CHARTS[name].labels) and len({len(a) for a in data}) == 1
    b.append(_tel("k", 0, "SL", None))  # another job starts a new buffer
    b.append(_tel("k", 1, "ST", None))
    assert b.job_id == "k" and len(b) == 2
    _, st_, sl, sr = b.chart("costs")
    assert np.isnan(sr).all() and np.allclose(sl, 1.5)  # an infeasible family is a gap, not 0
    _, m = b.chart("mode")
    assert m.tolist() == [MODE_LEVEL["SL"], MODE_LEVEL["SL"], MODE_LEVEL["ST"]]
    with pytest.raises(KeyError):
        b.chart("nope")


# -- geometry --------------------------------------------------------------------------------------


@given(st.floats(-math.pi + 1e-6, math.pi - 1e-6))
def test_yaw_quaternion_round_trip(theta: float) -> None:
    q = wxyz_from_theta(theta)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-12)
    assert math.isclose(yaw_of(q), theta, abs_tol=1e-9)


@settings(max_examples=50)
@given(
    st.lists(
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.02, 0.2)), min_size=1, max_size=6
    )
)
def test_table_holds_every_object(objs: list[tuple[float, float, float]]) -> None:
    msgs = [
        P.ObjectEstimateMsg(
            id=f"o{i}",
            kind="brick",
            X_WO=P.Pose3D(p=[x, y, s / 2], q_wxyz=[1, 0, 0, 0]),
            size_m=[s, s, s],
            confidence=1.0,
        )
        for i, (x, y, s) in enumerate(objs)
    ]
    (cx, cy), (sx, sy) = table_extent(msgs, margin=0.1, minimum=0.5)
    assert sx >= 0.5 and sy >= 0.5
    for x, y, s in objs:
        assert cx - sx / 2 <= x - s / 2 and x + s / 2 <= cx + sx / 2
        assert cy - sy / 2 <= y - s / 2 and y + s / 2 <= cy + sy / 2


def test_depth_back_projection_of_a_table_seen_from_above() -> None:
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    down = P.Pose3D(p=[0.3, -0.1, 0.8], q_wxyz=[0.0, 1.0, 0.0, 0.0])  # OpenCV z forward = -z of W
    depth = np.full((480, 640), 0.8, np.float32)
    depth[0, 0] = np.nan  # invalid pixels are dropped
    p_W, cols = depth_to_points(depth, K, down, stride=8)
    assert len(p_W) == 60 * 80 - 1 and cols is None
    assert np.allclose(p_W[:, 2], 0.0, atol=1e-6)  # every point on the table plane (float32 depth)
    centre = p_W[np.argmin(np.linalg.norm(p_W[:, :2] - [0.3, -0.1], axis=1))]
    assert np.allclose(centre, [0.3, -0.1, 0.0], atol=1e-6)  # the principal point is straight below
    # pixel (u, v) = (320 + 80, 240): x_C = 0.8 * 80 / 500 -> +x in W;
    # v down in the image -> -y in W
    i = np.where(
        np.isclose(p_W[:, 0], 0.3 + 0.128, atol=1e-6) & np.isclose(p_W[:, 1], -0.1, atol=1e-6)
    )[0]
    assert len(i) == 1
    fov, aspect = fov_from_K(K, 640, 480)
    assert math.isclose(fov, 2 * math.atan(240 / 500)) and aspect == pytest.approx(4 / 3)
    R = rot_wxyz(wxyz_from_theta(0.7))
    assert np.allclose(R @ R.T, np.eye(3)) and math.isclose(math.atan2(R[1, 0], R[0, 0]), 0.7)


def test_meso_geometry_reads_the_planner_dict() -> None:
    g = meso_geometry(MESO_PLAN)
    assert g.part_m == (0.9e-3, 2.0e-3) and g.walls_m.shape == (2, 2, 2)
    assert (
        g.poses[0] == (2.06e-3, 92e-6, 0.087)
        and g.poses[-1] == (0.0, 0.0, 1.5)
        and len(g.poses) == 3
    )
    assert (
        g.steps[1].stp_m == (1e-3, -1e-3)
        and g.steps[0].stp_m is None
        and len(g.steps[0].dtp_end_m) == 2
    )
    assert g.goal == (0.0, 0.0, math.pi / 2)


def test_meso_playback_draws_peg_and_probes() -> None:
    import viser

    from web.scene import SceneView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server.scene)
        assert view.show_meso(MESO_PLAN, 0) == 2
        peg = server.scene.get_handle_by_name("/meso/peg")
        assert peg is not None and np.allclose(peg.position, (2.06e-3 * 100, 92e-6 * 100, 0.01))
        assert server.scene.get_handle_by_name("/meso/probes/stp") is None
        view.show_meso(MESO_PLAN, 2)
        assert np.allclose(server.scene.get_handle_by_name("/meso/peg").position[:2], (0.0, 0.0))  # type: ignore[union-attr]
        assert server.scene.get_handle_by_name("/meso/probes/stp") is not None
    finally:
        server.stop()


# -- REST client and config ------------------------------------------------------------------------


def test_client_turns_failures_into_one_line_errors() -> None:
    down = ApiClient(f"http://127.0.0.1:{free_port()}", "k", timeout_s=1.0)
    res = down.jobs()
    assert not res.ok and res.status is None and "unreachable" in res.error
    seen: list[httpx.Request] = []

    def handler(req: httpx.Request) -> httpx.Response:
        seen.append(req)
        if req.url.path.endswith("/approve"):
            return httpx.Response(409, json={"detail": "job j1 is executing"})
        if req.url.path == "/jobs" and req.method == "POST":
            return httpx.Response(
                201,
                json={"id": "j2", "state": "queued", "spec": {"kind": "pick", "target": "apple_1"}},
            )
        if req.url.path == "/scene":
            return httpx.Response(
                200, json=fake_scene("cell0").model_dump(mode="json", by_alias=True)
            )
        return httpx.Response(401, json={"detail": "missing or bad API key"})

    api = ApiClient("http://orch", "secret", transport=httpx.MockTransport(handler))
    res = api.transition("j1", "approve", client="dashboard-client-3")
    assert not res.ok and res.status == 409 and res.error == "HTTP 409: job j1 is executing"
    assert (
        seen[-1].headers["X-API-Key"] == "secret"
        and seen[-1].headers["X-Operator"] == "dashboard-client-3"
    )
    sub = api.submit_pick("cell0", "apple_1")
    assert sub.ok and sub.data.id == "j2" and sub.data.target == "apple_1"
    assert P.JobRequest.model_validate_json(seen[-1].content).spec == P.PickJobSpec(
        target="apple_1"
    )
    sc = api.scene("cell0")
    assert (
        sc.ok and isinstance(sc.data, P.SceneEstimateMsg) and seen[-1].url.params["cell"] == "cell0"
    )
    assert api.workers().error == "HTTP 401: missing or bad API key"
    with pytest.raises(ValueError):
        api.transition("j1", "explode")


def test_config_from_the_service_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = pytest.importorskip("server.config")
    (tmp_path / "api_key").write_text("stored-key\n")
    cfg = config.Config()
    cfg = cfg.__class__(
        orchestrator=cfg.orchestrator.__class__(data_dir=str(tmp_path), port=8123),
        dashboard=cfg.dashboard.__class__(port=0),
    )
    d = DashboardConfig.from_any(cfg)
    assert (
        d.api_key == "stored-key"
        and d.orchestrator_url.endswith(":8123")
        and d.port == 0
        and d.host == "127.0.0.1"
    )
    assert d.cells == tuple(cfg.cell_names) and d.zenoh_connect == tuple(cfg.bus_endpoints())
    m = DashboardConfig.from_any(
        {
            "api_url": "http://x:1",
            "key": "k",
            "dashboard_port": 9,
            "cells": 3,
            "endpoints": "tcp/127.0.0.1:1",
        }
    )
    assert (m.orchestrator_url, m.api_key, m.port, m.cells, m.zenoh_connect) == (
        "http://x:1",
        "k",
        9,
        ("cell0", "cell1", "cell2"),
        ("tcp/127.0.0.1:1",),
    )
    assert DashboardConfig.from_any(None) == DashboardConfig()


def test_a_busy_port_is_refused_in_one_line(caplog: pytest.LogCaptureFixture) -> None:
    import socket

    from web.dashboard import run_dashboard

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(SystemExit) as exc, caplog.at_level("ERROR", logger="pushpick.web"):
            run_dashboard({"port": port, "orchestrator_url": f"http://127.0.0.1:{free_port()}"})
    assert exc.value.code == 2
    assert any(f"dashboard port {port} is busy" in r.getMessage() for r in caplog.records)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.floats(0.01, 0.3),
    st.floats(0.01, 0.3),
)
def test_footprint_outline_is_the_rotated_rectangle(
    x: float, y: float, th: float, sx: float, sy: float
) -> None:
    from web.scene import footprint_segments

    seg = footprint_segments([(x, y, th), (0.0, 0.0, 0.0)], (sx, sy), 0.004)
    assert seg.shape == (8, 2, 3) and np.allclose(seg[..., 2], 0.004)
    corners = seg[:4, 0, :2]
    # Every corner is half a diagonal from the centre; consecutive corners are one side apart.
    assert np.allclose(np.hypot(*(corners - (x, y)).T), math.hypot(sx, sy) / 2.0)
    sides = np.linalg.norm(seg[:4, 1, :2] - seg[:4, 0, :2], axis=1)
    assert np.allclose(sorted(sides), sorted([sx, sx, sy, sy]))
    # The side along the slider's own x axis points along θ.
    d = seg[1, 1, :2] - seg[1, 0, :2]  # corner (-hx, hy) -> (-hx, -hy): along -y_S
    assert np.allclose(d / np.linalg.norm(d), (math.sin(th), -math.cos(th)), atol=1e-9)


def test_band_figures_state_the_spread_and_the_interval() -> None:
    from web.panels.plan import band_figures, band_spread

    push = fake_plan("apple_0", RNG).push
    assert push is not None and push.band is not None
    spread = band_spread(push.band, push.target)
    assert spread is not None and spread.runs == 12
    finals = np.array([[tr[-1].x, tr[-1].y] for tr in push.band.trajectories])
    d = np.hypot(*(finals - (push.target.x, push.target.y)).T)
    assert spread.median_m == pytest.approx(np.median(d)) and spread.worst_m == pytest.approx(
        d.max()
    )
    figs = dict(band_figures(push))
    assert figs["predicted success"] == "92% of 12 runs"
    assert figs["final poses vs target"].startswith(f"median {np.median(d) * 1e3:.1f} mm")
    band = push.band.model_copy(update={"success_interval": (0.7, 0.99)})  # a stated interval
    with_iv = dict(band_figures(push.model_copy(update={"band": band})))
    assert with_iv["predicted success"] == "92% of 12 runs (interval 70%–99%)"


# -- the simulator's truth overlay -----------------------------------------------------------------


class _TruthBus:
    """What the scene panel uses of the bus for the overlay: an inbox and one subscription."""

    def __init__(self) -> None:
        from server.bus import Inbox

        self.box = Inbox()
        self.keys: list[str] = []

    def inbox(self) -> object:
        return self.box

    def subscribe(self, keyexpr: str, inbox: object, tag: str) -> None:
        self.keys.append(keyexpr)


def test_the_truth_overlay_is_off_by_default_and_outlines_the_true_footprints() -> None:
    import viser

    from server.bus import Item
    from web.panels.scene import ScenePanel
    from web.scene import footprint_segments
    from web.state import Shared

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        sh = Shared(cfg=DashboardConfig(), api=None, server=server)  # type: ignore[arg-type]
        panel = ScenePanel(sh)
        bus = _TruthBus()
        panel.subscribe_truth(bus)
        assert bus.keys == ["pushpick/*/sim/truth"]
        truth = P.SimTruthMsg(
            cell=sh.cell,
            t_s=1.0,
            objects={
                "brick_0": P.Pose2D(x=0.10, y=-0.05, theta=0.3),
                "apple_0": P.Pose2D(x=0.0, y=0.0, theta=0.0),
            },
            sizes_m={"brick_0": [0.062, 0.082, 0.056], "apple_0": [0.098, 0.096, 0.085]},
            p_WP=[0.05, -0.05],
        )
        other = truth.model_copy(update={"cell": "elsewhere", "objects": {}})
        for msg in (truth, other):
            bus.box.put(Item("truth", P.sim_truth_key(msg.cell), P.encode(msg), None))
        panel.drain_truth()
        assert panel.truth_cb.value is False  # off by default: nothing drawn
        assert server.scene.get_handle_by_name("/truth/footprints") is None
        sh.handlers["truth"](True, None)  # the operator ticks the box
        h = server.scene.get_handle_by_name("/truth/footprints")
        assert h is not None
        want = np.concatenate(
            [
                footprint_segments([(0.0, 0.0, 0.0)], (0.098, 0.096), 0.003),
                footprint_segments([(0.10, -0.05, 0.3)], (0.062, 0.082), 0.003),
            ]
        )
        np.testing.assert_allclose(np.asarray(h.points), want, atol=1e-6)  # type: ignore[attr-defined]
        assert server.scene.get_handle_by_name("/truth/pusher") is not None
        # a newer truth moves the outline
        moved = truth.model_copy(
            update={"t_s": 1.05, "objects": {"brick_0": P.Pose2D(x=0.2, y=0.0, theta=0.0)}}
        )
        bus.box.put(Item("truth", P.sim_truth_key(sh.cell), P.encode(moved), None))
        panel.drain_truth()
        h = server.scene.get_handle_by_name("/truth/footprints")
        assert h is not None and np.asarray(h.points).shape == (4, 2, 3)  # type: ignore[attr-defined]
        sh.handlers["truth"](False, None)
        assert server.scene.get_handle_by_name("/truth/footprints") is None
        assert server.scene.get_handle_by_name("/truth/pusher") is None
    finally:
        server.stop()

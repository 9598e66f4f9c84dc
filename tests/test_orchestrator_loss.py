"""A SIGKILLed orchestrator mid-push, against a real ``pushpick up --cells 1``.

The control worker holds a lease on the orchestrator that started the push (its liveliness
token): when it lapses the worker stops the motion, so the pusher (the sim cell's truth, read
from its state) moves for at most 2 control periods after the kill. The restarted orchestrator
ends the job ``failed: orchestrator lost``, and the repaired recording keeps what was recorded
up to about a second before the kill.
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator

import pytest
from mcap.reader import make_reader

from server import protocol as P
from server.service_bench import pusher_motion_after
from tests.up_service import UpService

pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UpService]:
    # two Monte-Carlo runs besides the nominal one keep the plan short; the band is not under test
    s = UpService(tmp_path_factory.mktemp("orch-loss"), 1, env={"PUSHPICK_CONTROL_MC_RUNS": "2"})
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


def test_the_stop_bench_watches_the_authenticated_bus(svc: UpService) -> None:
    """``bench service --stops`` reads the cell's truth through ``watch_bus``: on the
    authenticated bus of ``pushpick up`` it must receive the cell's state."""
    got: list[P.CellState] = []
    with svc.watch_bus() as z:
        z.declare_subscriber(
            P.key("cell0", "cell", P.CELL_STATE),
            lambda s: got.append(P.decode(P.CellState, s.payload.to_bytes())),
        )
        deadline = time.monotonic() + 30
        while len(got) < 5:
            assert time.monotonic() < deadline, "no cell state on the authenticated bus"
            time.sleep(0.05)
    assert got[-1].cell == "cell0"


def test_a_killed_orchestrator_stops_the_push_within_two_periods(svc: UpService) -> None:
    http = svc.client()
    deadline = time.monotonic() + 120
    while (r := http.get("/scene", params={"cell": "cell0", "refresh": "true"})).status_code != 200:
        assert time.monotonic() < deadline, f"no scene estimate: {r.text}"
        time.sleep(1.0)  # the perception worker is still starting
    scene = r.json()
    brick = next(o for o in scene["objects"] if o["kind"] in ("brick", "crate"))
    x, y = brick["X_WO"]["p"][:2]
    spec = {"kind": "push", "object_id": brick["id"], "target": {"x": x + 0.10, "y": y}}
    lock = threading.Lock()
    tel: list[P.TelemetryMsg] = []
    states: list[tuple[float, P.CellState]] = []

    def on_state(s) -> None:  # noqa: ANN001
        st = P.decode(P.CellState, s.payload.to_bytes())
        with lock:
            states.append((time.monotonic(), st))

    def on_tel(s) -> None:  # noqa: ANN001
        with lock:
            tel.append(P.decode(P.TelemetryMsg, s.payload.to_bytes()))

    with svc.watch_bus() as z:
        z.declare_subscriber(P.key("cell0", "cell", P.CELL_STATE), on_state)
        z.declare_subscriber(P.key("cell0", "control", P.CONTROL_TELEMETRY), on_tel)
        r = http.post("/jobs", json={"cell": "cell0", "approval": "operator", "spec": spec})
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
        deadline = time.monotonic() + 180
        while http.get(f"/jobs/{job_id}").json()["state"] != "awaiting_approval":
            assert time.monotonic() < deadline, "the push was never planned"
            time.sleep(0.1)
        # override: the test needs the push to run whatever its band says
        r = http.post(
            f"/jobs/{job_id}/approve", json={"override": True}, headers={"X-Operator": "test"}
        )
        assert r.status_code == 200, r.text
        svc.wait_streaming(
            http, job_id, lambda: sum(1 for m in list(tel) if m.job_id == job_id), 10
        )
        # the recorder flushes every 0.5 s: kill after the push has run longer than the second
        # the recording may lose, or a fast machine kills before anything could be written
        time.sleep(1.5)
        t_kill, t_kill_wall = time.monotonic(), time.time()
        pid = svc.kill_orchestrator()
        time.sleep(2.0)
        with lock:
            got = list(states)
            mine = [m for m in tel if m.job_id == job_id]
    motion = pusher_motion_after(got, t_kill)
    period = mine[-1].t_s - mine[-2].t_s
    print(
        f"\norchestrator SIGKILL: the pusher moved in {motion['moving_periods']} periods of "
        f"{period * 1e3:.0f} ms after the kill ({motion['travel_m'] * 1e3:.2f} mm)"
    )
    assert motion["moving_periods"] <= 2, f"the pusher kept moving: {motion}"

    # the restarted orchestrator ends the job with the reason, the recording kept
    svc.wait_orchestrator_back(pid)
    http = svc.client()
    job = http.get(f"/jobs/{job_id}").json()
    assert job["state"] == "failed" and job["reason"] == "orchestrator lost", job
    r = http.get(f"/jobs/{job_id}/recording")
    assert r.status_code == 200, r.text
    reader = make_reader(io.BytesIO(r.content))
    logged = [m.log_time / 1e9 for _, _, m in reader.iter_messages(topics=["/control/telemetry"])]
    assert logged and max(logged) >= t_kill_wall - 1.0, (
        f"the recording ends {t_kill_wall - max(logged, default=0):.2f} s before the kill"
    )
    http.close()

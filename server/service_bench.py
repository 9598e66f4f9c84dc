"""``pushpick bench service``: the whole service measured from the outside, as an operator's
script would see it — start ``pushpick up`` on free loopback ports, run a pick and a push with
``auto`` approval through the REST API, read their events, recordings and metrics, stop it.

With ``--stops`` it also stops three pushes mid-way — an e-stop (``POST /estop``), a SIGKILLed
control worker, a SIGKILLed orchestrator — and measures each stop as motion on the cell's truth:
the sim cell's ``cell/state`` pusher position (the plant's own), read over the bus, from the
moment the stop was confirmed (e-stop: the REST answer, which comes after the cell latched) or
the process was killed: how far the pusher went, in how many control periods it moved, and when
it last moved.

Everything is measured in one run and reported as one JSON object (wall-clock seconds).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

TERMINAL = {"succeeded", "failed", "cancelled", "rejected", "estopped"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def poll(pred: Callable[[], Any], failure: str, timeout_s: float, every_s: float = 0.05) -> Any:
    """``pred()``'s first truthy value, asked every ``every_s``; RuntimeError(``failure``) after
    ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not (got := pred()):
        if time.monotonic() > deadline:
            raise RuntimeError(failure)
        time.sleep(every_s)
    return got


def push_spec(scene: dict[str, Any], length_m: float = 0.02) -> dict[str, Any]:
    """A short push of the first brick along one of its face normals.

    The face normal that keeps the pusher's start point and the target farthest from the other
    objects (so the planner does not refuse it for a collision). Along a normal, because a single
    point pusher cannot translate a brick obliquely (the contact force must stay in the friction
    cone through the centre): an oblique target is reached only by turning, and the outcome band
    flags it (too few runs reach the target).
    """
    objs = scene["objects"]
    brick = next((o for o in objs if o["kind"] in ("brick", "crate")), objs[0])
    bx, by = brick["X_WO"]["p"][:2]
    w, x, y, z = brick["X_WO"]["q_wxyz"]
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    others = [o["X_WO"]["p"][:2] for o in objs if o["id"] != brick["id"]]

    def clearance(a: float) -> float:
        dx, dy = math.cos(a), math.sin(a)
        pts = [(bx - 0.09 * dx, by - 0.09 * dy), (bx + length_m * dx, by + length_m * dy)]
        return min((math.dist(p, q) for p in pts for q in others), default=1.0)

    a = max((yaw + k * math.pi / 2 for k in range(4)), key=clearance)
    target = {"x": bx + length_m * math.cos(a), "y": by + length_m * math.sin(a)}
    return {"kind": "push", "object_id": brick["id"], "target": target}


@contextmanager
def running_up(
    cells: int = 1,
    timeout_s: float = 600.0,
    dashboard: bool = False,
    env: dict[str, str] | None = None,
) -> Iterator[tuple[dict[str, Any], str, Path]]:
    """``pushpick up`` on free loopback ports with a temporary data dir, until the block ends:
    (its ready JSON, the router's endpoint, the temporary dir). Its environment is this one's
    without ``PUSHPICK_*`` variables, plus ``env``. Stopped with SIGTERM after;
    ``ready["stop_s"]`` and ``ready["stop_rc"]`` are set then."""
    tmp = Path(tempfile.mkdtemp(prefix="pushpick-bench-"))
    exe = str(Path(sys.executable).parent / "pushpick")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PUSHPICK_")} | (env or {})
    router = f"tcp/127.0.0.1:{_free_port()}"
    argv = [exe, "up", "--json", "--cells", str(cells), "--port", str(_free_port())]  # fmt: skip
    argv += ["--router", router, "--data-dir", str(tmp / "data")]
    argv += ["--dashboard-port", str(_free_port())] if dashboard else ["--no-dashboard"]
    t0 = time.monotonic()
    with open(tmp / "up.log", "wb") as log:
        proc = subprocess.Popen(argv, cwd=tmp, stdout=subprocess.PIPE, stderr=log, env=env)
        ready: dict[str, Any] = {}
        try:
            box: list[bytes] = []
            stdout = proc.stdout
            assert stdout is not None  # Popen(stdout=PIPE)
            reader = threading.Thread(target=lambda: box.append(stdout.readline()), daemon=True)
            reader.start()
            reader.join(timeout_s)
            if not box or not box[0].strip():
                raise RuntimeError(f"pushpick up did not become ready (log: {tmp / 'up.log'})")
            ready = json.loads(box[0])
            ready["ready_s"] = round(time.monotonic() - t0, 2)
            ready["pid"] = proc.pid  # the launcher: its descendants are the whole service
            yield ready, router, tmp
        finally:
            t1 = time.monotonic()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    proc.kill()
            ready["stop_s"] = round(time.monotonic() - t1, 2)
            ready["stop_rc"] = proc.returncode


def run(
    cells: int = 1, push_length_m: float = 0.03, timeout_s: float = 600.0, stops: bool = False
) -> dict[str, Any]:
    """Start ``pushpick up``, run a pick and a push through the REST API (and, with ``stops``,
    the three stops), stop it; the figures."""
    import httpx
    from mcap.reader import make_reader

    with running_up(cells, timeout_s) as (ready, router, tmp):
        out: dict[str, Any] = {"cells": cells, "ready_s": ready["ready_s"]}
        c = httpx.Client(
            base_url=ready["api_url"], headers={"X-API-Key": ready["api_key"]}, timeout=120.0
        )
        scene = _scene(c, timeout_s)
        jobs = {"pick": {"kind": "pick", "target": "auto"}, "push": push_spec(scene, push_length_m)}
        for name, spec in jobs.items():
            out[name] = _job(c, spec, Path(ready["data_dir"]), make_reader, timeout_s, ready["pid"])
        if stops:
            out["stops"] = _stops(c, ready, router, tmp / "data" / "up.json", timeout_s)
        metrics = c.get("/metrics").text
        out["metrics_lines"] = sum(
            1 for line in metrics.splitlines() if line.startswith("pushpick_")
        )
        c.close()
    out["stop_s"] = ready["stop_s"]
    out["stop_rc"] = ready["stop_rc"]
    out["log"] = str(tmp / "up.log")
    return out


def service_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) used so far by the process ``pid`` and every live
    descendant (workers, the cell and its renderer)."""
    import psutil

    total = 0.0
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return total
    for p in procs:
        try:
            t = p.cpu_times()
        except psutil.Error:
            continue  # ended meanwhile
        total += t.user + t.system
    return total


def _job(
    c: Any,
    spec: dict[str, Any],
    data_dir: Path,
    make_reader: Any,
    timeout_s: float,
    service_pid: int | None = None,
) -> dict[str, Any]:
    job = c.post("/jobs", json={"cell": "cell0", "approval": "auto", "spec": spec}).json()
    deadline = time.monotonic() + timeout_s
    overridden: list[str] = []
    cpu: dict[str, float] = {}  # the service's CPU seconds when execution began and ended
    while job["state"] not in TERMINAL and time.monotonic() < deadline:
        time.sleep(0.2)
        job = c.get(f"/jobs/{job['id']}").json()
        if service_pid is not None and job["state"] == "executing" and "start" not in cpu:
            cpu["start"] = service_cpu_s(service_pid)
    if service_pid is not None and "start" in cpu:
        cpu["end"] = service_cpu_s(service_pid)
        if job["state"] == "awaiting_approval":  # an auto job waits only for a flagged plan
            r = _approve(c, job["id"])
            if r.status_code == 200:
                overridden.append((job.get("plan") or {}).get("flag_reason", "flagged"))
    with c.stream("GET", f"/jobs/{job['id']}/events", params={"follow": "false"}) as r:
        events = [json.loads(line[5:]) for line in r.iter_lines() if line.startswith("data:")]
    t0 = events[0]["ts"] if events else 0.0
    res: dict[str, Any] = {
        "spec": spec,
        "state": job["state"],
        "reason": job["reason"],
        "wall_s": round((job["ended_at"] or time.time()) - job["created_at"], 2),
        "events": [[e["state"], round(e["ts"] - t0, 2)] for e in events],
        "flagged_plans_overridden": overridden,
    }
    rec = data_dir / "recordings" / f"{job['id']}.mcap"
    if rec.is_file():
        with open(rec, "rb") as f:
            topics = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
        with open(rec, "rb") as f:
            tel = [
                json.loads(m.data)
                for _, _, m in make_reader(f).iter_messages(topics=["/control/telemetry"])
            ]
        solve = [t["solve_ms"] for t in tel]
        res["recording"] = {"bytes": rec.stat().st_size, "messages": dict(topics)}
        speed = execution_speed(tel, events, cpu)
        if speed:
            res["execution"] = speed
        if solve:
            res["mpc_solve_ms"] = {
                "periods": len(solve),
                "median": float(np.median(solve)),
                "p95": float(np.percentile(solve, 95)),
            }
    return res


def execution_speed(
    telemetry: list[dict[str, Any]], events: list[dict[str, Any]], cpu: dict[str, float]
) -> dict[str, Any]:
    """How fast a push job executed: simulated seconds (the cell clock of its telemetry, one
    period added for the last) per wall second of its ``executing`` state (the job's events), and
    per CPU second the whole service used meanwhile (``cpu``: start/end snapshots); {} when the
    job has no telemetry or never executed."""
    ts = sorted(float(t["t_s"]) for t in telemetry)
    states = [(e["state"], float(e["ts"])) for e in events]
    began = next((ts_ for st, ts_ in states if st == "executing"), None)
    ended = next(
        (ts_ for st, ts_ in states if began is not None and ts_ >= began and st in TERMINAL), None
    )
    if len(ts) < 2 or began is None or ended is None or ended <= began:
        return {}
    period = float(np.median(np.diff(ts)))
    sim_s = ts[-1] - ts[0] + period
    out: dict[str, Any] = {
        "periods": len(ts),
        "sim_s": sim_s,
        "wall_s": ended - began,
        "real_time_factor": sim_s / (ended - began),
    }
    if "start" in cpu and "end" in cpu and cpu["end"] > cpu["start"]:
        out["service_cpu_s"] = cpu["end"] - cpu["start"]
        out["real_time_factor_cpu"] = sim_s / out["service_cpu_s"]
    return out


def _scene(c: Any, timeout_s: float) -> dict[str, Any]:
    """A fresh scene estimate of cell0 (the perception worker may still be starting)."""
    deadline = time.monotonic() + timeout_s
    while (r := c.get("/scene", params={"cell": "cell0", "refresh": "true"})).status_code != 200:
        if time.monotonic() > deadline:
            raise RuntimeError(f"no scene estimate of cell0: {r.text}")
        time.sleep(1.0)
    return dict(r.json())


def _approve(c: Any, job_id: str) -> Any:
    """Approve the waiting plan, overriding a flag (the bench names itself as the operator)."""
    return c.post(
        f"/jobs/{job_id}/approve", json={"override": True}, headers={"X-Operator": "bench"}
    )


def pusher_motion_after(
    states: list[tuple[float, Any]],
    t_stop: float,
    moved_m: float = 1e-6,
    latched: bool = False,
) -> dict[str, Any]:
    """How the pusher moved after ``t_stop`` (monotonic): ``states`` are (arrival time,
    ``CellState``) of one cell. The reference is the last state that arrived before ``t_stop``,
    or with ``latched`` the cell's first state that reports the e-stop latch (what a confirmed
    latch promises: nothing moves after it; the watcher may receive that state after the REST
    confirmation). A period counts as moving when the tip went more than ``moved_m`` along the
    table (a retract lifts it off the table: not counted). Returns travel_m (farthest from the
    reference), moving_periods and last_moved_s (arrival of the last moving state after
    ``t_stop``)."""
    by_seq = sorted({st.seq: (t, st) for t, st in states}.values(), key=lambda v: v[1].seq)
    if latched:
        before = [st for _, st in by_seq if st.estopped][:1]
    else:
        before = [st for t, st in by_seq if t < t_stop]
    if not before:
        raise ValueError("no latched cell state" if latched else "no cell state before the stop")
    ref = before[-1]
    after = [(t, st) for t, st in by_seq if st.seq > ref.seq and st.p_WP[2] == ref.p_WP[2]]
    moving, travel, last = 0, 0.0, 0.0
    prev = ref
    for t, st in after:
        if math.dist(prev.p_WP[:2], st.p_WP[:2]) > moved_m:
            moving += 1
            last = t - t_stop
        travel = max(travel, math.dist(ref.p_WP[:2], st.p_WP[:2]))
        prev = st
    return {"travel_m": travel, "moving_periods": moving, "last_moved_s": round(last, 3)}


def watch_bus(data_dir: Path, router: str) -> Any:
    """A Zenoh session on the bus of the `pushpick up` whose data dir is ``data_dir``, joined
    through ``router`` as the dashboard role (it may read the cells' state and the telemetry).

    That bus is authenticated: a session without credentials is refused and sees nothing."""
    import zenoh

    from server.bus import zenoh_config
    from server.bus_security import role_bus_config

    return zenoh.open(zenoh_config(role_bus_config(data_dir, "dashboard", [router])))


def _stops(
    c: Any, ready: dict[str, Any], router: str, up_json: Path, timeout_s: float
) -> dict[str, Any]:
    """Stop three pushes on cell0 (e-stop, control worker killed, orchestrator killed); each
    stop's motion on the cell's truth (``pusher_motion_after``)."""
    import httpx

    from server import protocol as P

    lock = threading.Lock()
    states: list[tuple[float, Any]] = []
    tel: list[Any] = []

    def on_state(smp: Any) -> None:
        st = P.decode(P.CellState, smp.payload.to_bytes())
        with lock:
            states.append((time.monotonic(), st))

    def on_tel(smp: Any) -> None:
        m = P.decode(P.TelemetryMsg, smp.payload.to_bytes())
        with lock:
            tel.append(m)

    def pid(child: str) -> int:
        return int(json.loads(up_json.read_text())["children"][child]["pid"])

    def wait(pred: Any, what: str, limit_s: float = timeout_s) -> Any:
        return poll(pred, f"bench service --stops: {what} (log: {up_json.parent})", limit_s)

    def healthy() -> bool:
        try:
            return httpx.get(f"{ready['api_url']}/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    out: dict[str, Any] = {}
    with watch_bus(Path(ready["data_dir"]), router) as z:
        z.declare_subscriber(P.key("cell0", "cell", P.CELL_STATE), on_state)
        z.declare_subscriber(P.key("cell0", "control", P.CONTROL_TELEMETRY), on_tel)
        for stop in ("estop", "control_worker_lost", "orchestrator_lost"):
            wait(lambda: any(w["cell"] == "cell0" and w["role"] == "control"
                             for w in c.get("/workers").json()), "no control worker")  # fmt: skip
            spec = push_spec(_scene(c, timeout_s), 0.10)
            job = c.post("/jobs", json={"cell": "cell0", "approval": "operator", "spec": spec})
            job_id = job.json()["id"]
            wait(lambda j=job_id: c.get(f"/jobs/{j}").json()["state"] == "awaiting_approval",
                 "the push was not planned")  # fmt: skip
            _approve(c, job_id)
            wait(lambda j=job_id: sum(1 for m in list(tel) if m.job_id == j) >= 10,
                 "the push did not run", 60.0)  # fmt: skip
            t0 = time.monotonic()
            res: dict[str, Any] = {}
            if stop == "estop":
                r = c.post("/estop", json={"cell": "cell0", "source": "bench"})
                t_stop = time.monotonic()
                res["confirmed_after_s"] = round(t_stop - t0, 3)
                res["confirmed"] = bool(r.json().get("all_confirmed"))
            else:
                child = "control@cell0" if stop == "control_worker_lost" else "orchestrator"
                old = pid(child)
                os.kill(old, signal.SIGKILL)
                t_stop = t0
            time.sleep(1.5)
            with lock:
                res.update(pusher_motion_after(list(states), t_stop, latched=stop == "estop"))
                mine = [m for m in tel if m.job_id == job_id]
            res["period_s"] = round(mine[-1].t_s - mine[-2].t_s, 4) if len(mine) > 1 else None
            if stop == "estop":
                c.post("/estop/release", json={"cell": "cell0", "source": "bench"})
            else:
                wait(lambda child=child, old=old: pid(child) != old, f"{child} did not restart")
                wait(healthy, "the orchestrator did not come back")
            end = wait(
                lambda i=job_id: (j := c.get(f"/jobs/{i}").json())["state"] in TERMINAL and j,
                "the stopped job did not end",
            )
            res["job"] = f"{end['state']}: {end['reason']}"
            out[stop] = res
    return out

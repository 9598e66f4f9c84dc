"""``pushpick bench service``: the whole service measured from the outside, as an operator's
script would see it — start ``pushpick up`` on free loopback ports, run a pick and a push with
``auto`` approval through the REST API, read their events, recordings and metrics, stop it.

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
from pathlib import Path
from typing import Any

import numpy as np

TERMINAL = {"succeeded", "failed", "cancelled", "rejected", "estopped"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def push_spec(scene: dict[str, Any], length_m: float = 0.02) -> dict[str, Any]:
    """A short push of the first brick.

    In the direction that keeps the pusher's start point and the target farthest from the other
    objects (so the planner does not refuse it for a collision).
    """
    objs = scene["objects"]
    brick = next((o for o in objs if o["kind"] in ("brick", "crate")), objs[0])
    bx, by = brick["X_WO"]["p"][:2]
    others = [o["X_WO"]["p"][:2] for o in objs if o["id"] != brick["id"]]

    def clearance(a: float) -> float:
        dx, dy = math.cos(a), math.sin(a)
        pts = [(bx - 0.09 * dx, by - 0.09 * dy), (bx + length_m * dx, by + length_m * dy)]
        return min((math.dist(p, q) for p in pts for q in others), default=1.0)

    a = max((k * math.pi / 8 for k in range(16)), key=clearance)
    target = {"x": bx + length_m * math.cos(a), "y": by + length_m * math.sin(a)}
    return {"kind": "push", "object_id": brick["id"], "target": target}


def run(cells: int = 1, push_length_m: float = 0.03, timeout_s: float = 600.0) -> dict[str, Any]:
    """Start ``pushpick up``, run a pick and a push through the REST API, stop it; the figures."""
    import httpx
    from mcap.reader import make_reader

    tmp = Path(tempfile.mkdtemp(prefix="pushpick-bench-"))
    exe = str(Path(sys.executable).parent / "pushpick")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PUSHPICK_")}
    argv = [
        exe,
        "up",
        "--json",
        "--no-dashboard",
        "--cells",
        str(cells),
        "--port",
        str(_free_port()),
        "--router",
        f"tcp/127.0.0.1:{_free_port()}",
        "--data-dir",
        str(tmp / "data"),
    ]
    t0 = time.monotonic()
    with open(tmp / "up.log", "wb") as log:
        proc = subprocess.Popen(argv, cwd=tmp, stdout=subprocess.PIPE, stderr=log, env=env)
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
            out: dict[str, Any] = {"cells": cells, "ready_s": round(time.monotonic() - t0, 2)}
            c = httpx.Client(
                base_url=ready["api_url"], headers={"X-API-Key": ready["api_key"]}, timeout=120.0
            )
            scene = c.get("/scene", params={"cell": "cell0", "refresh": "true"}).json()
            jobs = {
                "pick": {"kind": "pick", "target": "auto"},
                "push": push_spec(scene, push_length_m),
            }
            for name, spec in jobs.items():
                out[name] = _job(c, spec, Path(ready["data_dir"]), make_reader, timeout_s)
            metrics = c.get("/metrics").text
            out["metrics_lines"] = sum(
                1 for line in metrics.splitlines() if line.startswith("pushpick_")
            )
            c.close()
        finally:
            t1 = time.monotonic()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    proc.kill()
            stop_s = time.monotonic() - t1
    out["stop_s"] = round(stop_s, 2)
    out["stop_rc"] = proc.returncode
    out["log"] = str(tmp / "up.log")
    return out


def _job(
    c: Any, spec: dict[str, Any], data_dir: Path, make_reader: Any, timeout_s: float
) -> dict[str, Any]:
    job = c.post("/jobs", json={"cell": "cell0", "approval": "auto", "spec": spec}).json()
    deadline = time.monotonic() + timeout_s
    while job["state"] not in TERMINAL and time.monotonic() < deadline:
        time.sleep(0.2)
        job = c.get(f"/jobs/{job['id']}").json()
    with c.stream("GET", f"/jobs/{job['id']}/events", params={"follow": "false"}) as r:
        events = [json.loads(line[5:]) for line in r.iter_lines() if line.startswith("data:")]
    t0 = events[0]["ts"] if events else 0.0
    res: dict[str, Any] = {
        "spec": spec,
        "state": job["state"],
        "reason": job["reason"],
        "wall_s": round((job["ended_at"] or time.time()) - job["created_at"], 2),
        "events": [[e["state"], round(e["ts"] - t0, 2)] for e in events],
    }
    rec = data_dir / "recordings" / f"{job['id']}.mcap"
    if rec.is_file():
        with open(rec, "rb") as f:
            topics = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
        with open(rec, "rb") as f:
            solve = [
                json.loads(m.data)["solve_ms"]
                for _, _, m in make_reader(f).iter_messages(topics=["/control/telemetry"])
            ]
        res["recording"] = {"bytes": rec.stat().st_size, "messages": dict(topics)}
        if solve:
            res["mpc_solve_ms"] = {
                "periods": len(solve),
                "median": float(np.median(solve)),
                "p95": float(np.percentile(solve, 95)),
            }
    return res

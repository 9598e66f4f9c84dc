"""``pushpick up`` with ``[cells] physics = "mujoco"``: a push job runs through the whole service
with the sim cell's pushed brick in MuJoCo (the wiring to the driver: test_api_config)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from server.service_bench import push_spec
from tests.test_up import TERMINAL, events, submit, wait_state
from tests.up_service import UpService

pytestmark = pytest.mark.timeout(900)


def test_a_push_job_runs_on_the_mujoco_cell(tmp_path: Path) -> None:
    svc = UpService(
        tmp_path,
        1,
        env={"PUSHPICK_CELLS_PHYSICS": "mujoco", "PUSHPICK_DASHBOARD_ENABLED": "false"},
    )
    try:
        svc.wait_ready()
        with svc.client() as c:
            deadline = time.monotonic() + 300.0
            while True:  # the first estimates after start-up can outlast the query timeout
                r = c.get("/scene", params={"cell": "cell0", "refresh": "true"})
                if r.status_code == 200 or time.monotonic() > deadline:
                    break
            assert r.status_code == 200, r.text
            # the band may flag the plan (not under test here): approve with an override
            job = submit(c, "cell0", push_spec(r.json()), approval="operator")
            wait_state(c, job["id"], {"awaiting_approval"}, timeout_s=300)
            r = c.post(
                f"/jobs/{job['id']}/approve", json={"override": True}, headers={"X-Operator": "t"}
            )
            assert r.status_code == 200, r.text
            done = wait_state(c, job["id"], TERMINAL, timeout_s=400)
            states = [e["state"] for e in events(c, job["id"])]
        # the push executed on the MuJoCo cell and ended with a reason (its success is the
        # pick-scenes figure's business, measured in-process)
        assert "executing" in states, (done["state"], done["reason"])
        assert done["state"] in TERMINAL and (done["state"] == "succeeded" or done["reason"])
    finally:
        svc.stop()

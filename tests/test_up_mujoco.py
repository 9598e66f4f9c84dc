"""``pushpick up`` with ``[cells] physics = "mujoco"``: a push job runs through the whole service
with the sim cell's pushed brick in MuJoCo (the wiring to the driver: test_api_config)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.test_up import TERMINAL, push_with_override
from tests.up_service import UpService

pytestmark = pytest.mark.timeout(900)


def test_a_push_job_runs_on_the_mujoco_cell(tmp_path: Path) -> None:
    svc = UpService(
        tmp_path,
        1,
        # two Monte-Carlo runs besides the nominal one keep the plan short: the push is approved
        # with an override, the band is not under test
        env={
            "PUSHPICK_CELLS_PHYSICS": "mujoco",
            "PUSHPICK_DASHBOARD_ENABLED": "false",
            "PUSHPICK_CONTROL_MC_RUNS": "2",
        },
    )
    try:
        svc.wait_ready()
        with svc.client() as c:
            done, states = push_with_override(c, "cell0")
        # the push executed on the MuJoCo cell and ended with a reason (its success is the
        # pick-scenes figure's business, measured in-process)
        assert "executing" in states, (done["state"], done["reason"])
        assert done["state"] in TERMINAL and (done["state"] == "succeeded" or done["reason"])
    finally:
        svc.stop()

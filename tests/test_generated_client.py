"""A client generated from the running app's /openapi.json (openapi-python-client) works end to end
with the operation names the API gives (submit_job, get_job, ...), not FastAPI's defaults."""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from test_api_fakes import FakeBackend
from test_schemathesis import ServerThread

from server.app import create_app
from server.config import load_config

KEY = "generated-client-key"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    tmp = tmp_path_factory.mktemp("genclient")
    cfg = load_config(env={}, overrides={"orchestrator.data_dir": str(tmp)})
    with ServerThread(
        create_app(cfg, FakeBackend(cells=("cell0",), periods=3, period_s=0.001), api_key=KEY)
    ) as s:
        yield s


def test_generated_client_submits_and_gets_a_job(server: ServerThread, tmp_path: Path) -> None:
    spec = tmp_path / "openapi.json"
    spec.write_bytes(httpx.get(f"{server.url}/openapi.json", headers={"X-API-Key": KEY}).content)
    gen = shutil.which("openapi-python-client", path=os.path.dirname(sys.executable))
    assert gen is not None, "openapi-python-client is a dev dependency"
    out = subprocess.run(
        [gen, "generate", "--path", str(spec), "--output-path", str(tmp_path / "ppclient")]
        + ["--meta", "none"],
        capture_output=True,
        text=True,
        timeout=300,
        # its post-generation hook runs ruff, which lives beside the interpreter
        env={**os.environ, "PATH": f"{os.path.dirname(sys.executable)}:{os.environ['PATH']}"},
    )
    assert out.returncode == 0, out.stderr
    assert "Warning" not in out.stdout + out.stderr, out.stdout + out.stderr
    sys.path.insert(0, str(tmp_path))
    try:
        got = _use_the_client(tmp_path / "ppclient", server.url)
    finally:
        sys.path.remove(str(tmp_path))
        for name in [m for m in sys.modules if m == "ppclient" or m.startswith("ppclient.")]:
            del sys.modules[name]
    assert got.state.value == "succeeded", got.reason


def _wait(get_job, client, job_id: str, states: set[str]):  # noqa: ANN001, ANN202
    deadline = time.monotonic() + 30
    while True:
        got = get_job.sync(job_id=job_id, client=client)
        if got.state.value in states:
            return got
        assert time.monotonic() < deadline, got.state
        time.sleep(0.05)


def _use_the_client(pkg: Path, url: str):  # noqa: ANN202
    assert {"submit_job", "get_job", "list_jobs", "cancel_job", "approve_job"} <= {
        p.stem for p in (pkg / "api" / "jobs").glob("*.py")
    }
    pc = importlib.import_module("ppclient")
    models = importlib.import_module("ppclient.models")
    submit_job = importlib.import_module("ppclient.api.jobs.submit_job")
    get_job = importlib.import_module("ppclient.api.jobs.get_job")
    approve_job = importlib.import_module("ppclient.api.jobs.approve_job")
    list_jobs = importlib.import_module("ppclient.api.jobs.list_jobs")
    # The API-key security scheme: the generated client sends the token in X-API-Key.
    client = pc.AuthenticatedClient(
        base_url=url, token=KEY, prefix="", auth_header_name="X-API-Key"
    )
    body = models.JobRequest(
        spec=models.PushJobSpec(object_id="brick_0", target=models.PushTarget(x=0.5, y=0.05))
    )
    r = submit_job.sync_detailed(client=client, body=body)
    assert r.status_code == 201, r.content
    job = r.parsed
    assert isinstance(job, models.JobView) and job.kind.value == "push"
    _wait(get_job, client, job.id, {"awaiting_approval"})
    approved = approve_job.sync(job_id=job.id, client=client, x_operator="generated-client")
    assert isinstance(approved, models.JobView), approved
    got = _wait(get_job, client, job.id, {"succeeded", "failed", "cancelled", "rejected"})
    assert job.id in [j.id for j in list_jobs.sync(client=client)]
    return got

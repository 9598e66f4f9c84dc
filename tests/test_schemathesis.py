"""Property-based API testing: schemathesis drives every operation of the OpenAPI schema against a
real uvicorn server (fake world behind it) with the API key; it must find no 5xx, no undocumented
status code, no response that contradicts its schema."""

from __future__ import annotations

import itertools
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import schemathesis
import uvicorn
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import missing_required_header, negative_data_rejection
from test_api_fakes import FakeBackend

from server.app import create_app
from server.config import load_config

KEY = "schemathesis-key"


class ServerThread:
    """uvicorn on a socket bound to 127.0.0.1:0, in a thread (the app's lifespan runs)."""

    def __init__(self, app) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True
        )

    def __enter__(self) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "uvicorn did not start"
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(20)
        self.sock.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    tmp: Path = tmp_path_factory.mktemp("schemathesis")
    cfg = load_config(env={}, overrides={"orchestrator.data_dir": str(tmp)})
    with ServerThread(
        create_app(cfg, FakeBackend(cells=("cell0",), periods=2, period_s=0.001), api_key=KEY)
    ) as s:
        yield s


def _checker(op, mode: GenerationMode, url: str, counter: itertools.count):
    # Negative cases: the server may ignore what HTTP lets it ignore (an unknown query
    # parameter, a header it does not need); what must hold is no 5xx and only documented
    # statuses, content types and bodies.
    excluded = (
        [negative_data_rejection, missing_required_header]
        if mode == GenerationMode.NEGATIVE
        else []
    )

    @given(case=op.as_strategy(generation_mode=mode))
    @settings(
        max_examples=25,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
        derandomize=True,
    )
    def check(case) -> None:
        if case.headers and "Idempotency-Key" in case.headers:
            # A key generated twice with two bodies is a (correct, documented) 422 that
            # depends on history; keep keys unique so every case is judged on its own.
            case.headers["Idempotency-Key"] = f"{case.headers['Idempotency-Key']}-{next(counter)}"
        case.call_and_validate(
            base_url=url, headers={"X-API-Key": KEY}, timeout=30, excluded_checks=excluded
        )

    return check


def test_api_conforms(server: ServerThread) -> None:
    # schemathesis' pytest plugin (from_fixture) does not run under pytest 9 yet; drive its
    # hypothesis strategies directly, one operation and generation mode after the other.
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json", headers={"X-API-Key": KEY})
    failures: list[str] = []
    n_ops = 0
    counter = itertools.count()
    for result, mode in itertools.product(schema.get_all_operations(), GenerationMode):
        op = result.ok()
        n_ops += mode == GenerationMode.POSITIVE
        try:
            _checker(op, mode, server.url, counter)()
        except Unsatisfiable:
            assert mode == GenerationMode.NEGATIVE, op.label  # nothing to break in a bare GET
        except Exception as exc:  # noqa: BLE001 - collect every operation's failure, then report
            failures.append(f"{op.label} ({mode.value}): {exc}")
    assert n_ops >= 14
    assert not failures, "\n\n".join(failures)


def test_schema_declares_the_error_statuses(server: ServerThread) -> None:
    doc = httpx.get(f"{server.url}/openapi.json", headers={"X-API-Key": KEY}).json()
    ops = {(m, p): op for p, item in doc["paths"].items() for m, op in item.items()}
    for (m, p), op in ops.items():
        codes = set(op["responses"])
        if p != "/healthz":
            assert "401" in codes, (m, p)
        if "{job_id}" in p:
            assert "404" in codes, (m, p)
    for action in ("approve", "reject", "cancel"):
        assert "409" in ops[("post", f"/jobs/{{job_id}}/{action}")]["responses"]
    assert {"201", "200", "409", "422"} <= set(ops[("post", "/jobs")]["responses"])
    assert doc["components"]["securitySchemes"]["APIKeyHeader"]["name"] == "X-API-Key"


def _number_paths(node: object, path: tuple = ()) -> list[tuple]:
    """Paths to every number (not bool) in a JSON body."""
    if isinstance(node, bool):
        return []
    if isinstance(node, int | float):
        return [path]
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in _number_paths(v, (*path, k))]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in _number_paths(v, (*path, i))]
    return []


def test_non_finite_numbers_in_generated_bodies_are_422(server: ServerThread) -> None:
    """schemathesis' valid bodies of every operation with a body, one number made NaN or ±inf:
    always 422 (it was a 500 and a stored job that broke the job list)."""
    import json

    from hypothesis import strategies as st

    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json", headers={"X-API-Key": KEY})
    tried = 0
    for result in schema.get_all_operations():
        op = result.ok()
        if op.method.upper() != "POST" or op.path in ("/estop", "/estop/release"):
            continue  # the e-stop bodies have no number field

        @given(case=op.as_strategy(generation_mode=GenerationMode.POSITIVE), data=st.data())
        @settings(
            max_examples=15,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
            derandomize=True,
        )
        def check(case, data) -> None:
            nonlocal tried
            body = case.body
            paths = _number_paths(body)
            if not isinstance(body, dict) or not paths:
                return
            where = data.draw(st.sampled_from(paths))
            bad = data.draw(st.sampled_from([float("nan"), float("inf"), float("-inf")]))
            node = body
            for k in where[:-1]:
                node = node[k]
            node[where[-1]] = bad
            r = httpx.post(
                server.url + case.path.replace("{job_id}", "0" * 16),
                content=json.dumps(body),  # NaN / Infinity literals, as a careless client sends
                headers={"X-API-Key": KEY, "Content-Type": "application/json"},
                timeout=30,
            )
            assert r.status_code == 422, (where, bad, r.status_code, r.text[:200])
            tried += 1

        check()
    assert tried >= 5

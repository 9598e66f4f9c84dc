"""A job's MCAP recording, read back with the ``mcap`` reader: every message validates against its
channel's JSON Schema (the real schema of its pydantic model, not ``{"type": "object"}``), and
the job's whole event log is there, from ``queued`` to the end, with each operator decision."""

from __future__ import annotations

import io
import json
from pathlib import Path

import jsonschema
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from test_api import PUSH, TERMINAL, submit, wait_state
from test_api_fakes import FakeBackend, make_client


def _recording(c: TestClient, job_id: str) -> tuple[dict[str, dict], list[tuple[str, dict]]]:
    r = c.get(f"/jobs/{job_id}/recording")
    assert r.status_code == 200
    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    assert summary is not None
    schemas = {
        ch.topic: json.loads(summary.schemas[ch.schema_id].data) for ch in summary.channels.values()
    }
    msgs = [(ch.topic, json.loads(m.data)) for _, ch, m in reader.iter_messages()]
    return schemas, msgs


def test_every_recorded_message_validates_against_its_channel_schema(tmp_path: Path) -> None:
    world = FakeBackend(cells=("cell0",), periods=4, period_s=0.002)
    with make_client(tmp_path, world) as c:
        job = submit(c, PUSH, approval="operator")
        wait_state(c, job["id"], {"awaiting_approval"})
        r = c.post(f"/jobs/{job['id']}/approve", headers={"X-Operator": "alice"})
        assert r.status_code == 200
        assert wait_state(c, job["id"], TERMINAL)["state"] == "succeeded"
        schemas, msgs = _recording(c, job["id"])
        rejected = submit(c, PUSH, approval="operator")
        wait_state(c, rejected["id"], {"awaiting_approval"})
        assert c.post(f"/jobs/{rejected['id']}/reject", headers={"X-Operator": "bob"}).is_success
        assert wait_state(c, rejected["id"], TERMINAL)["state"] == "rejected"
        schemas_r, msgs_r = _recording(c, rejected["id"])
    expected = {"/job/request", "/job/events", "/cell/cmd", "/control/telemetry"}
    assert expected <= set(schemas)
    for topic, schema in {**schemas, **schemas_r}.items():
        # a real model schema: named properties, not the bare {"type": "object"}
        assert schema.get("properties"), (topic, schema)
        jsonschema.Draft202012Validator.check_schema(schema)
    assert schemas["/job/request"]["title"] == "JobRequest"
    assert schemas["/cell/cmd"]["title"] == "CellCommand"
    assert schemas["/control/telemetry"]["title"] == "TelemetryMsg"
    assert schemas["/job/events"]["title"] == "JobEvent"
    n = 0
    for topic, data in msgs + msgs_r:
        sch = schemas.get(topic) or schemas_r[topic]
        jsonschema.validate(data, sch, cls=jsonschema.Draft202012Validator)
        n += 1
    assert n == len(msgs) + len(msgs_r) and n > 10
    assert not any(t.endswith("/invalid") for t, _ in msgs)

    events = [d for t, d in msgs if t == "/job/events"]
    # every stored event, each once (an operator's event is written by the API thread, so it
    # may land next to the job thread's in either order)
    assert sorted(e["seq"] for e in events) == list(range(1, len(events) + 1))
    assert events[0]["state"] == "queued"
    decisions = [e for e in events if e["data"].get("action") == "approve"]
    assert len(decisions) == 1 and decisions[0]["data"]["operator"] == "alice"
    assert events[-1]["state"] == "succeeded"
    ev_r = [d for t, d in msgs_r if t == "/job/events"]
    assert sorted(e["seq"] for e in ev_r) == list(range(1, len(ev_r) + 1))
    assert ev_r[0]["state"] == "queued"
    assert [e["data"]["operator"] for e in ev_r if e["data"].get("action") == "reject"] == ["bob"]
    assert ev_r[-1]["state"] == "rejected"

"""The wire contract: keys, liveliness layout, encodings, schema versions."""

from __future__ import annotations

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server import protocol as p


def test_keys_and_liveliness_layout() -> None:
    assert p.key("cell0", "cell", p.CELL_STATE) == "pushpick/cell0/cell/state"
    assert p.key("c1", "cell", p.CELL_ESTOP_RELEASE) == "pushpick/c1/cell/estop/release"
    assert p.estop_key("c1") == "pushpick/c1/estop" and p.ESTOP_ALL == "pushpick/all/estop"
    assert p.alive_selector("c1", "control") == "pushpick/alive/c1/control/*"
    assert "@" not in p.alive_key("c1", "control", "x")


@given(
    cell=st.from_regex(r"[A-Za-z0-9_\-]{1,12}", fullmatch=True),
    role=st.sampled_from(p.ROLES),
    ident=st.from_regex(r"[A-Za-z0-9_\-.]{1,20}", fullmatch=True),
)
def test_alive_keys_round_trip(cell: str, role: str, ident: str) -> None:
    assert p.parse_alive_key(p.alive_key(cell, role, ident)) == (cell, role, ident)


def test_messages_round_trip_with_the_schema_field() -> None:
    cmd = p.CellCommand(cmd_id="a-1", valid_until_s=1.5, kind="velocity", v_WP=[0.01, -0.02])
    raw = p.encode(cmd)
    assert json.loads(raw)["schema"] == p.SCHEMA_VERSION
    assert p.decode(p.CellCommand, raw) == cmd
    req = p.PlanRequest(
        job_id="j",
        spec=p.PushJobSpec(object_id="brick_0", target=p.PushTarget(x=0.1, y=0.0)),
    )
    back = p.decode(p.PlanRequest, p.encode(req))
    assert isinstance(back.spec, p.PushJobSpec) and back.spec.object_id == "brick_0"


def test_unknown_schema_and_fields_are_refused() -> None:
    raw = json.loads(p.encode(p.EstopRequest(source="x")))
    raw["schema"] = p.SCHEMA_VERSION + 1
    with pytest.raises(p.SchemaMismatch):
        p.decode(p.EstopRequest, json.dumps(raw))
    with pytest.raises(ValueError):
        p.decode(p.CellCommand, json.dumps({"cmd_id": "a", "valid_until_s": 0, "kind": "teleport"}))
    with pytest.raises(ValueError):
        p.decode(p.EstopRequest, json.dumps({"source": "x", "pickle": "..."}))


def test_session_config_is_loopback_without_multicast() -> None:
    from server.bus import BusConfig, zenoh_config

    c = zenoh_config(BusConfig())
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    r = zenoh_config(
        BusConfig(mode="router", listen=("tcp/127.0.0.1:7999",), connect=("tcp/127.0.0.1:7998",))
    )
    assert json.loads(r.get_json("mode")) == "router"
    assert json.loads(r.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7998"]


def test_the_shipped_zenoh_configs_load_and_keep_multicast_off() -> None:
    from pathlib import Path

    import zenoh

    for f in sorted((Path(__file__).resolve().parents[1] / "docker" / "zenoh").glob("*.json5")):
        c = zenoh.Config.from_file(str(f))
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False, f


def test_frame_payload_layout_is_checked() -> None:
    import numpy as np

    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    depth = np.linspace(0.1, 0.6, 6, dtype="<f4").reshape(2, 3)
    arrays = [
        p.ArrayHeader(dtype="uint8", shape=[2, 3, 3], encoding="rgb8", stamp_s=0.0, frame="C"),
        p.ArrayHeader(
            dtype="float32",
            shape=[2, 3],
            encoding="depth_m_f32",
            stamp_s=0.0,
            frame="C",
            offset=rgb.nbytes,
        ),
    ]
    h = p.FrameHeader(
        cell="c",
        camera="wrist",
        stamp_s=0.0,
        K=[[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        X_WC=p.Pose3D(p=[0, 0, 1], q_wxyz=[1, 0, 0, 0]),
        arrays=arrays,
    )
    h = p.decode(p.FrameHeader, p.encode(h))
    payload = rgb.tobytes() + depth.tobytes()
    parts = p.split_arrays(payload, h)
    assert np.array_equal(np.frombuffer(parts["depth_m_f32"][1], "<f4").reshape(2, 3), depth)
    assert np.array_equal(np.frombuffer(parts["rgb8"][1], np.uint8).reshape(2, 3, 3), rgb)
    with pytest.raises(ValueError, match="exceeds"):
        p.split_arrays(payload[:-1], h)


def test_the_compose_file_runs_commands_the_cli_accepts() -> None:
    from pathlib import Path

    yaml = pytest.importorskip("yaml")
    from server.cli import build_parser

    compose = yaml.safe_load(
        (Path(__file__).resolve().parents[1] / "docker" / "compose.yaml").read_text()
    )
    commands = [s["command"] for s in compose["services"].values() if "command" in s]
    assert len(commands) >= 5
    parser = build_parser()
    for cmd in commands:
        assert cmd[0] == "pushpick"
        args = parser.parse_args(cmd[1:])  # exits (fails the test) on an unknown flag
        assert callable(args.handler)

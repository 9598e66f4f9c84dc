"""pushpick.toml loading and precedence, the shipped example file, metrics rendering."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from server.config import Config, ConfigError, example_toml, load_config
from server.metrics import Metrics

REPO = Path(__file__).resolve().parents[1]


def test_defaults_are_the_embedded_loopback_setup(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no ./pushpick.toml here
    cfg = load_config(env={})
    assert cfg == Config()
    assert cfg.orchestrator.host == "127.0.0.1" and cfg.orchestrator.port == 8000
    assert cfg.bus.router.startswith("tcp/127.0.0.1:") and cfg.dashboard.host == "127.0.0.1"
    assert cfg.cell_names == ["cell0"] and cfg.bus_endpoints() == ("tcp/127.0.0.1:7447",)


def test_precedence_file_env_flags(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text(
        '[orchestrator]\nport = 9000\nhost = "127.0.0.2"\n'
        "[cells]\ncount = 2\n"
        '[bus]\nconnect = ["tcp/10.0.0.2:7447"]\n'
    )
    env = {
        "PUSHPICK_ORCHESTRATOR_PORT": "9100",
        "PUSHPICK_DASHBOARD_ENABLED": "false",
        "PUSHPICK_BUS_LISTEN": "tcp/127.0.0.1:0, tcp/127.0.0.1:5",
    }
    cfg = load_config(f, env=env, overrides={"cells.count": 3, "orchestrator.host": None})
    assert cfg.orchestrator.port == 9100  # env over file
    assert cfg.orchestrator.host == "127.0.0.2"  # a None flag does not override
    assert cfg.cells.count == 3 and cfg.cell_names == ["cell0", "cell1", "cell2"]  # flag over file
    assert cfg.dashboard.enabled is False
    assert cfg.bus.listen == ["tcp/127.0.0.1:0", "tcp/127.0.0.1:5"]
    assert cfg.bus_endpoints() == ("tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447")
    assert load_config(env={"PUSHPICK_CONFIG": str(f)}).orchestrator.port == 9000


@pytest.mark.parametrize(
    "text, env, msg",
    [
        ("[orchestrator]\nport = 'x'\n", {}, "orchestrator.port must be int"),
        ("[orchestrator]\nprot = 1\n", {}, "unknown key orchestrator.prot"),
        ("[nope]\na = 1\n", {}, "unknown section [nope]"),
        ("port = 1\n", {}, "must be a [section]"),
        ("[cells\n", {}, "not valid TOML"),
        ("", {"PUSHPICK_CELLS_CLOCK": "fast"}, "cells.clock must be one of lockstep, realtime"),
        ("", {"PUSHPICK_DASHBOARD_ENABLED": "maybe"}, "dashboard.enabled must be bool"),
        ("", {"PUSHPICK_ORCHESTRATOR_PORT": "70000"}, "port number"),
    ],
)
def test_bad_values_are_one_clear_error(tmp_path: Path, text: str, env: dict, msg: str) -> None:
    f = tmp_path / "p.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        load_config(f, env=env)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml", env={})


def test_example_file_documents_every_key_and_is_shipped() -> None:
    text = example_toml()
    parsed = tomllib.loads(text)
    cfg = Config()
    for section, body in parsed.items():
        for k, v in body.items():
            assert getattr(getattr(cfg, section), k) == v  # the defaults, exactly
    n_keys = sum(len(b) for b in parsed.values())
    assert text.count("[env PUSHPICK_") == n_keys  # a comment with the env var for every key
    assert (REPO / "pushpick.example.toml").read_text() == text  # the shipped file is current


def test_metrics_render_prometheus_text() -> None:
    m = Metrics(
        lambda: {("pick", "succeeded"): 2, ("push", "failed"): 1}, lambda: {("cell0", "control"): 1}
    )
    m.mpc_solve.labels(cell="cell0").observe(0.004)
    m.bus_latency.labels(cell="cell0", role="cell", op="estop").observe(0.0007)
    m.job_duration.labels(kind="pick", state="succeeded").observe(12.0)
    text = m.render().decode()
    assert 'pushpick_jobs{kind="pick",state="succeeded"} 2.0' in text
    assert 'pushpick_workers_alive{cell="cell0",role="control"} 1.0' in text
    assert 'pushpick_mpc_solve_seconds_bucket{cell="cell0",le="0.005"} 1.0' in text
    assert (
        'pushpick_bus_latency_seconds_bucket{cell="cell0",le="0.001",op="estop",role="cell"} 1.0'
        in text
    )
    assert 'pushpick_job_duration_seconds_sum{kind="pick",state="succeeded"} 12.0' in text


def test_service_commands_reject_bad_input_with_one_line(tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    exe = str(Path(sys.executable).parent / "pushpick")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cases = [
            ["up", "--cells", "0", "--data-dir", str(tmp_path)],
            ["up", "--port", str(port), "--data-dir", str(tmp_path)],
            ["up", "--config", str(tmp_path / "missing.toml")],
            ["config", "--port", "99999"],
        ]
        for argv in cases:
            r = subprocess.run(
                [exe, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=60
            )
            assert r.returncode == 2, (argv, r.stderr)
            assert r.stderr.count("\n") == 1 and r.stderr.startswith("pushpick: error: "), r.stderr
    r = subprocess.run(
        [exe, "config", "--example"], capture_output=True, text=True, cwd=tmp_path, timeout=60
    )
    assert r.returncode == 0 and r.stdout == example_toml()


def test_cells_physics_reaches_the_sim_cells(tmp_path: Path) -> None:
    from server.cli.launcher import Launcher

    f = tmp_path / "p.toml"
    f.write_text(
        f'[cells]\ncount = 2\nphysics = "mujoco"\n[orchestrator]\ndata_dir = "{tmp_path}"\n'
    )
    cfg = load_config(f, env={"PUSHPICK_BUS_AUTH": "false"})
    assert cfg.cells.physics == "mujoco"
    cells = [c.arg for c in Launcher(cfg, "k").plan() if c.role == "cell"]
    assert [dict(c.options) for c in cells] == [{"physics": "mujoco"}] * 2
    assert Config().cells.physics == "model"
    with pytest.raises(ConfigError, match="cells.physics must be one of model, mujoco"):
        load_config(f, env={"PUSHPICK_CELLS_PHYSICS": "bullet"})

"""``pushpick bench plant``: one JSON object timing each plant in a closed-loop push."""

from __future__ import annotations

import json

import pytest

from server.cli import main


def test_bench_plant_times_both_plants(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "plant", "--seconds", "1", "--repeat", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for plant in ("model", "mujoco"):
        r = out[plant]
        assert 0 < r["plant_cpu_s_per_sim_s"] <= r["loop_cpu_s_per_sim_s"]
        assert 0 < r["plant_wall_s_per_sim_s"] <= r["loop_wall_s_per_sim_s"]
        assert r["realtime_factor_p50"] == pytest.approx(1 / r["plant_wall_s_per_sim_s"])
        assert r["realtime_factor_cpu_p50"] == pytest.approx(1 / r["plant_cpu_s_per_sim_s"])
    assert out["simulated_s_per_repeat"] == 1.0 and out["repeats"] == 1


def test_bench_plant_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "plant", "--seconds", "0"]) == 2
    assert "--seconds" in capsys.readouterr().err

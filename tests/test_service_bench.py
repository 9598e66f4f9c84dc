"""The service bench's reductions that need no running service."""

from __future__ import annotations

import os

import pytest

from server.service_bench import execution_speed, service_cpu_s


def test_execution_speed_is_simulated_seconds_per_executing_second() -> None:
    tel = [{"t_s": 2.0 + 0.05 * k} for k in range(40)]  # 40 periods: 2.0 s on the cell clock
    events = [
        {"state": "planning", "ts": 100.0},
        {"state": "executing", "ts": 101.0},
        {"state": "succeeded", "ts": 101.5},
    ]
    got = execution_speed(tel, events, {"start": 10.0, "end": 11.0})
    assert got["periods"] == 40
    assert got["sim_s"] == pytest.approx(2.0)
    assert got["wall_s"] == pytest.approx(0.5)
    assert got["real_time_factor"] == pytest.approx(4.0)
    assert got["service_cpu_s"] == pytest.approx(1.0)
    assert got["real_time_factor_cpu"] == pytest.approx(2.0)
    # no CPU snapshots: the wall figure alone; a job that never executed: nothing
    assert "real_time_factor_cpu" not in execution_speed(tel, events, {})
    assert execution_speed(tel, events[:1], {}) == {}
    assert execution_speed(tel[:1], events, {}) == {}


def test_service_cpu_counts_this_process() -> None:
    busy = sum(i * i for i in range(200_000))  # spend some CPU
    assert busy > 0
    assert service_cpu_s(os.getpid()) > 0.0
    assert service_cpu_s(2**22 + 12345) == 0.0  # no such process

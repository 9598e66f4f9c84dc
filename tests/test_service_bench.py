"""The service bench's reductions that need no running service."""

from __future__ import annotations

import os
from types import SimpleNamespace

import pytest

from server.service_bench import execution_speed, pusher_motion_after, service_cpu_s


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


def test_motion_after_a_latch_is_measured_from_the_first_latched_state() -> None:
    """The watcher may receive the latched state after the REST confirmation: the motion the
    cell made before it latched is not motion after the latch; motion after it is."""

    def st(seq: int, x_mm: float, estopped: bool) -> SimpleNamespace:
        return SimpleNamespace(seq=seq, p_WP=(x_mm * 1e-3, 0.0, 0.0), estopped=estopped)

    t_confirmed = 0.1
    states = [
        (0.00, st(1, 0.0, False)),
        (0.15, st(2, 0.25, False)),  # moved before the latch, arrived after the confirmation
        (0.20, st(3, 0.25, True)),
        (0.25, st(4, 0.25, True)),
    ]
    assert pusher_motion_after(states, t_confirmed)["travel_m"] == pytest.approx(0.25e-3)
    assert pusher_motion_after(states, t_confirmed, latched=True)["travel_m"] == 0.0
    moved = [*states, (0.30, st(5, 0.40, True))]
    got = pusher_motion_after(moved, t_confirmed, latched=True)
    assert got["travel_m"] == pytest.approx(0.15e-3) and got["moving_periods"] == 1

"""Prometheus metrics of the orchestrator (``GET /metrics``).

    pushpick_jobs{kind, state}                      jobs in the store (gauge, read at scrape time)
    pushpick_job_duration_seconds{kind, state}      submission → end, per terminal state
    pushpick_mpc_solve_seconds{cell}                MPC solve time of each control period
    pushpick_bus_latency_seconds{cell, role, op}    round trip of orchestrator bus queries
    pushpick_workers_alive{cell, role}              processes holding a liveliness token

Job counts come from the store when Prometheus scrapes, so they are right after a restart
without replaying anything. Each ``Metrics`` owns its registry (tests build several apps in one
process; the global default registry would refuse the second set of metrics).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from server.store import JobRecord

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

# Buckets: MPC solves are milliseconds (the seed's 50 ms period is the budget); bus round
# trips are sub-millisecond on loopback and tens of ms across hosts; jobs last seconds to minutes.
_SOLVE_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5)
_LATENCY_BUCKETS = (0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.5, 1.0, 5.0)
_DURATION_BUCKETS = (0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800)


class _Gauges(Collector):
    """Gauges computed at scrape time from callables (store counts, presence)."""

    def __init__(
        self,
        job_counts: Callable[[], dict[tuple[str, str], int]],
        workers_alive: Callable[[], dict[tuple[str, str], int]],
    ) -> None:
        self._jobs = job_counts
        self._workers = workers_alive

    def collect(self) -> Iterator[GaugeMetricFamily]:
        jobs = GaugeMetricFamily(
            "pushpick_jobs", "Jobs in the store by kind and state", labels=["kind", "state"]
        )
        for (kind, state), n in sorted(self._jobs().items()):
            jobs.add_metric([kind, state], n)
        yield jobs
        alive = GaugeMetricFamily(
            "pushpick_workers_alive",
            "Processes holding a liveliness token",
            labels=["cell", "role"],
        )
        for (cell, role), n in sorted(self._workers().items()):
            alive.add_metric([cell, role], n)
        yield alive


class Metrics:
    def __init__(
        self,
        job_counts: Callable[[], dict[tuple[str, str], int]],
        workers_alive: Callable[[], dict[tuple[str, str], int]] = dict,
    ) -> None:
        self.registry = CollectorRegistry()
        self.registry.register(_Gauges(job_counts, workers_alive))
        self.job_duration = Histogram(
            "pushpick_job_duration_seconds",
            "Job duration from submission to its end",
            ["kind", "state"],
            buckets=_DURATION_BUCKETS,
            registry=self.registry,
        )
        self.mpc_solve = Histogram(
            "pushpick_mpc_solve_seconds",
            "MPC solve time per control period (from telemetry)",
            ["cell"],
            buckets=_SOLVE_BUCKETS,
            registry=self.registry,
        )
        self.bus_latency = Histogram(
            "pushpick_bus_latency_seconds",
            "Round-trip time of orchestrator queries over the bus",
            ["cell", "role", "op"],
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )

    def job_ended(self, job: JobRecord) -> None:
        """The store's end hook: one duration sample per job, in the state it ended in."""
        if job.ended_at is not None:
            self.job_duration.labels(kind=job.kind, state=job.state.value).observe(
                max(0.0, job.ended_at - job.created_at)
            )

    def render(self) -> bytes:
        return generate_latest(self.registry)

"""Shared test fixtures."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from fastapi.testclient import TestClient
    from test_api_fakes import FakeBackend

    from control_worker.meso import MesoPlan


def shared_dir() -> Path | None:
    """The shared folder the CLI reads (``server.cli._common.shared_dir``), when present."""
    from server.cli._common import shared_dir as configured

    cand = configured()
    return cand if cand.is_dir() else None


@pytest.fixture(scope="session")
def mit_push_dir() -> Path:
    base = shared_dir()
    d = base / "data" / "mit_push" if base else None
    if d is None or not d.is_dir():
        pytest.skip("../shared/data/mit_push is not present on this machine")
    return d


@pytest.fixture
def world() -> FakeBackend:
    """The REST tests' in-memory fake world: two cells, pushes of 5 periods of 5 ms."""
    from test_api_fakes import FakeBackend

    return FakeBackend(cells=("cell0", "cell1"), periods=5, period_s=0.005)


@pytest.fixture
def client(tmp_path: Path, world: FakeBackend) -> Iterator[TestClient]:
    """A TestClient of the orchestrator app over ``world`` (API key sent)."""
    from test_api_fakes import make_client

    with make_client(tmp_path, world) as c:
        yield c


@pytest.fixture(scope="session")
def robust_plan() -> MesoPlan:
    """The seed task's robust meso plan (default bounds), planned once for every meso test."""
    from control_worker.meso import MesoTask, MesoUncertainty, plan_assembly

    plan = plan_assembly(MesoTask(), MesoUncertainty())
    assert plan.success, plan.reason
    return plan

"""Shared test fixtures."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from fastapi.testclient import TestClient
    from test_api_fakes import FakeBackend

    from control_worker.meso import MesoPlan


# `make test` runs the suite on two pytest-xdist workers (`-n 2 --dist loadgroup`). A group runs
# on one worker, its tests in file order. A group is one file (its module fixtures start once,
# and test_up.py's orchestrator restart stays last) unless GROUPS names another: the files that
# assert how fast the system reacts, and the one that loads both cores with CPU burners, share
# "timing", so none of them runs beside another; the meso files share the session's robust plan.
# (xdist's own xdist_group marks do not group under pytest 9: it renames node ids, which pytest 9
# no longer lets it do, so the scheduler below reads the group from the file name.)
TIMING = (
    "test_orchestrator_loss.py",
    "test_recorder.py",
    "test_web_browser.py",
    "test_web_up.py",
    "test_workers_push.py",
)
GROUPS = {name: "timing" for name in TIMING} | {
    "test_meso_beyond.py": "meso",
    "test_meso_planner.py": "meso",
}
# The longest groups go first, so that neither worker is left alone with one at the end.
FIRST = (
    "timing",
    "test_up.py",
    "test_push_experiments.py",
    "test_pick_inprocess.py",
    "test_up_mujoco.py",
    "test_multihost.py",
    "meso",
)


def group_of(nodeid: str) -> str:
    """The xdist group of a test: GROUPS' name for its file, else the file's name."""
    name = nodeid.split("::", 1)[0].rsplit("/", 1)[-1]
    return GROUPS.get(name, name)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The longest groups first (a stable sort: file order within a group)."""

    def rank(item: pytest.Item) -> int:
        group = group_of(item.nodeid)
        return FIRST.index(group) if group in FIRST else len(FIRST)

    items.sort(key=rank)


@pytest.hookimpl(optionalhook=True)  # a pytest-xdist hook; unknown without it
def pytest_xdist_make_scheduler(config: pytest.Config, log: Any) -> Any:
    """``--dist loadgroup``: xdist's group scheduler with the groups of ``group_of``, in
    collection order (the longest first)."""
    if config.getvalue("dist") != "loadgroup":
        return None
    from xdist.scheduler import LoadGroupScheduling

    class Groups(LoadGroupScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return group_of(nodeid)

    config.option.loadscopereorder = False
    return Groups(config, log)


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

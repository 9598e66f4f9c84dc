"""Harness of the cell contract suite: a cell runtime with a driver, served on loopback Zenoh.

The suite runs against every driver in ``_drivers()``: the fake one in ``tests/fake_driver.py``
and the sim driver on both push plants (``physics`` = model and mujoco). To certify a real
driver, point the suite at it:

    PUSHPICK_CONTRACT_DRIVER=mypkg.mydriver:MyDriver pytest tests/contract
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from server.bus import Bus, BusConfig, free_endpoint
from server.protocol import (
    CELL_CMD,
    CELL_STATE,
    CellCommand,
    CellState,
    alive_selector,
    decode,
    key,
)
from sim.cell import CellRuntime, CellRuntimeConfig, make_driver


def _drivers() -> list[Any]:
    """(driver name, driver options) pairs, each a pytest param named after it."""
    env = os.environ.get("PUSHPICK_CONTRACT_DRIVER")
    if env:
        return [pytest.param((env, {}), id=env)]
    return [
        pytest.param(("tests.fake_driver:FakeDriver", {}), id="fake"),
        pytest.param(("sim", {"physics": "model"}), id="sim-model"),
        pytest.param(("sim", {"physics": "mujoco"}), id="sim-mujoco"),
    ]


class CellClient:
    """The worker's side of the contract, written against the keys only."""

    def __init__(self, bus: Bus, cell: str) -> None:
        self.bus = bus
        self.cell = cell
        self.inbox = bus.inbox()
        bus.subscribe(key(cell, "cell", CELL_STATE), self.inbox, "state")
        self.cmd_pub = bus.publisher(key(cell, "cell", CELL_CMD), never_drop=True)
        self.latest: CellState | None = None
        self.n = 0

    def poll(self) -> CellState | None:
        for item in self.inbox.drain():
            s = decode(CellState, item.payload)
            if self.latest is None or s.seq >= self.latest.seq:
                self.latest = s
        return self.latest

    # the default is a liveness bound (a command that never applies still fails), sized for two
    # test workers and the cells' processes on a busy 2-core machine: 5 s ran out there once
    def wait_state(self, pred: Any = lambda s: True, timeout_s: float = 20.0) -> CellState:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            item = self.inbox.get(timeout=0.05)
            if item is not None:
                s = decode(CellState, item.payload)
                if self.latest is None or s.seq >= self.latest.seq:
                    self.latest = s
                if pred(s):
                    return s
        raise AssertionError(f"no matching cell state within {timeout_s} s (latest {self.latest})")

    def send(
        self, kind: str = "velocity", cmd_id: str | None = None, valid_for_s: float = 1.0, **kw: Any
    ) -> str:
        self.n += 1
        cmd_id = cmd_id or f"test-{self.n}"
        t = self.latest.t_s if self.latest else 0.0
        self.cmd_pub.put(
            CellCommand(
                cmd_id=cmd_id,
                valid_until_s=t + valid_for_s,
                kind=kind,
                sent_wall_s=time.time(),
                **kw,
            )  # type: ignore[arg-type]
        )
        return cmd_id


class RunningCell:
    def __init__(
        self,
        driver: tuple[str, dict[str, Any]],
        clock: str,
        watchdog_periods: int = 3,
        lockstep_watchdog_s: float = 0.3,
    ) -> None:
        self.cell = "ct" + str(os.getpid())
        endpoint = free_endpoint()
        self.server_bus = Bus.open(BusConfig(listen=(endpoint,)))
        self.client_bus = Bus.open(BusConfig(connect=(endpoint,)))
        name, options = driver
        self.driver = make_driver(name, cell=self.cell, seed=1, options=options)
        self.runtime = CellRuntime(
            self.driver,
            CellRuntimeConfig(
                cell=self.cell,
                clock=clock,
                watchdog_periods=watchdog_periods,
                lockstep_watchdog_s=lockstep_watchdog_s,  # type: ignore[arg-type]
            ),
            self.server_bus,
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.runtime.run, args=(self.stop,), daemon=True)
        presence = self.client_bus.presence(alive_selector(self.cell, "cell"))
        self.thread.start()
        assert presence.wait_for(self.cell, "cell", timeout_s=10.0), (
            "the cell never announced itself"
        )
        self.client = CellClient(self.client_bus, self.cell)
        self.client.wait_state()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.client_bus.close()
        self.server_bus.close()


@pytest.fixture(params=_drivers())
def driver(request: pytest.FixtureRequest) -> tuple[str, dict[str, Any]]:
    return request.param  # type: ignore[no-any-return]


@pytest.fixture
def lockstep_cell(driver: tuple[str, dict[str, Any]]) -> Iterator[RunningCell]:
    c = RunningCell(driver, "lockstep")
    yield c
    c.close()


@pytest.fixture
def realtime_cell(driver: tuple[str, dict[str, Any]]) -> Iterator[RunningCell]:
    c = RunningCell(driver, "realtime")
    yield c
    c.close()


def pick_target(c: RunningCell) -> dict[str, Any]:
    """What the suite's whole pick grasps: {fruit, X_WG (Pose3D dict), opening_m,
    pre_distance_m}. A real driver gives it in ``PUSHPICK_CONTRACT_PICK`` (JSON, a fruit placed
    where it says); for the built-in drivers it is taken from their worlds (the suite does not
    perceive)."""
    import json

    import numpy as np

    from control_worker.grasp.selection import candidate_frame, pose3d_from_X

    env = os.environ.get("PUSHPICK_CONTRACT_PICK")
    if env:
        return dict(json.loads(env))
    world = getattr(c.driver, "world", None)
    if world is None:  # the fake driver: one fruit at a fixed place
        from tests import fake_driver

        X = np.eye(4)
        X[:3, :3] = np.diag([1.0, -1.0, -1.0])  # z_G down: a grasp from above
        X[:3, 3] = fake_driver.FRUIT_W
        return {
            "fruit": "fruit_0",
            "X_WG": pose3d_from_X(X).model_dump(),
            "opening_m": 0.09,
            "pre_distance_m": 0.1,
        }
    for o in world.scene.of_kind("apple"):  # the sim: a fruit a grasp reaches freely
        centre = o.X_WO[:3, 3]
        opening = world.gripper.opening_for(float(max(o.size[:2])))
        for el in (0.3, 0.6, 0.9, np.pi / 2):
            for az in np.arange(8) * np.pi / 4:
                X = candidate_frame(centre, float(az), el, 0.12)
                X[:3, 3] = centre
                if not world.gripper_collisions(X, opening, 0.12):
                    return {
                        "fruit": o.id,
                        "X_WG": pose3d_from_X(X).model_dump(),
                        "opening_m": opening,
                        "pre_distance_m": 0.12,
                    }
    raise AssertionError("no fruit in the sim scene can be grasped")

"""The workers see only what a robot cell gives them: no object pose in the cell's state, and
no code of ``control_worker``/``perception_worker`` that reads the simulator's truth key.
(The runtime half, on a real ``pushpick up``, is in tests/test_up.py.)"""

from __future__ import annotations

import re
from pathlib import Path

from server.protocol import CellInfo, CellState, sim_truth_key

REPO = Path(__file__).resolve().parents[1]
# Anything that names the truth key or its message: the key helper, the topic constant, the
# message model, or the literal key path.
TRUTH = re.compile(r"sim_truth_key|SIM_TRUTH|SimTruthMsg|/sim/|\"sim\"|'sim'")


def test_cell_state_and_info_carry_no_object_poses() -> None:
    fields = set(CellState.model_fields) | set(CellInfo.model_fields)
    assert not {"objects", "touching", "poses", "tracked"} & fields


def test_the_truth_key_is_a_sim_only_key() -> None:
    assert sim_truth_key("cell0") == "pushpick/cell0/sim/truth"


def test_no_worker_code_reads_the_truth_key() -> None:
    offenders = []
    for pkg in ("control_worker", "perception_worker"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if TRUTH.search(line):
                    offenders.append(f"{path.relative_to(REPO)}:{n}: {line.strip()}")
    assert offenders == []


def test_the_static_check_catches_a_reader() -> None:
    # the pattern must match what a worker subscribing to the truth would have to write
    for line in (
        "bus.subscribe(sim_truth_key(cell), inbox, 't')",
        "from server.protocol import SimTruthMsg",
        "key(cell, 'sim', SIM_TRUTH)",
        'session.declare_subscriber("pushpick/cell0/sim/truth", cb)',
    ):
        assert TRUTH.search(line), line

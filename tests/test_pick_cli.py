"""CLI of the pick area.

Bad input is one line and exit code 2; a tiny grasp run writes its files.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.cli import main


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "grasp", "--n", "0"],
        ["sim", "grasp", "--mu-range", "0.9", "0.5"],
        ["sim", "pick-scenes", "--n", "0"],
        ["sim", "pick-scenes", "--sigma", "0", "0.05"],
        ["sim", "pick-scenes", "--max-pushes", "11"],
        ["sim", "pick-scenes", "--camera-scale", "3"],
    ],
)
def test_bad_input_exits_2_with_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pushpick: error:")


def test_grasp_command_writes_metrics_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "grasp", "--n", "2", "--seed", "1", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"]["runs"] == 2 and "baseline_force_n" in out
    assert (tmp_path / "metrics.json").is_file() and (
        tmp_path / "grasp_forces.png"
    ).stat().st_size > 0

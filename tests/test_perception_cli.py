"""The perception commands: files written, one JSON object, one-line errors (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from server.cli import main


def test_perception_table_small(tmp_path, capsys):
    rc = main(
        [
            "sim",
            "perception-table",
            "--json",
            "--out",
            str(tmp_path),
            "--attempts",
            "1",
            "--scales",
            "1.0,0.8",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert (tmp_path / "metrics.json").is_file() and (
        tmp_path / "perception_table.png"
    ).stat().st_size > 1000
    full = json.loads((tmp_path / "metrics.json").read_text())
    assert len(full["trials"]) == 2 * 5
    without, with_ = out["success_rate_without_refinement"], out["success_rate_with_refinement"]
    assert len(without) == 2 and len(without[0]) == 5
    # The seed's pattern: the 0.8 apple fails without refinement and is held with it.
    assert sum(without[1]) == 0 and sum(with_[1]) == 5
    assert out["overall_with"] >= out["overall_without"]


def test_perception_accuracy_small(tmp_path, capsys):
    rc = main(
        [
            "sim",
            "perception-accuracy",
            "--json",
            "--out",
            str(tmp_path),
            "--scenes",
            "3",
            "--no-weight-free",
        ]
    )
    assert rc == 0
    m = json.loads(capsys.readouterr().out)
    assert m["n_scenes"] == 3 and m["weight_free"] is None
    assert (
        m["position_error_mm"]["apple_refined"]["median"]
        < m["position_error_mm"]["apple_pnp"]["median"]
    )
    assert m["tracking"]["depth_position_mm"]["n"] == 3
    assert json.loads((tmp_path / "metrics.json").read_text())["n_scenes"] == 3
    assert (tmp_path / "perception_accuracy.png").is_file()


def test_bench_perception_prints_one_object(capsys):
    assert main(["bench", "perception", "--json", "--repeat", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    m = json.loads(lines[0])
    for k in (
        "refine_closed_form_ms",
        "refine_search_ms",
        "track_update_depth_ms",
        "scene_estimate_sim_dope_ms",
    ):
        assert m[k] > 0
    assert m["closed_form_vs_search_mm"] < 1.0


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "perception-accuracy", "--scenes", "0"],
        ["sim", "perception-table", "--scales", "1.0,abc"],
        ["sim", "perception-table", "--scales", "9"],
        ["bench", "perception", "--repeat", "-1"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv):
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", *argv], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1


def test_unwritable_out_dir_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "sim",
            "perception-table",
            "--out",
            str(blocker / "sub"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1

"""Replay of the real MIT Push recordings (read from ../shared/data/mit_push/ when present)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control_worker.push import mit_push


def test_loader_rejects_non_recordings(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"foo": 1}')
    with pytest.raises(ValueError, match="not an MIT Push recording"):
        mit_push.load_recording(bad)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        mit_push.load_recording(tmp_path / "broken.json")


def _straight_push_recording(path: Path) -> Path:
    """A probe pushing the −x face centre at 0.1 m/s, the object translating with it."""
    t = np.linspace(0, 1.0, 251)
    tip_x = -0.045 - mit_push.PROBE_RADIUS - 0.005 + 0.1 * t  # starts 5 mm away
    obj_x = np.maximum(0.0, tip_x + 0.045 + mit_push.PROBE_RADIUS)
    data = {
        "tip_pose": [[ti, xi, 0.0, 0.0] for ti, xi in zip(t, tip_x, strict=True)],
        "object_pose": [[ti, xi, 0.0, 0.0] for ti, xi in zip(t, obj_x, strict=True)],
    }
    path.write_text(json.dumps(data))
    return path


def test_synthetic_straight_push_is_reproduced(tmp_path):
    rec = mit_push.load_recording(_straight_push_recording(tmp_path / "synthetic.json"))
    res = mit_push.replay(rec, mu_p=0.3)
    assert res.final_position_error_m < 2e-4
    assert res.final_orientation_error_rad < 1e-6
    assert res.actual_displacement_m == pytest.approx(0.095, abs=1e-3)


def test_real_recordings_beat_the_baseline(mit_push_dir):
    files = sorted(mit_push_dir.glob("*.json"))[:6]
    recs = [mit_push.load_recording(f) for f in files]
    results = [mit_push.replay(r, mu_p=0.3) for r in recs]
    agg = mit_push.aggregate(results)
    assert agg["files"] == len(files)
    assert agg["beats_baseline_position"] == len(files)
    assert (
        agg["final_position_error_m"]["median"] < 0.5 * agg["baseline_position_error_m"]["median"]
    )
    assert (
        agg["final_orientation_error_rad"]["median"]
        < agg["baseline_orientation_error_rad"]["median"]
    )
    fr = mit_push.fit(recs[:3], mu_p0=0.3, fit_c=False)
    assert 0.01 < fr.mu_p < 1.5
    base = mit_push.pose_loss([mit_push.replay(r, 0.3) for r in recs[:3]], fr.c)
    assert fr.loss <= base + 1e-12


def test_cli_bad_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("[]")
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", "validate", "mit-push", str(bad), "--json"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1


def _validate(*args: str, shared: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PUSHPICK_SHARED": str(shared)}
    argv = [sys.executable, "-m", "server.cli", "validate", "mit-push", *args]
    return subprocess.run(argv, capture_output=True, text=True, env=env)


def test_cli_reads_the_shared_folder_by_default_and_says_where_it_looked(tmp_path):
    missing = _validate("--no-fit", "--json", shared=tmp_path)
    assert missing.returncode == 2 and missing.stdout == ""
    assert len(missing.stderr.strip().splitlines()) == 1
    assert str(tmp_path / "data" / "mit_push") in missing.stderr
    assert "PUSHPICK_SHARED" in missing.stderr
    folder = tmp_path / "data" / "mit_push"
    folder.mkdir(parents=True)
    _straight_push_recording(folder / "synthetic.json")
    found = _validate("--no-fit", "--json", shared=tmp_path)
    assert found.returncode == 0, found.stderr
    assert json.loads(found.stdout)["initial"]["aggregate"]["files"] == 1

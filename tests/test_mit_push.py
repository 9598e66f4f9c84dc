"""Replay of the real MIT Push recordings (read from ../shared/data/mit_push/ when present)."""

from __future__ import annotations

import json
import subprocess
import sys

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


def test_synthetic_straight_push_is_reproduced(tmp_path):
    """A probe pushing the −x face centre at 0.1 m/s: the object translates with it."""
    t = np.linspace(0, 1.0, 251)
    tip_x = -0.045 - mit_push.PROBE_RADIUS - 0.005 + 0.1 * t  # starts 5 mm away
    obj_x = np.maximum(0.0, tip_x + 0.045 + mit_push.PROBE_RADIUS)
    data = {
        "tip_pose": [[ti, xi, 0.0, 0.0] for ti, xi in zip(t, tip_x, strict=True)],
        "object_pose": [[ti, xi, 0.0, 0.0] for ti, xi in zip(t, obj_x, strict=True)],
    }
    f = tmp_path / "synthetic.json"
    f.write_text(json.dumps(data))
    rec = mit_push.load_recording(f)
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

"""The whole pick pipeline in-process: run_job + InProcessIO over a SimWorld (truth perception)."""

from __future__ import annotations

import numpy as np
import pytest

from server.cli.inprocess import InProcessIO, _ctx, failure_cause, summarize
from server.pipeline import ApproveAll, AutoApprover, JobContext, run_job
from server.protocol import JobState, PickJobSpec, PushJobSpec, PushTarget
from sim.scene import Scene, make_apple, make_brick
from sim.world import SimWorld, SimWorldConfig


def blocked_world(physics: str = "model") -> SimWorld:
    # bricks on both sides close to the apple: no grasp until one moves
    objs = [make_apple("apple_0", (0.0, 0.0), 0.85)]
    objs += [make_brick(f"brick_{i}", xy) for i, xy in enumerate([(0.08, 0.0), (-0.08, 0.0)])]
    return SimWorld(Scene(tuple(objs)), SimWorldConfig(seed=5, physics=physics))


@pytest.mark.parametrize("physics", ["model", "mujoco"])
def test_blocked_pick_pushes_then_grasps(physics: str) -> None:
    w = blocked_world(physics)
    plants: list[str] = []  # the class of every push's plant
    make_plant = w._push_plant

    def recording_plant(*args):  # noqa: ANN002, ANN202
        plant = make_plant(*args)
        plants.append(type(plant).__name__)
        return plant

    w._push_plant = recording_plant  # type: ignore[method-assign]
    # the pipeline's logic under test: the idealised feedback keeps it short (the tracker in
    # the loop has its own test below)
    io = InProcessIO(w, perception="truth", band_runs=2, telemetry_every=10, feedback="noisy-truth")
    events: list[tuple[JobState, str, dict]] = []
    ctx = JobContext("j", "sim", "auto", lambda s, m, d: events.append((s, m, d)), lambda: None)
    # a 2-run band is always flagged (it cannot state 60 %): approve as the in-process
    # experiments do; the approval policy has its own tests
    out = run_job(ctx, PickJobSpec(max_pushes=2), io, ApproveAll())
    assert out.state == JobState.succeeded, out.reason
    assert out.result["pushes"] == 1
    assert "apple_0" in w.removed
    pushes = [e for e in io.log if e["event"] == "push"]
    assert pushes and all(p["success"] for p in pushes) and not w.faults.items
    # the push moved a brick away from the apple, integrated by the chosen physics
    expected = {"model": "PusherSliderPlant", "mujoco": "MuJoCoPusherPlant"}[physics]
    assert plants and set(plants) == {expected}
    moved = [b for b in ("brick_0", "brick_1") if np.hypot(*w.scene[b].X_WO[:2, 3]) > 0.09]
    assert moved, {b: w.scene[b].X_WO[:2, 3].tolist() for b in ("brick_0", "brick_1")}
    assert any(m == "telemetry" for _, m, _ in events)
    # the same scene without pushing fails for the stated reason
    go = run_job(
        _ctx("g"),
        PickJobSpec(max_pushes=0),
        InProcessIO(blocked_world(), perception="truth"),
        AutoApprover(),
    )
    assert go.state == JobState.failed and failure_cause(go) == "grasp blocked (no pushes left)"


def test_push_job_and_bad_input_end_with_reasons() -> None:
    w = blocked_world()
    io = InProcessIO(w, perception="truth", band_runs=0)
    bad = run_job(
        _ctx("b"),
        PushJobSpec(object_id="brick_9", target=PushTarget(x=0.2, y=0.0)),
        io,
        AutoApprover(),
    )
    assert bad.state == JobState.failed and "not a pushable object" in bad.reason
    missing = run_job(_ctx("m"), PickJobSpec(target="pear"), io, AutoApprover())
    assert missing.state == JobState.failed and "not in the scene" in missing.reason
    ok = run_job(
        _ctx("p"),
        PushJobSpec(object_id="brick_0", target=PushTarget(x=0.08, y=0.06)),
        io,
        AutoApprover(),
    )
    assert ok.state == JobState.succeeded, ok.reason
    assert np.hypot(*(np.array(w.state().poses["brick_0"][:2]) - [0.08, 0.06])) < 0.012


def test_a_push_on_tracker_feedback_runs_on_the_camera_stream() -> None:
    """The default feedback: every period a 320 × 240 frame with the pusher rod is tracked by
    the perception worker's code; the push ends on target by the world's truth."""
    w = blocked_world()
    io = InProcessIO(w, perception="truth", band_runs=0)
    assert io.feedback == "tracker"
    ok = run_job(
        _ctx("p"),
        PushJobSpec(object_id="brick_0", target=PushTarget(x=0.08, y=0.06)),
        io,
        AutoApprover(),
    )
    assert ok.state == JobState.succeeded, ok.reason
    assert np.hypot(*(np.array(w.state().poses["brick_0"][:2]) - [0.08, 0.06])) < 0.012
    err = np.asarray(io.track_errors)
    assert len(err) > 20  # a tracked frame per period of the push
    assert np.median(err[:, 0]) < 0.002 and np.median(err[:, 1]) < np.radians(1.5)
    assert io.track_lost == 0


def test_summary_counts() -> None:
    recs = [
        {
            "needed_push": True,
            "with_push": {"success": True, "pushes": 1, "cause": "none"},
            "grasp_only": {
                "success": False,
                "pushes": 0,
                "cause": "grasp blocked (no pushes left)",
            },
        },
        {
            "needed_push": False,
            "with_push": {"success": True, "pushes": 0, "cause": "none"},
            "grasp_only": {"success": True, "pushes": 0, "cause": "none"},
        },
    ]
    s = summarize([*recs, {"scene": 2, "skipped": "could not place"}], 3, 0, 3, 0, "truth")
    assert s["skipped"] == 1 and s["scenes"] == 2
    assert (
        s["needed_push_fraction"] == 0.5
        and s["success_with_push"] == 1.0
        and s["success_grasp_only"] == 0.5
    )
    assert s["pushes_histogram"] == {"0": 1, "1": 1} and s["failures_grasp_only"] == {
        "grasp blocked (no pushes left)": 1
    }

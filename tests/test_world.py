"""The simulated pick cell: pusher contact, pushing, collisions and grasps against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from control_worker.grasp.gripper import GripperModel
from control_worker.grasp.selection import candidate_frame
from sim.scene import Scene, make_apple, make_brick
from sim.world import SimWorld, SimWorldConfig


def world(*bricks: tuple[float, float], **cfg: float) -> SimWorld:
    # an apple tall enough for a vertical grasp (the extension clears the table)
    objs = [make_apple("apple_0", (0.0, 0.0), 1.2)] + [
        make_brick(f"brick_{i}", xy) for i, xy in enumerate(bricks)
    ]
    return SimWorld(
        Scene(tuple(objs)),
        SimWorldConfig(seed=3, pose_noise_xy_m=0.0, pose_noise_theta_rad=0.0, **cfg),
    )  # type: ignore[arg-type]


def test_pusher_on_a_face_pushes_that_brick_and_nothing_else() -> None:
    w = world((0.15, 0.0), (0.15, 0.2), delay_periods=0)
    # brick 62 mm along x: its −x face is at x = 0.119
    assert w.place_pusher((0.119, 0.0)) == "brick_0"
    for _ in range(40):
        w.command_pusher((0.01, 0.0))
        w.tick()
    st = w.state()
    assert st.poses["brick_0"][0] == pytest.approx(0.15 + 40 * 0.05 * 0.01, abs=2e-3)
    assert st.poses["brick_1"] == pytest.approx((0.15, 0.2, 0.0))
    assert st.contact == "brick_0" and not st.faults
    assert w.t == pytest.approx(2.0)


def test_free_pusher_touches_the_face_it_reaches_and_speed_is_clipped() -> None:
    w = world((0.15, 0.0), delay_periods=0)
    assert w.place_pusher((0.110, 0.0)) == "free"
    _, why = w.command_pusher((0.2, 0.0))
    assert "clipped" in why
    w.command_pusher((0.01, 0.0))
    for _ in range(30):
        w.tick()
    assert w.state().contact == "brick_0"
    assert w.state().poses["brick_0"][0] > 0.15
    assert w.place_pusher((0.15, 0.0)).startswith("inside") and w.faults.items


def test_pushing_into_another_object_is_a_collision_fault() -> None:
    w = world((0.15, 0.0), (0.25, 0.0), delay_periods=0)
    w.place_pusher((0.119, 0.0))
    for _ in range(60):
        w.command_pusher((0.02, 0.0))
        w.tick()
    assert any("brick_0 collided with brick_1" in f for f in w.faults.items)


def test_grasp_checks_the_true_scene() -> None:
    g = GripperModel()
    w = world((0.30, 0.0))
    apple = w.scene["apple_0"]
    c = apple.X_WO[:3, 3]
    X = candidate_frame(c, 0.0, np.pi / 2, 0.12)
    X[:3, 3] = c
    opening = g.opening_for(float(max(apple.size[:2])))
    ok, why = w.begin_grasp(X, opening, 0.12)
    assert ok, why
    left, right = w.tactile()
    assert left.f_n == pytest.approx(0.0, abs=0.2)
    # a brick where the finger closes is hit (the world knows, whatever the estimate said)
    w2 = world((0.0, 0.105))
    ok2, why2 = w2.begin_grasp(X, opening, 0.12)
    assert not ok2 and "brick_0" in why2
    # too narrow an opening: the open finger hits the fruit itself
    ok3, why3 = world().begin_grasp(X, 0.6 * opening, 0.12)
    assert not ok3 and "apple_0" in why3


def test_end_grasp_removes_a_held_fruit() -> None:
    from control_worker.grasp.execution import GraspSession

    w = world()
    apple = w.scene["apple_0"]
    c = apple.X_WO[:3, 3]
    X = candidate_frame(c, 0.0, np.pi / 2, 0.12)
    X[:3, 3] = c
    assert w.begin_grasp(X, GripperModel().opening_for(float(max(apple.size[:2]))), 0.12)[0]
    s = GraspSession(None, "j")
    while not s.done:
        cmd = s.step(*w.tactile())
        if cmd.phase in ("release", "done"):
            break
        w.command_gripper(cmd, s.m.control_period_s)
    held, why, details = w.end_grasp()
    assert held, why
    assert "apple_0" not in w.scene.ids and details["peak_force_n"] < 25.0


def test_mujoco_physics_pushes_the_brick_through_mujoco() -> None:
    from sim.mujoco_plant import MuJoCoPusherPlant

    w = world((0.15, 0.0), (0.15, 0.2), delay_periods=0, physics="mujoco")  # type: ignore[arg-type]
    assert w.place_pusher((0.119, 0.0)) == "brick_0"
    assert w._push is not None and isinstance(w._push.plant, MuJoCoPusherPlant)
    for _ in range(40):
        w.command_pusher((0.01, 0.0))
        w.tick()
    st = w.state()
    # a centred straight push: the brick goes with the pusher (MuJoCo contact, not the model)
    assert st.poses["brick_0"][0] == pytest.approx(0.15 + 40 * 0.05 * 0.01, abs=2e-3)
    assert abs(st.poses["brick_0"][1]) < 1e-3 and abs(st.poses["brick_0"][2]) < 0.01
    assert st.poses["brick_1"] == pytest.approx((0.15, 0.2, 0.0))
    assert st.contact == "brick_0" and not st.faults
    # the pusher's reported point stays on the brick's back face
    assert st.p_WP is not None and st.p_WP[0] == pytest.approx(
        st.poses["brick_0"][0] - 0.031, abs=5e-4
    )


def test_mujoco_physics_turns_an_offset_push_less_than_the_model() -> None:
    """Corner support resists rotation more than the model's uniform pressure
    (/work/shared/reference/physics_mujoco.md): the same off-centre push turns the brick less."""
    turned = {}
    for physics in ("model", "mujoco"):
        w = world((0.15, 0.0), delay_periods=0, physics=physics)  # type: ignore[arg-type]
        assert w.place_pusher((0.119, 0.02)) == "brick_0"
        for _ in range(20):
            w.command_pusher((0.01, 0.0))
            w.tick()
        turned[physics] = w.state().poses["brick_0"][2]
    # pushed left of centre, the brick turns clockwise on both
    assert turned["model"] < -0.05
    ratio = turned["mujoco"] / turned["model"]
    assert 0.3 < ratio < 0.95, turned


def test_bad_physics_is_refused() -> None:
    from sim.cell import DriverError, make_driver

    with pytest.raises(ValueError, match="physics must be one of model, mujoco"):
        SimWorldConfig(physics="bullet")
    with pytest.raises(ValueError, match="c_scale"):
        SimWorldConfig(physics="mujoco", c_scale=1.3)
    with pytest.raises(DriverError, match="physics"):
        make_driver("sim", options={"physics": "bullet"})
    assert make_driver("sim", options={"physics": "mujoco"}).world.cfg.physics == "mujoco"  # type: ignore[attr-defined]

"""The push loop through perception, without a bus: the slider track (pusher rod in the image,
loss, re-acquisition), object identities across estimates, and the measured-delay carry-over."""

from __future__ import annotations

import numpy as np

from control_worker.push.delay import MeasurementAge
from perception_worker.association import associate, moved
from perception_worker.tracking import SliderTrack
from server.protocol import ObjectEstimateMsg, Pose2D, Pose3D, SceneEstimateMsg
from sim.camera import STREAM_SCALE, RgbdCamera, look_at, pusher_body
from sim.pusher_plant import PlantParams, PusherSliderPlant
from sim.scene import Scene, make_brick

SIZE = np.array([0.062, 0.082, 0.056])


def _camera() -> RgbdCamera:
    cam = RgbdCamera.scaled(STREAM_SCALE)  # the sim cell's stream profile, 320 x 240
    cam.X_WC = look_at(np.array([0.03, 0.0, 0.55]), np.array([0.15, 0.0, 0.0]))
    return cam


def _frame(cam: RgbdCamera, xy, yaw: float, rod=True, seed: int = 0, p_y: float = 0.0):  # noqa: ANN001
    scene = Scene((make_brick("b", xy, yaw, SIZE),))
    c, s = np.cos(yaw), np.sin(yaw)
    p_rod = np.array(xy) - (SIZE[0] / 2 + 0.006) * np.array([c, s]) + p_y * np.array([-s, c])
    extra = (pusher_body(p_rod),) if rod else ()
    return cam.render(scene, np.random.default_rng(seed), extra)


def test_the_pusher_rod_across_the_top_face_does_not_break_the_track() -> None:
    # The camera behind the pusher: the rod's image crosses the brick's top face and cuts it
    # in two; the track keeps both pieces (it lost the brick here before).
    cam = _camera()
    xy, yaw = (0.12, 0.0), 0.0
    track = SliderTrack("b", SIZE, np.array([xy[0], xy[1], yaw]))
    for k in range(3):
        f = _frame(cam, (xy[0] + 0.001 * k, xy[1]), yaw, seed=0)
        est = track.update(f.depth_m, f.rgb, f.K, f.X_WC, 0.05 * k)
        assert est.success, est.reason
        assert est.capture_s == 0.05 * k and 0.0 < est.quality <= 1.0
        err = np.hypot(est.pose[0] - xy[0] - 0.001 * k, est.pose[1] - xy[1])
        assert err < 0.003, err
        assert abs(est.pose[2] - yaw) < np.radians(2.0)


def test_a_track_is_lost_after_three_empty_frames_and_reacquired_from_a_scene_estimate() -> None:
    cam = _camera()
    track = SliderTrack("b", SIZE, np.array([0.115, 0.0, 0.0]))
    empty = cam.render(Scene(()), np.random.default_rng(1))
    states = [track.update(empty.depth_m, empty.rgb, empty.K, empty.X_WC, k).lost for k in range(4)]
    assert states == [False, False, True, True]
    far = (np.array([0.30, 0.1, 0.0]), SIZE)
    wrong_size = (np.array([0.12, 0.0, 0.0]), np.array([0.03, 0.03, 0.05]))
    assert not track.reacquire([far, wrong_size]) and track.lost
    assert track.reacquire([far, wrong_size, (np.array([0.12, 0.01, 0.1]), SIZE)])
    assert not track.lost
    f = _frame(cam, (0.12, 0.01), 0.1)
    est = track.update(f.depth_m, f.rgb, f.K, f.X_WC, 9.0)
    assert est.success and not est.lost, est.reason


def _obj(oid: str, kind: str, x: float, y: float) -> ObjectEstimateMsg:
    return ObjectEstimateMsg(
        id=oid, kind=kind, X_WO=Pose3D(p=[x, y, 0.028], q_wxyz=[1, 0, 0, 0]),  # type: ignore[arg-type]
        size_m=list(SIZE), confidence=1.0,
    )  # fmt: skip


def _scene(*objs: ObjectEstimateMsg) -> SceneEstimateMsg:
    return SceneEstimateMsg(cell="c", stamp_s=0.0, objects=list(objs), success=True)


def test_object_ids_survive_a_new_estimate_and_a_push() -> None:
    prev = _scene(_obj("brick_0", "brick", 0.0, 0.0), _obj("brick_1", "brick", 0.2, 0.0))
    # brick_1 was pushed 4 cm (the track's last pose moves it), and the detector now lists the
    # bricks in the other order and finds a third one
    prev = moved(prev, "brick_1", Pose2D(x=0.24, y=0.0, theta=0.0))
    new = _scene(
        _obj("brick_0", "brick", 0.241, 0.002),
        _obj("brick_1", "brick", 0.001, -0.001),
        _obj("brick_2", "brick", 0.5, 0.3),
    )
    out = associate(prev, new)
    ids = {o.id: round(o.X_WO.p[0], 2) for o in out.objects}
    assert ids == {"brick_1": 0.24, "brick_0": 0.0, "brick_2": 0.5}


def test_a_new_object_never_takes_the_id_of_one_that_left() -> None:
    prev = _scene(_obj("brick_0", "brick", 0.0, 0.0), _obj("brick_1", "brick", 0.2, 0.0))
    out = associate(prev, _scene(_obj("brick_0", "brick", 0.6, 0.3)))
    assert [o.id for o in out.objects] == ["brick_2"]


def test_a_stamped_measurement_is_carried_to_the_present_through_the_commands_that_ran() -> None:
    # Plant with an actuation delay d = 2; the controller measures a state one period old.
    d, Ts = 2, 0.05
    plant = PusherSliderPlant(PlantParams(Ts=Ts, d=d), x0=(0.0, 0.0, 0.0, 0.01))
    age = MeasurementAge(plant.model, Ts, substeps=10)
    cmds = [np.array([0.01 + 0.002 * k, 0.003 * (-1) ** k]) for k in range(8)]
    before = plant.true_state
    for v in cmds:
        before = plant.true_state  # captured one period before "now"
        plant.apply(v)
        plant.step()
        age.record(plant.executed)  # what ran: the command issued d periods earlier
    now = plant.true_state
    carried = age.advance(before, Ts)
    assert age.last_age_periods == 1
    assert np.allclose(carried, now, atol=2e-5), (carried, now)
    assert not np.allclose(before, now, atol=2e-4)  # the carry-over did something

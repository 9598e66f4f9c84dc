"""How a push session's result is judged when its executor's loop ends (the bus worker, the
in-process experiments and the band calibration all end a push through ``PushSession.ended``)."""

from __future__ import annotations

from dataclasses import replace

import pytest
from test_api_fakes import push_plan

from control_worker.push.control import PushController
from control_worker.push.execution import PushSession


def _stepped(n: int) -> PushSession:
    """A session of the fakes' plan stepped ``n`` periods from the plan's start (not done)."""
    s = PushSession(push_plan(), "job-1")
    plan = s.plan
    for k in range(n):
        pose = (plan.start.x, plan.start.y, plan.start.theta)
        s.step(pose, s.pusher_start_W, 0.05 * k)
    return s


def test_faults_raised_during_the_push_fail_it_with_their_text() -> None:
    res = _stepped(3).ended(3, ["collision: brick_1", "pusher outside"], {"steps": 3})
    assert not res.success
    assert res.reason == "collision: brick_1; pusher outside"
    assert res.details["steps"] == 3 and res.details["face"] == 0  # both sides' details


def test_a_loop_that_stops_before_the_session_is_done_is_unfinished() -> None:
    s = _stepped(2)
    assert not s.done
    res = s.ended(2, [], {"wall_s": 0.1})
    assert not res.success and res.reason == "push not finished after 2 periods"
    assert res.details["wall_s"] == 0.1


def test_a_done_session_keeps_its_own_verdict() -> None:
    s = PushSession(push_plan(), "job-1")
    far = (s.plan.start.x + 0.05, s.plan.start.y, 0.0)  # 50 mm off the plan's start: refused
    s.step(far, s.pusher_start_W, 0.0)
    assert s.done
    res = s.ended(1, [], {"steps": 1})
    assert res == s.result().model_copy(update={"details": {**s.result().details, "steps": 1}})
    assert not res.success and "from the plan's start pose" in res.reason


def test_a_session_reuses_a_controller_built_for_its_push_only() -> None:
    """The band's runs share one controller (its QPs are built once); a controller built for
    other parameters than the session's push is refused."""
    first = PushSession(push_plan(), "job-1")
    again = PushSession(push_plan(), "job-2", controller=first.ctl)
    assert again.ctl is first.ctl
    other = PushController(replace(first.control, H=10))
    with pytest.raises(ValueError, match="other parameters"):
        PushSession(push_plan(), "job-3", controller=other)

"""The servo thread: it follows chunks, and an arm error stops the arm and reaches the caller."""

from __future__ import annotations

import time

import numpy as np
import pytest

from eyerl.hardware import ChunkFollower, ChunkFollowerConfig, FakeArm
from eyerl.hardware.servo_loop import ServoFault, ServoLoop


def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False


def test_follows_chunks_then_holds_when_stale():
    arm = FakeArm(rate_hz=200.0)
    arm.connect()
    follower = ChunkFollower(arm, ChunkFollowerConfig(stale_after=0.5, control_period=1 / 200))
    with ServoLoop(follower, rate_hz=200.0) as loop:
        target = np.zeros((30, 7))
        target[:, 0] = 0.05
        loop.add_chunk(target, time.monotonic())
        assert wait_for(lambda: abs(arm.get_joints()[0] - 0.05) < 1e-3)
        assert wait_for(
            lambda: loop.last_step is not None and loop.last_step.holding
        )  # chunk went stale
        assert loop.cycles > 10


class FailingArm(FakeArm):
    def __init__(self):
        super().__init__(rate_hz=200.0)
        self.stops = 0

    def servo_joints(self, joints):
        raise OSError("RTDE connection lost")

    def stop(self):
        self.stops += 1


def test_arm_error_stops_the_arm_and_is_raised_in_the_caller():
    arm = FailingArm()
    arm.connect()
    loop = ServoLoop(ChunkFollower(arm, ChunkFollowerConfig(control_period=1 / 200)), rate_hz=200.0)
    loop.add_chunk(np.zeros((30, 7)), time.monotonic())
    assert wait_for(lambda: loop.fault is not None)
    assert arm.stops >= 1
    with pytest.raises(ServoFault, match="RTDE connection lost"):
        loop.add_chunk(np.zeros((30, 7)), time.monotonic())
    with pytest.raises(ServoFault):
        loop.close()

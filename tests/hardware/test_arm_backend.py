"""Arm backends: the fake's checks and the real backend's optional dependency."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from eyerl.hardware.arm import ArmBackend, FakeArm, URArm, URArmConfig


def test_fake_arm_integrates_one_period_per_command() -> None:
    arm = FakeArm(rate_hz=500.0)
    with pytest.raises(RuntimeError, match="connect"):
        arm.get_joints()
    arm.connect()
    arm.servo_joints(np.full(6, 0.002))
    assert arm.get_joints() == pytest.approx(np.full(6, 0.002))
    assert arm.velocities[-1] == pytest.approx(np.full(6, 1.0))  # 0.002 rad in 2 ms
    arm.stop()
    assert arm.events == ["servo", "stop"]
    with pytest.raises(ValueError, match="6 joint"):
        arm.servo_joints(np.zeros(7))
    with pytest.raises(ValueError, match="finite"):
        arm.servo_joints(np.array([0, 0, 0, 0, 0, np.inf]))


def test_ur_arm_without_ur_rtde_says_how_to_get_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rtde_control", None)  # import fails as if missing
    arm = URArm(URArmConfig(host="192.0.2.1"))
    assert isinstance(arm, ArmBackend)
    with pytest.raises(ImportError, match=r"eyerl\[robot\]"):
        arm.connect()
    with pytest.raises(RuntimeError, match="not connected"):
        arm.get_joints()


def test_ur_arm_config_validates_servoj_ranges() -> None:
    assert URArmConfig(host="x").period == pytest.approx(0.002)
    with pytest.raises(ValueError, match="lookahead"):
        URArmConfig(host="x", lookahead_time=0.5)
    with pytest.raises(ValueError, match="gain"):
        URArmConfig(host="x", gain=50.0)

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


class _FakeRTDE:
    """Records every call made on a fake RTDE interface; ``fail`` names a method that raises."""

    def __init__(self, calls: list[tuple[str, tuple]], name: str, fail: str | None) -> None:
        self._calls, self._name, self._fail = calls, name, fail

    def __getattr__(self, method: str):
        def call(*args):
            self._calls.append((f"{self._name}.{method}", args))
            if method == self._fail:
                raise RuntimeError(f"{self._name}.{method} failed")
            return [0.1, -0.2, 0.3, -0.4, 0.5, -0.6] if method == "getActualQ" else True

        return call


def _fake_ur_rtde(monkeypatch: pytest.MonkeyPatch, fail: str | None = None) -> list:
    """Install fake ``rtde_control`` / ``rtde_receive`` modules; returns the call log."""
    import types

    calls: list[tuple[str, tuple]] = []
    control = types.ModuleType("rtde_control")
    receive = types.ModuleType("rtde_receive")

    def control_interface(host, frequency):
        calls.append(("RTDEControlInterface", (host, frequency)))
        return _FakeRTDE(calls, "control", fail)

    def receive_interface(host, frequency):
        calls.append(("RTDEReceiveInterface", (host, frequency)))
        return _FakeRTDE(calls, "receive", fail)

    control.RTDEControlInterface = control_interface  # type: ignore[attr-defined]
    receive.RTDEReceiveInterface = receive_interface  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "rtde_control", control)
    monkeypatch.setitem(sys.modules, "rtde_receive", receive)
    return calls


def test_ur_arm_servo_stop_and_disconnect_reach_rtde(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _fake_ur_rtde(monkeypatch)
    config = URArmConfig(host="192.0.2.1", frequency=125.0, lookahead_time=0.05, gain=500.0)
    arm = URArm(config)
    arm.connect()
    assert calls[:2] == [
        ("RTDEReceiveInterface", ("192.0.2.1", 125.0)),
        ("RTDEControlInterface", ("192.0.2.1", 125.0)),
    ]
    assert arm.get_joints() == pytest.approx([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    arm.servo_joints(np.full(6, 0.25))
    assert calls[-1] == ("control.servoJ", ([0.25] * 6, 0.0, 0.0, 1 / 125.0, 0.05, 500.0))
    with pytest.raises(ValueError, match="finite"):  # nothing unchecked reaches servoJ
        arm.servo_joints(np.array([0, 0, 0, 0, 0, np.nan]))
    assert calls[-1][0] == "control.servoJ" and calls[-1][1][0] == [0.25] * 6
    arm.stop()
    assert calls[-1] == ("control.servoStop", (config.stop_deceleration,))
    del calls[:]
    arm.disconnect()
    assert [name for name, _ in calls] == [
        "control.servoStop",
        "control.stopScript",
        "control.disconnect",
        "receive.disconnect",
    ]
    with pytest.raises(RuntimeError, match="not connected"):
        arm.servo_joints(np.zeros(6))


def test_ur_arm_disconnect_runs_every_step_when_one_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _fake_ur_rtde(monkeypatch, fail="servoStop")
    arm = URArm(URArmConfig(host="192.0.2.1"))
    arm.connect()
    del calls[:]
    with pytest.raises(RuntimeError, match="servoStop failed"):
        arm.disconnect()
    names = [name for name, _ in calls]
    assert names == ["control.servoStop", "control.stopScript", "control.disconnect",
                     "receive.disconnect"]  # fmt: skip
    arm.disconnect()  # already closed: nothing more to do

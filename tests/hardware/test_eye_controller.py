"""The eye controller: move -> velocity, EMA smoothing, and the hand delay."""

from __future__ import annotations

import math

import pytest

from eyerl.hardware.eye_controller import EyeController, EyeControllerConfig


class RecordingGimbal:
    def __init__(self, max_rate: float = math.inf):
        self.sent: list[tuple[float, float]] = []
        self.stops = 0
        self.max_rate = max_rate

    def command_velocity(self, az: float, el: float) -> tuple[float, float]:
        clamped = (
            max(-self.max_rate, min(self.max_rate, az)),
            max(-self.max_rate, min(self.max_rate, el)),
        )
        self.sent.append(clamped)
        return clamped

    def read_angles(self) -> tuple[float, float]:
        return 0.0, 0.0

    def stop(self) -> None:
        self.stops += 1


def test_move_becomes_velocity_and_is_smoothed():
    g = RecordingGimbal()
    ctl = EyeController(
        g, EyeControllerConfig(step_period=0.1, gain=1.0, smoothing=0.5), clock=lambda: 0.0
    )
    ctl.act(0.1, 0.0)  # 0.1 rad in one 0.1 s step: 1 rad/s target
    ctl.act(0.1, 0.0)
    ctl.act(0.0, -0.2)
    assert g.sent[0] == pytest.approx((0.5, 0.0))
    assert g.sent[1] == pytest.approx((0.75, 0.0))
    assert g.sent[2] == pytest.approx((0.375, -1.0))


def test_no_smoothing_and_gimbal_clamps():
    g = RecordingGimbal(max_rate=2.0)
    ctl = EyeController(g, EyeControllerConfig(step_period=0.05, smoothing=1.0), clock=lambda: 0.0)
    assert ctl.act(0.5, 0.0) == (2.0, 0.0)  # 10 rad/s asked, the gimbal's clamp wins


def test_hand_waits_for_the_eye():
    now = [0.0]
    g = RecordingGimbal()
    ctl = EyeController(g, EyeControllerConfig(hand_delay=2.0), clock=lambda: now[0])
    ctl.reset()
    assert g.stops == 1 and not ctl.hand_enabled()
    now[0] = 1.9
    assert not ctl.hand_enabled()
    now[0] = 2.0
    assert ctl.hand_enabled()


def test_bad_config():
    with pytest.raises(ValueError, match="smoothing"):
        EyeControllerConfig(smoothing=0.0)

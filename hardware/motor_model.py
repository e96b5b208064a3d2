"""A simulated motor: what a BLDC servo does with the commands of :mod:`eyerl.hardware.codec`.

Pure state and physics, no I/O and no clock of its own: the caller passes elapsed time to
:meth:`MotorModel.advance`. The motor follows its speed or position target under its own speed
and acceleration limits, the way a motor driver's speed and position loops do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .codec import (
    Ack,
    AngleReading,
    Command,
    CommandKind,
    MotorStatus,
    Off,
    ReadAngle,
    Reply,
    Run,
    SetPosition,
    SetVelocity,
    Stop,
)

__all__ = ["MotorModel", "SimMotorConfig"]

_SUBSTEP = 1e-3  # s; integration step, fine enough for the limits used here


@dataclass(frozen=True)
class SimMotorConfig:
    """A simulated motor.

    max_speed: rad/s the driver never exceeds. max_accel: rad/s^2 for every speed change,
    including stops. initial_angle: rad (motor frame). initial_speed: rad/s the motor is
    already turning at (a command left by an earlier process). temperature: deg C reported in
    status.
    encoder_bits: resolution of the single-turn encoder count in status replies.
    """

    max_speed: float = 12.0
    max_accel: float = 200.0
    initial_angle: float = 0.0
    initial_speed: float = 0.0
    temperature: float = 35.0
    encoder_bits: int = 16

    def __post_init__(self) -> None:
        if not (self.max_speed > 0 and self.max_accel > 0):
            raise ValueError("max_speed and max_accel must be positive")
        if not 1 <= self.encoder_bits <= 16:
            raise ValueError("encoder_bits must be 1..16 (the status field is 16 bits)")


class MotorModel:
    """State of one motor: ``angle`` (rad), ``speed`` (rad/s), ``enabled`` and its target.

    Off disables the motor (it coasts down at ``max_accel`` and ignores control commands
    until Run); Stop sets a zero-speed target; SetVelocity and SetPosition set targets that are
    clamped to ``max_speed``.
    """

    def __init__(self, config: SimMotorConfig = SimMotorConfig()) -> None:
        self.config = config
        self.angle = config.initial_angle
        self.speed = config.initial_speed
        self.enabled = True
        self.target_speed = config.initial_speed
        self.target_angle: float | None = None  # None: speed mode
        self.position_speed_limit = config.max_speed
        self.last_acceleration = 0.0

    def apply(self, command: Command) -> None:
        """Take a command (reads change nothing)."""
        if isinstance(command, Run):
            self.enabled = True
        elif isinstance(command, Off):
            self.enabled = False
            self._hold_speed(0.0)
        elif isinstance(command, Stop):
            self._hold_speed(0.0)
        elif isinstance(command, SetVelocity) and self.enabled:
            self._hold_speed(command.rate)
        elif isinstance(command, SetPosition) and self.enabled:
            self.target_angle = command.angle
            self.position_speed_limit = min(abs(command.max_rate), self.config.max_speed)

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds (>= 0) in sub-steps of at most 1 ms."""
        if dt <= 0:
            return
        steps = max(1, math.ceil(dt / _SUBSTEP))
        h = dt / steps
        for _ in range(steps):
            self._step(h)

    def reply_to(self, motor_id: int, command: Command) -> Reply:
        """The reply a real motor sends after taking ``command``."""
        if command.kind in (CommandKind.RUN, CommandKind.OFF, CommandKind.STOP):
            return Ack(motor_id, command.kind)
        if isinstance(command, ReadAngle):
            return AngleReading(motor_id, self.angle)
        counts = 1 << self.config.encoder_bits
        encoder = int((self.angle % math.tau) / math.tau * counts) % counts
        current = round(max(-1.0, min(1.0, self.last_acceleration / self.config.max_accel)) * 2000)
        return MotorStatus(
            motor_id, command.kind, self.config.temperature, current, self.speed, encoder
        )

    def _hold_speed(self, rate: float) -> None:
        self.target_angle = None
        limit = self.config.max_speed
        self.target_speed = max(-limit, min(limit, rate))

    def _step(self, h: float) -> None:
        accel = self.config.max_accel
        if self.target_angle is None:
            desired = self.target_speed
        else:
            error = self.target_angle - self.angle
            # Fastest speed from which the motor can still brake to a stop at the target.
            reach = min(
                self.position_speed_limit, math.sqrt(2 * accel * abs(error)), abs(error) / h
            )
            desired = math.copysign(reach, error)
        change = max(-accel * h, min(accel * h, desired - self.speed))
        self.last_acceleration = change / h
        self.speed += change
        self.angle += self.speed * h

"""The eye controller: policy actions -> smoothed velocity commands for the gimbal.

Each env step the policy picks a discrete move (delta azimuth, delta elevation, radians). The
controller turns it into the velocity that covers the move in one env step (times a gain),
smooths successive velocities with an exponential moving average, and sends them through the
gimbal, which clamps them to its limits. It also tracks how long the eye has been running, so
the hand can be held back for an initial search period.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


class VelocityGimbal(Protocol):
    def command_velocity(
        self, azimuth_rate: float, elevation_rate: float
    ) -> tuple[float, float]: ...

    def read_angles(self) -> tuple[float, float]: ...

    def stop(self) -> None: ...


@dataclass(frozen=True)
class EyeControllerConfig:
    """Args:
    step_period: seconds per env step (the paper's env runs at 15 Hz).
    gain: velocity = gain * move / step_period.
    smoothing: EMA weight of the newest velocity, v <- a v_new + (1 - a) v (paper 0.05,
        released code 0.5; 1 disables smoothing).
    hand_delay: seconds after start before :meth:`EyeController.hand_enabled` is True (the
        eye searches first).
    """

    step_period: float = 1 / 15
    gain: float = 1.0
    smoothing: float = 0.5
    hand_delay: float = 2.0

    def __post_init__(self) -> None:
        if (
            self.step_period <= 0
            or self.gain <= 0
            or not 0 < self.smoothing <= 1
            or self.hand_delay < 0
        ):
            raise ValueError(
                f"EyeControllerConfig: need step_period, gain > 0, 0 < smoothing <= 1, hand_delay >= 0; got {self}"
            )


class EyeController:
    """Sends one smoothed velocity command per env step.

    Args:
        gimbal: anything with ``command_velocity``, ``read_angles`` and ``stop`` (a
            :class:`~eyerl.hardware.Gimbal` or a fake).
        config: :class:`EyeControllerConfig`.
        clock: monotonic time in seconds (injectable for tests).
    """

    def __init__(
        self,
        gimbal: VelocityGimbal,
        config: EyeControllerConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.gimbal = gimbal
        self.config = config or EyeControllerConfig()
        self.clock = clock
        self.velocity = (0.0, 0.0)
        self._start: float | None = None

    def reset(self) -> None:
        """Stop the eye and restart the hand-delay timer."""
        self.gimbal.stop()
        self.velocity = (0.0, 0.0)
        self._start = self.clock()

    def act(self, delta_azimuth: float, delta_elevation: float) -> tuple[float, float]:
        """Command the move for this step; returns the (clamped) rates the gimbal sent, rad/s."""
        if self._start is None:
            self._start = self.clock()
        cfg = self.config
        target = (
            cfg.gain * delta_azimuth / cfg.step_period,
            cfg.gain * delta_elevation / cfg.step_period,
        )
        a = cfg.smoothing
        self.velocity = (
            a * target[0] + (1 - a) * self.velocity[0],
            a * target[1] + (1 - a) * self.velocity[1],
        )
        return self.gimbal.command_velocity(*self.velocity)

    def hand_enabled(self) -> bool:
        """True once the eye has run for ``hand_delay`` seconds since the last reset."""
        return self._start is not None and self.clock() - self._start >= self.config.hand_delay

    def stop(self) -> None:
        self.velocity = (0.0, 0.0)
        self.gimbal.stop()

"""The eye gimbal: an azimuth and an elevation motor behind one safe velocity interface.

Angles and rates are in the world convention (docs/conventions.md): azimuth is a rotation
about +z, positive turning *left*; elevation positive looks *up*; radians and rad/s. Each axis
maps to its motor through a sign and a zero offset (:class:`AxisConfig`).

Safety rules this layer enforces (there is no smoothing here; smoothing belongs to the caller):

* every velocity sent is clamped to the axis' rate limit and to its soft position limits;
* a watchdog thread stops both motors when no command arrives for ``watchdog_timeout``;
* a lost, late or garbled reply, or a failing bus, puts the gimbal in a fault state: both
  motors are stopped at once and the fault (:class:`GimbalFault`) is raised in the caller's
  thread, now or on its next call; it stays until :meth:`Gimbal.clear_fault`.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import can
import serial

from .codec import (
    AngleReading,
    CanCodec,
    Command,
    FrameError,
    ReadAngle,
    Reply,
    Run,
    SerialCodec,
    SetVelocity,
    Stop,
)
from .lk_tech import LKCanCodec, LKSerialCodec
from .transports import CanTransport, LinkError, MotorLink, SerialTransport

__all__ = ["AxisConfig", "Gimbal", "GimbalConfig", "GimbalFault", "clamp_rate"]

_COMM_ERRORS = (LinkError, FrameError)


@dataclass(frozen=True)
class AxisConfig:
    """One gimbal axis (all angles in radians, rates in rad/s).

    sign: +1 or -1; the direction of the motor's positive rotation relative to the world
    axis. zero_offset: the motor's own angle (rad) when the axis points at world zero.
    min_angle, max_angle: soft limits in the world convention. max_rate: largest |rate|
    ever sent.
    """

    sign: int = 1
    zero_offset: float = 0.0
    min_angle: float = -math.radians(150.0)
    max_angle: float = math.radians(150.0)
    max_rate: float = 2 * math.pi

    def __post_init__(self) -> None:
        if self.sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {self.sign}")
        if not self.min_angle < self.max_angle:
            raise ValueError("min_angle must be below max_angle")
        if not self.max_rate > 0:
            raise ValueError("max_rate must be positive")

    def to_world(self, motor_angle: float) -> float:
        return self.sign * (motor_angle - self.zero_offset)

    def to_motor(self, world_angle: float) -> float:
        return self.zero_offset + self.sign * world_angle


def clamp_rate(axis: AxisConfig, angle: float, rate: float, horizon: float) -> float:
    """Clamp a world ``rate`` (rad/s) at world ``angle`` (rad) for axis limits.

    Limits |rate| to ``max_rate``, and the rate towards a soft limit to distance / ``horizon``
    (s), so that the command, left standing for ``horizon`` seconds, ends at the limit and not
    beyond it. Outside the limits only rates back towards the range pass.
    """
    rate = max(-axis.max_rate, min(axis.max_rate, rate))
    rate = min(rate, max(0.0, (axis.max_angle - angle) / horizon))
    return max(rate, min(0.0, (axis.min_angle - angle) / horizon))


@dataclass(frozen=True)
class GimbalConfig:
    """Gimbal limits and timing.

    watchdog_timeout: s without a command before both motors are stopped; also the horizon
    of the soft-limit clamp (a standing command cannot pass a limit before the watchdog stops
    it). reply_timeout: s to wait for each motor's reply before declaring a fault.
    """

    azimuth: AxisConfig = field(default_factory=AxisConfig)
    elevation: AxisConfig = field(
        default_factory=lambda: AxisConfig(
            min_angle=-math.radians(60.0), max_angle=math.radians(60.0)
        )
    )
    watchdog_timeout: float = 0.5
    reply_timeout: float = 0.02

    def __post_init__(self) -> None:
        if not 0 < self.reply_timeout < self.watchdog_timeout:
            raise ValueError("need 0 < reply_timeout < watchdog_timeout")


class GimbalFault(RuntimeError):
    """The gimbal lost contact with a motor (or got garbage) and stopped both motors.

    ``__cause__`` is the underlying error; ``stop_errors`` lists errors met while stopping.
    """

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.stop_errors: list[Exception] = []


class Gimbal:
    """Azimuth + elevation motors on one :class:`MotorLink` (see the module docstring).

    The constructor enables both motors and reads their angles; if that fails the link is
    closed and :class:`GimbalFault` is raised.
    """

    def __init__(
        self,
        link: MotorLink[Any],
        *,
        azimuth_id: int = 1,
        elevation_id: int = 2,
        config: GimbalConfig | None = None,
    ) -> None:
        self.link = link
        self.config = config or GimbalConfig()
        self._axes = ((azimuth_id, self.config.azimuth), (elevation_id, self.config.elevation))
        self.watchdog_trips = 0
        self.last_rates = (0.0, 0.0)  # world rates last sent, rad/s
        self._io = threading.Lock()
        self._fault: GimbalFault | None = None
        self._fault_reported = False
        self._armed = False
        self._last_command = time.monotonic()
        self._closed = threading.Event()
        try:
            with self._faults_on_error():
                self._exchange_all(Run())
                self._read_world_angles()
        except GimbalFault:
            link.close()
            raise
        self._watchdog = threading.Thread(target=self._watch, name="gimbal-watchdog", daemon=True)
        self._watchdog.start()

    @classmethod
    def from_can(
        cls,
        channel: str,
        interface: str = "virtual",
        azimuth_id: int = 1,
        elevation_id: int = 2,
        *,
        config: GimbalConfig | None = None,
        codec: CanCodec | None = None,
        bitrate: int | None = None,
    ) -> Gimbal:
        """A gimbal on a python-can bus; ``codec`` defaults to LK-TECH over CAN."""
        codec = codec or LKCanCodec()
        options: dict[str, Any] = {} if bitrate is None else {"bitrate": bitrate}
        filters = codec.reply_filters((azimuth_id, elevation_id))
        bus = can.Bus(interface=interface, channel=channel, can_filters=filters, **options)
        link = MotorLink(codec, CanTransport(bus))
        return cls(link, azimuth_id=azimuth_id, elevation_id=elevation_id, config=config)

    @classmethod
    def from_serial(
        cls,
        port: str,
        *,
        baudrate: int = 2_000_000,
        azimuth_id: int = 1,
        elevation_id: int = 2,
        config: GimbalConfig | None = None,
        codec: SerialCodec | None = None,
    ) -> Gimbal:
        """A gimbal on RS-485; ``port`` is a device path or any pyserial URL."""
        codec = codec or LKSerialCodec()
        stream = serial.serial_for_url(port, baudrate=baudrate, timeout=0.002)
        link = MotorLink(codec, SerialTransport(stream, codec))
        return cls(link, azimuth_id=azimuth_id, elevation_id=elevation_id, config=config)

    # --- commands (caller's thread) --------------------------------------------------------

    @property
    def fault(self) -> GimbalFault | None:
        """The pending fault, if any (it is also raised by the next call)."""
        return self._fault

    def command_velocity(self, azimuth_rate: float, elevation_rate: float) -> tuple[float, float]:
        """Drive both axes at world rates (rad/s), clamped; returns the rates actually sent."""
        if not (math.isfinite(azimuth_rate) and math.isfinite(elevation_rate)):
            raise ValueError(f"rates must be finite, got ({azimuth_rate}, {elevation_rate})")
        horizon = self.config.watchdog_timeout
        with self._io, self._faults_on_error():
            angles = self._read_world_angles()
            requested = (azimuth_rate, elevation_rate)
            az, el = (
                clamp_rate(axis, angle, rate, horizon)
                for (_, axis), angle, rate in zip(self._axes, angles, requested, strict=True)
            )
            for (motor_id, axis), rate in zip(self._axes, (az, el), strict=True):
                self._exchange(motor_id, SetVelocity(axis.sign * rate))
            self.last_rates = (az, el)
            self._last_command = time.monotonic()
            self._armed = True
        return az, el

    def read_angles(self) -> tuple[float, float]:
        """(azimuth, elevation) in radians, world convention."""
        with self._io, self._faults_on_error():
            return self._read_world_angles()

    def stop(self) -> None:
        """Stop both motors (a later command moves them again).

        In the fault state it still tries to stop them, then raises the fault.
        """
        with self._io:
            self._last_command = time.monotonic()
            if self._fault is not None:
                self._fault.stop_errors += self._stop_quietly()
            else:
                with self._faults_on_error():
                    self._armed = False
                    self._exchange_all(Stop())
        self._raise_pending()

    def clear_fault(self) -> None:
        """Leave the fault state: discard pending input, enable and read both motors."""
        with self._io:
            self._fault, self._fault_reported = None, False
            self.link.flush()
            with self._faults_on_error():
                self._exchange_all(Run())
                self._read_world_angles()

    def close(self) -> None:
        """Stop the watchdog and both motors and close the link.

        Raises a fault that was never reported to the caller (e.g. one the watchdog met).
        """
        if self._closed.is_set():
            return
        self._closed.set()
        self._watchdog.join(timeout=2.0)
        with self._io:
            errors = self._stop_quietly()
            if errors and self._fault is None:
                self._enter_fault(errors[0], stop=False)
            self.link.close()
        if not self._fault_reported:
            self._raise_pending()

    def __enter__(self) -> Gimbal:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except GimbalFault:
            pass  # the exception already propagating takes precedence

    # --- internals (callers hold self._io) --------------------------------------------------

    def _exchange(self, motor_id: int, command: Command) -> Reply:
        return self.link.request(motor_id, command, self.config.reply_timeout)

    def _exchange_all(self, command: Command) -> None:
        for motor_id, _ in self._axes:
            self._exchange(motor_id, command)

    def _read_world_angles(self) -> tuple[float, float]:
        angles = []
        for motor_id, axis in self._axes:
            reply = self._exchange(motor_id, ReadAngle())
            if not isinstance(reply, AngleReading):
                raise FrameError(f"motor {motor_id} answered read_angle without an angle")
            angles.append(axis.to_world(reply.angle))
        return angles[0], angles[1]

    @contextlib.contextmanager
    def _faults_on_error(self) -> Iterator[None]:
        """Raise a pending fault; turn any link error in the block into a new fault."""
        self._raise_pending()
        try:
            yield
        except _COMM_ERRORS as error:
            fault = self._enter_fault(error)
            self._fault_reported = True
            raise fault from error

    def _enter_fault(self, error: Exception, *, stop: bool = True) -> GimbalFault:
        fault = GimbalFault(f"gimbal fault, motors stopped: {error}")
        fault.__cause__ = error
        self._fault, self._fault_reported = fault, False
        if stop:
            fault.stop_errors = self._stop_quietly()
        return fault

    def _stop_quietly(self) -> list[Exception]:
        """Try to stop both motors whatever happens; return the errors met."""
        self._armed = False
        errors: list[Exception] = []
        try:
            self.link.flush()
        except _COMM_ERRORS as error:
            errors.append(error)
        for motor_id, _ in self._axes:
            try:
                self._exchange(motor_id, Stop())
            except _COMM_ERRORS as error:
                errors.append(error)
        return errors

    def _raise_pending(self) -> None:
        if self._fault is not None:
            self._fault_reported = True
            raise self._fault

    def _watch(self) -> None:
        """Watchdog thread: stop both motors once per silence longer than watchdog_timeout."""
        timeout = self.config.watchdog_timeout
        period = min(0.005, timeout / 20)
        try:
            while not self._closed.wait(period):
                if not self._armed or time.monotonic() - self._last_command < timeout:
                    continue
                with self._io:
                    if not self._armed or time.monotonic() - self._last_command < timeout:
                        continue
                    self.watchdog_trips += 1
                    errors = self._stop_quietly()
                    if errors and self._fault is None:
                        self._enter_fault(errors[0])  # stops again, then waits for the caller
        except BaseException as error:  # a dead watchdog is a fault the caller must see
            if self._fault is None:
                self._enter_fault(RuntimeError(f"gimbal watchdog died: {error!r}"), stop=False)
            raise

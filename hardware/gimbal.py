"""The eye gimbal: an azimuth and an elevation motor behind one safe velocity interface.

Angles and rates are in the world convention (docs/conventions.md): azimuth is a rotation
about +z, positive turning *left*; elevation positive looks *up*; radians and rad/s. Each axis
maps to its motor through a sign and a zero offset (:class:`AxisConfig`).

Safety rules this layer enforces (there is no smoothing here; smoothing belongs to the caller):

* it opens (and leaves a fault) in a safe state: Stop, a zero velocity that replaces whatever
  target a crashed process left behind (LK-TECH's Run resumes the mode held before a Stop),
  then Run, then both motors' angles and speeds are read;
* every velocity sent is clamped to the axis' rate limit and to its soft position limits;
* a watchdog thread stops both motors when no command arrives for ``watchdog_timeout``; it is
  armed before the first byte of a velocity command goes out, and no error stops it;
* a lost, late or garbled reply, a failing bus, or any other error in the middle of a command
  puts the gimbal in a fault state (or, for a non-bus error, stops it): both motors are sent
  Stop at once and the fault (:class:`GimbalFault`) is raised in the caller's thread, now or
  on its next call; its message says which Stops went out and were acknowledged; it stays
  until :meth:`Gimbal.clear_fault` succeeds.

The watchdog lives in this process: a process killed outright leaves the motors at their last
command. The LK-TECH command set this driver speaks has no stop-on-silence setting it can
rely on (see docs/reliability.md); :class:`eyerl.hardware.guardian.StopGuardian` is a watchdog
in a separate process for that case.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, TypeVar

import can
import serial

from .codec import (
    AngleReading,
    CanCodec,
    Command,
    FrameError,
    MotorStatus,
    ReadAngle,
    ReadStatus,
    Reply,
    Run,
    SerialCodec,
    SetVelocity,
    Stop,
)
from .lk_tech import LKCanCodec, LKSerialCodec
from .transports import CanTransport, LinkError, MotorLink, ReplyTimeout, SerialTransport

__all__ = ["AxisConfig", "Gimbal", "GimbalConfig", "GimbalFault", "clamp_rate"]

_COMM_ERRORS = (LinkError, FrameError)
ReplyT = TypeVar("ReplyT", AngleReading, MotorStatus)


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


@dataclass
class StopReport:
    """What one attempt to stop both motors achieved: motor ids whose Stop was acknowledged,
    sent without a reply, or could not be sent; and the errors met on the way."""

    acknowledged: list[int] = field(default_factory=list)
    unanswered: list[int] = field(default_factory=list)
    unsent: list[int] = field(default_factory=list)
    errors: list[Exception] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every motor acknowledged its Stop (perhaps on the second try)."""
        return not (self.unanswered or self.unsent)

    def describe(self) -> str:
        """E.g. "Stop acknowledged by motor 1; Stop sent to motor 2, no reply"."""
        parts = []
        if self.acknowledged:
            parts.append(f"Stop acknowledged by motor {_ids(self.acknowledged)}")
        if self.unanswered:
            parts.append(f"Stop sent to motor {_ids(self.unanswered)}, no reply")
        if self.unsent:
            parts.append(f"Stop could NOT be sent to motor {_ids(self.unsent)}")
        return "; ".join(parts) or "no Stop sent"


def _ids(motor_ids: list[int]) -> str:
    return ", ".join(str(i) for i in motor_ids)


class Gimbal:
    """Azimuth + elevation motors on one :class:`MotorLink` (see the module docstring).

    The constructor brings both motors to a safe state (stopped, zero velocity target,
    enabled) and reads their angles and speeds (``startup_state``); if that fails the link is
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
        self.startup_state: tuple[tuple[float, float], tuple[float, float]] | None = None
        try:
            with self._faults_on_error():
                self.startup_state = self._enter_safe_state()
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
            # Armed before the first byte: if this thread dies half-way (any exception,
            # Ctrl-C), the watchdog still stops the motor that already got its command.
            self._last_command = time.monotonic()
            self._armed = True
            try:
                for (motor_id, axis), rate in zip(self._axes, (az, el), strict=True):
                    self._exchange(motor_id, SetVelocity(axis.sign * rate))
            except _COMM_ERRORS:
                raise  # _faults_on_error stops both motors and enters the fault state
            except BaseException:
                self._stop_quietly()  # not a bus fault: stop now rather than at the watchdog
                raise
            self.last_rates = (az, el)
            self._last_command = time.monotonic()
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
                self._fault.stop_errors += self._stop_quietly().errors
            else:
                with self._faults_on_error():
                    self._exchange_all(Stop())
                    self._armed = False  # only now: an interrupted stop leaves the watchdog on
        self._raise_pending()

    def clear_fault(self) -> None:
        """Leave the fault state: discard pending input and bring both motors back to the safe
        state of the constructor. If that fails the gimbal stays (or enters) the fault state
        and the new fault is raised."""
        with self._io:
            with self._faults_on_error(raise_pending=False):
                self.link.flush()
                self._enter_safe_state()
            self._fault, self._fault_reported = None, False

    def close(self) -> None:
        """Stop the watchdog and both motors and close the link.

        Raises a fault that was never reported to the caller (e.g. one the watchdog met).
        """
        if self._closed.is_set():
            return
        self._closed.set()
        self._watchdog.join(timeout=2.0)
        with self._io:
            report = self._stop_quietly()
            try:
                self.link.close()
            except Exception as error:  # the port is gone either way; report it below
                report.errors.append(error)
                if self._fault is None:
                    self._enter_fault(error, report)
            if not report.complete and self._fault is None:
                self._enter_fault(report.errors[0], report)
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

    def _enter_safe_state(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Stop, zero the velocity target, enable; return ((az, el) rad, (az, el) rad/s).

        The zero velocity comes before Run so that Run (which on LK-TECH resumes the control
        mode held before a Stop) cannot bring back a command left by an earlier process.
        """
        self._armed = False
        self._exchange_all(Stop())
        self._exchange_all(SetVelocity(0.0))
        self._exchange_all(Run())
        self.last_rates = (0.0, 0.0)
        return self._read_world_angles(), self._read_world_speeds()

    def _read_world_speeds(self) -> tuple[float, float]:
        """Both axes' speeds in the world convention, rad/s (from a status read)."""
        az, el = (
            axis.sign * self._read(motor_id, ReadStatus(), MotorStatus).speed
            for motor_id, axis in self._axes
        )
        return az, el

    def _read_world_angles(self) -> tuple[float, float]:
        """Both axes' angles in the world convention, rad."""
        az, el = (
            axis.to_world(self._read(motor_id, ReadAngle(), AngleReading).angle)
            for motor_id, axis in self._axes
        )
        return az, el

    def _read(self, motor_id: int, command: Command, expected: type[ReplyT]) -> ReplyT:
        reply = self._exchange(motor_id, command)
        if not isinstance(reply, expected):
            raise FrameError(f"motor {motor_id} answered {command.kind.value} with {reply}")
        return reply

    @contextlib.contextmanager
    def _faults_on_error(self, *, raise_pending: bool = True) -> Iterator[None]:
        """Raise a pending fault; turn any link error in the block into a new fault."""
        if raise_pending:
            self._raise_pending()
        try:
            yield
        except _COMM_ERRORS as error:
            fault = self._enter_fault(error)
            self._fault_reported = True
            raise fault from error

    def _enter_fault(self, error: Exception, report: StopReport | None = None) -> GimbalFault:
        """Stop both motors (unless ``report`` says how that already went) and hold a fault
        worded by what was actually sent."""
        report = report if report is not None else self._stop_quietly()
        fault = GimbalFault(f"gimbal fault: {error}; {report.describe()}")
        fault.__cause__ = error
        fault.stop_errors = report.errors
        self._fault, self._fault_reported = fault, False
        return fault

    def _stop_quietly(self) -> StopReport:
        """Send Stop to both motors whatever happens (nothing raised); say what was sent.

        Stops go out before the input is flushed, so a failing flush cannot prevent them; a
        Stop left unanswered is sent once more after the flush.
        """
        report = StopReport()
        self._stop_round([motor_id for motor_id, _ in self._axes], report)
        if report.unanswered or report.unsent:
            try:
                self.link.flush()
            except Exception as error:
                report.errors.append(error)
            retry, report.unanswered, report.unsent = report.unanswered + report.unsent, [], []
            self._stop_round(retry, report)
        self._armed = False  # only now: a stop interrupted half-way leaves the watchdog on
        return report

    def _stop_round(self, motor_ids: list[int], report: StopReport) -> None:
        """One Stop to each of ``motor_ids``. On CAN both go out back to back (arbitration
        keeps the replies apart); RS-485 is half duplex, so a reply could collide with the
        next command: there each Stop waits for its reply (at most reply_timeout)."""
        if isinstance(self.link.transport, CanTransport):
            self._stop_together(motor_ids, report)
        else:
            for motor_id in motor_ids:
                self._stop_together([motor_id], report)

    def _stop_together(self, motor_ids: list[int], report: StopReport) -> None:
        """Send Stop to ``motor_ids``, then collect their replies; record outcomes in report."""
        deadline = time.monotonic() + self.config.reply_timeout
        sent = {}
        for motor_id in motor_ids:
            try:
                self.link.send(motor_id, Stop())
                sent[motor_id] = Stop()
            except Exception as error:  # whatever the bus raises, the other motor still gets Stop
                report.unsent.append(motor_id)
                report.errors.append(error)
        if not sent:
            return
        try:
            answered, errors = self.link.await_replies(sent, deadline)
        except Exception as error:
            answered, errors = set(), [error]
        report.errors += errors
        for motor_id in sent:
            (report.acknowledged if motor_id in answered else report.unanswered).append(motor_id)
        if len(sent) > len(answered) and not errors:
            report.errors.append(
                ReplyTimeout(
                    f"motor {_ids([m for m in sent if m not in answered])} sent no reply to "
                    f"stop within {self.config.reply_timeout * 1e3:.0f} ms"
                )
            )

    def _raise_pending(self) -> None:
        if self._fault is not None:
            self._fault_reported = True
            raise self._fault

    def _watch(self) -> None:
        """Watchdog thread: stop both motors once per silence longer than watchdog_timeout.

        Nothing ends it but close(): an error in one round is recorded as a fault (the caller
        sees it) and the next round runs as usual.
        """
        timeout = self.config.watchdog_timeout
        period = min(0.005, timeout / 20)
        while not self._closed.wait(period):
            try:
                self._watch_once(timeout)
            except Exception as error:
                with self._io:
                    if self._fault is None:
                        self._enter_fault(RuntimeError(f"gimbal watchdog round failed: {error!r}"))

    def _watch_once(self, timeout: float) -> None:
        if not self._armed or time.monotonic() - self._last_command < timeout:
            return
        with self._io:
            if not self._armed or time.monotonic() - self._last_command < timeout:
                return
            self.watchdog_trips += 1
            report = self._stop_quietly()
            if not report.complete and self._fault is None:
                self._enter_fault(report.errors[0], report)  # waits for the caller

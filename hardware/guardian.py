"""A watchdog outside the driver's process: it stops the motors when the driver dies or hangs.

The gimbal's own watchdog is a thread of the driver's process: a process killed outright
(SIGKILL, the OOM killer, a segfault in native code) or frozen (a debugger, a stuck GIL) leaves
both motors at their last command. The LK-TECH command set the drivers speak (see
:mod:`eyerl.hardware.lk_tech` and docs/reliability.md) has no stop-on-silence setting eyerl can
rely on, so :class:`StopGuardian` runs a second process that listens for heartbeats over a pipe
and, when they stop for ``timeout`` seconds or the pipe closes (the driver is gone), opens its
own link to the bus and sends Stop to every motor.

    guardian = StopGuardian(functools.partial(serial_link, "/dev/ttyUSB0"), (1, 2))
    gimbal = Gimbal.from_serial("/dev/ttyUSB0")
    ...
    gimbal.command_velocity(az, el)
    guardian.beat()            # with every command
    ...
    guardian.close()

The guardian needs a bus it can reach from another process: socketcan (several processes may
share a CAN interface) or a serial port (opened only once the driver has gone silent). It is
forked on POSIX (nothing to import, so it is up at once; it touches nothing but its own link).
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

from .codec import Stop
from .transports import MotorLink

__all__ = ["StopGuardian", "can_link", "serial_link"]

LinkFactory = Callable[[], MotorLink[Any]]


def serial_link(port: str, baudrate: int = 2_000_000) -> MotorLink[Any]:
    """An LK-TECH RS-485 link on ``port`` (for :class:`StopGuardian`; picklable by partial)."""
    import serial

    from .lk_tech import LKSerialCodec
    from .transports import SerialTransport

    codec = LKSerialCodec()
    stream = serial.serial_for_url(port, baudrate=baudrate, timeout=0.002)
    return MotorLink(codec, SerialTransport(stream, codec))


def can_link(channel: str, interface: str = "socketcan") -> MotorLink[Any]:
    """An LK-TECH CAN link (for :class:`StopGuardian`; python-can's virtual bus is per process,
    so this is for a real interface such as socketcan)."""
    import can

    from .lk_tech import LKCanCodec
    from .transports import CanTransport

    return MotorLink(LKCanCodec(), CanTransport(can.Bus(interface=interface, channel=channel)))


def _stop_all(open_link: LinkFactory, motor_ids: Sequence[int]) -> int:
    """Open a link and send Stop to every motor (replies are not awaited); returns how many
    Stops went out."""
    sent = 0
    try:
        link = open_link()
    except Exception as error:
        print(f"eyerl guardian: cannot open the motor link: {error}", file=sys.stderr)
        return 0
    try:
        for motor_id in motor_ids:
            try:
                link.send(motor_id, Stop())
                sent += 1
            except Exception as error:
                print(f"eyerl guardian: Stop to motor {motor_id} failed: {error}", file=sys.stderr)
    finally:
        try:
            link.close()
        except Exception:
            pass  # the Stops are out; nothing more to do for a closing port
    return sent


def _guard(
    beats: Connection,
    other_end: Connection,
    open_link: LinkFactory,
    motor_ids: Sequence[int],
    timeout: float,
) -> None:
    """The guardian process: stop the motors after ``timeout`` s without a beat (once per
    silence) and when the driver's end of the pipe closes (then exit)."""
    other_end.close()  # else this process would hold the driver's end open and never see EOF
    last, armed = time.monotonic(), False
    while True:
        if beats.poll(min(0.01, timeout / 10)):
            try:
                message = beats.recv_bytes()
            except (EOFError, OSError):  # the driver is gone
                _stop_all(open_link, motor_ids)
                return
            if message == b"quit":
                return
            last, armed = time.monotonic(), True
        elif armed and time.monotonic() - last > timeout:
            _stop_all(open_link, motor_ids)
            armed = False


class StopGuardian:
    """Stops ``motor_ids`` from another process when :meth:`beat` is not called for ``timeout``
    seconds, or when this process ends without :meth:`close` (see the module docstring).

    ``open_link`` builds the guardian's own link (e.g. ``functools.partial(serial_link, port)``);
    it is called in the guardian process only when it has to stop the motors.
    """

    def __init__(
        self, open_link: LinkFactory, motor_ids: Sequence[int] = (1, 2), *, timeout: float = 0.5
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"StopGuardian: timeout must be positive, got {timeout}")
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        ours, theirs = context.Pipe(duplex=False)[::-1]  # (send end, receive end)
        self._beats = ours
        self.process = context.Process(  # type: ignore[attr-defined]
            target=_guard,
            args=(theirs, ours, open_link, tuple(motor_ids), timeout),
            name="eyerl-stop-guardian",
            daemon=False,  # it must outlive a driver that dies
        )
        self.process.start()
        theirs.close()

    def beat(self) -> None:
        """Tell the guardian this process is alive and in control (call with every command)."""
        self._beats.send_bytes(b"b")

    def close(self) -> None:
        """End the guardian without stopping anything (the driver stops its own motors)."""
        if self.process.is_alive():
            try:
                self._beats.send_bytes(b"quit")
            except OSError:
                pass
            self.process.join(timeout=2.0)
        self._beats.close()

    def __enter__(self) -> StopGuardian:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

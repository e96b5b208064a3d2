"""Transports (CAN through python-can, RS-485 through pyserial) and the request/reply link.

A transport moves whole frames: ``send(frame)`` and ``receive(timeout) -> frame | None``, where
``None`` means nothing arrived within ``timeout`` seconds. Every receive has a deadline, so no
caller can block forever. :class:`MotorLink` pairs a codec with a transport and turns
"send a command, wait for the matching reply" into one call.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Generic, Protocol, TypeVar

try:  # pyserial's POSIX port raises termios.error (not an OSError) from a few calls
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - Windows

    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass


import can

from .codec import (
    CanFrame,
    Command,
    FrameError,
    LengthError,
    MotorCodec,
    Reply,
    SerialCodec,
)

__all__ = [
    "ByteStream",
    "CanTransport",
    "LinkError",
    "MotorLink",
    "ReplyTimeout",
    "SerialTransport",
    "Transport",
    "TransportError",
]

FrameT = TypeVar("FrameT")
_PORT_ERRORS = (OSError, _TermiosError)  # what a serial port raises (SerialException is OSError)
_MAX_OVERDUE_FRAMES = 8  # frames read past a deadline before giving up (a chatty bus)


class LinkError(Exception):
    """Communication with a motor failed (base class)."""


class ReplyTimeout(LinkError):
    """No matching reply arrived before the deadline."""


class TransportError(LinkError):
    """The bus or port itself failed (driver error, closed port, full queue)."""


class Transport(Protocol[FrameT]):
    """Moves whole frames. ``receive`` returns ``None`` after ``timeout`` seconds of silence."""

    def send(self, frame: FrameT) -> None: ...

    def receive(self, timeout: float) -> FrameT | None: ...

    def flush(self) -> None:
        """Discard everything received so far."""
        ...

    def close(self) -> None: ...


class CanTransport:
    """Classic CAN frames on a python-can bus (any interface: virtual, socketcan, pcan...)."""

    def __init__(self, bus: can.BusABC, *, send_timeout: float = 0.01) -> None:
        self.bus = bus
        self.send_timeout = send_timeout

    def send(self, frame: CanFrame) -> None:
        message = can.Message(
            arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False
        )
        try:
            self.bus.send(message, timeout=self.send_timeout)
        except can.CanError as error:
            raise TransportError(f"CAN send failed: {error}") from error

    def receive(self, timeout: float) -> CanFrame | None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                message = self.bus.recv(max(0.0, deadline - time.monotonic()))
            except can.CanError as error:
                raise TransportError(f"CAN receive failed: {error}") from error
            if message is None:
                return None
            if message.is_error_frame or message.is_remote_frame or message.is_extended_id:
                continue  # not a motor data frame; keep waiting until the deadline
            return CanFrame(message.arbitration_id, bytes(message.data))

    def flush(self) -> None:
        try:
            while self.bus.recv(0.0) is not None:
                pass
        except can.CanError as error:
            raise TransportError(f"CAN receive failed: {error}") from error

    def close(self) -> None:
        self.bus.shutdown()


class ByteStream(Protocol):
    """The part of ``serial.Serial`` the serial transport uses (reads time out)."""

    timeout: float | None

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


class SerialTransport:
    """Frames of a :class:`SerialCodec` on a byte stream (a pyserial port, a pty, ``loop://``).

    The stream's own timeout is set once to ``poll`` seconds; reads loop until the frame is
    complete or the caller's deadline passes. Garbage where a frame should start raises
    :class:`~eyerl.hardware.codec.HeaderError` (after discarding pending input, so the next
    frame starts clean); a frame cut short by the deadline raises ``LengthError``.
    """

    def __init__(self, stream: ByteStream, codec: SerialCodec, *, poll: float = 0.002) -> None:
        self.stream = stream
        self.codec = codec
        self.stream.timeout = poll

    def send(self, frame: bytes) -> None:
        try:
            self.stream.write(frame)
        except _PORT_ERRORS as error:
            raise TransportError(f"serial write failed: {error}") from error

    def receive(self, timeout: float) -> bytes | None:
        deadline = time.monotonic() + timeout
        first = self._read(1, deadline)
        if not first:
            return None
        header = first + self._read(self.codec.header_size - 1, deadline)
        if len(header) < self.codec.header_size:
            self.flush()
            raise LengthError(f"frame cut short: {len(header)} header bytes before the deadline")
        try:
            size = self.codec.frame_size(header)  # checks the start byte and header checksum
        except FrameError:
            self.flush()
            raise
        frame = header + self._read(size - len(header), deadline)
        if len(frame) < size:
            raise LengthError(f"frame cut short: {len(frame)} of {size} bytes before the deadline")
        return frame

    def flush(self) -> None:
        try:
            self.stream.reset_input_buffer()
        except _PORT_ERRORS as error:
            raise TransportError(f"serial flush failed: {error}") from error

    def close(self) -> None:
        self.stream.close()

    def _read(self, size: int, deadline: float) -> bytes:
        data = b""
        while len(data) < size:
            try:
                data += self.stream.read(size - len(data))
            except _PORT_ERRORS as error:
                raise TransportError(f"serial read failed: {error}") from error
            if len(data) < size and time.monotonic() >= deadline:
                break
        return data


class MotorLink(Generic[FrameT]):
    """One codec on one transport: typed commands out, typed replies back.

    Thread safety is the caller's job (the gimbal holds a lock around each exchange).
    ``stale_replies`` counts valid replies that answered an earlier request (a late reply);
    they are skipped, not returned.
    """

    def __init__(self, codec: MotorCodec[FrameT], transport: Transport[FrameT]) -> None:
        self.codec = codec
        self.transport = transport
        self.stale_replies = 0

    def send(self, motor_id: int, command: Command) -> None:
        self.transport.send(self.codec.encode_command(motor_id, command))

    def request(self, motor_id: int, command: Command, timeout: float) -> Reply:
        """Send ``command`` and return the reply to it.

        Raises ``ReplyTimeout`` when none arrives within ``timeout`` seconds, a ``FrameError``
        when a garbled frame arrives, ``TransportError`` when the bus fails.
        """
        deadline = time.monotonic() + timeout
        self.send(motor_id, command)
        overdue = 0
        while True:
            remaining = deadline - time.monotonic()
            # Past the deadline, still look at what is already waiting: if this process was
            # paused (GC, scheduler), a reply that arrived in time must not count as lost.
            frame = self.transport.receive(max(0.0, remaining))
            if remaining <= 0:
                overdue += 1
            if frame is None or overdue > _MAX_OVERDUE_FRAMES:
                raise ReplyTimeout(
                    f"motor {motor_id} sent no reply to {command.kind.value} "
                    f"within {timeout * 1e3:.0f} ms"
                )
            reply = self.codec.decode_reply(frame)
            if reply.motor_id == motor_id and reply.request is command.kind:
                return reply
            self.stale_replies += 1

    def await_replies(
        self, requests: Mapping[int, Command], deadline: float
    ) -> tuple[set[int], list[Exception]]:
        """Collect the replies to commands already sent to several motors (``{motor_id:
        command}``) until all have answered or ``deadline`` (monotonic s) has passed.

        Returns the motor ids that answered and the errors met (garbled frames, a failing
        bus); nothing is raised, so one bad frame cannot hide the other motors' replies.
        """
        answered: set[int] = set()
        errors: list[Exception] = []
        overdue = 0
        while len(answered) < len(requests) and overdue <= _MAX_OVERDUE_FRAMES:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                overdue += 1
            try:
                frame = self.transport.receive(max(0.0, remaining))
                if frame is None:
                    break
                reply = self.codec.decode_reply(frame)
            except LinkError as error:
                errors.append(error)
                break
            except FrameError as error:
                errors.append(error)
                continue
            command = requests.get(reply.motor_id)
            if command is not None and reply.request is command.kind:
                answered.add(reply.motor_id)
            else:
                self.stale_replies += 1
        return answered, errors

    def flush(self) -> None:
        self.transport.flush()

    def close(self) -> None:
        self.transport.close()

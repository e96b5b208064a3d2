"""Simulated motors that answer the real protocol, with fault injection.

:class:`SimulatedMotors` runs in a background thread on the *other end* of a transport: on
python-can's ``virtual`` bus (:meth:`SimulatedMotors.on_can`) or on a pseudo-terminal whose
slave side is a real serial device path (:meth:`SimulatedMotors.on_pty`, POSIX only). The host
driver talks to it exactly as to real motors. Every command received is logged with its
arrival time; replies can be dropped, delayed or garbled on demand, and a motor id absent from
``motors`` never answers at all.

    with SimulatedMotors.on_can("test-bus", {1: SimMotorConfig(), 2: SimMotorConfig()}) as sim:
        gimbal = Gimbal.from_can("test-bus")
        ...
        sim.set_fault(Fault.DROP, motor_id=2, count=1)
"""

from __future__ import annotations

import enum
import heapq
import os
import select
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import can

from .codec import (
    CanFrame,
    Command,
    CommandKind,
    FrameError,
    MotorCodec,
    ReadStatus,
    Reply,
)
from .lk_tech import LKCanCodec, LKSerialCodec
from .motor_model import MotorModel, SimMotorConfig
from .transports import CanTransport, LinkError, SerialTransport, Transport

__all__ = ["Fault", "PtyStream", "ReceivedCommand", "SimulatedMotors"]

FrameT = TypeVar("FrameT")
_POLL = 0.002  # s; longest the simulator thread waits before checking for stop / due replies


class Fault(enum.Enum):
    """What happens to a reply. Garbling keeps the frame recognisable but invalid."""

    DROP = "drop"  # not sent
    DELAY = "delay"  # sent ``delay`` seconds late
    BAD_CHECKSUM = "bad_checksum"  # RS-485: data (or header) checksum wrong
    BAD_LENGTH = "bad_length"  # one byte short
    BAD_HEADER = "bad_header"  # RS-485: wrong start byte; CAN: unknown command code


@dataclass(frozen=True)
class ReceivedCommand:
    """A command as the simulator decoded it. time: ``time.monotonic()`` at arrival, s."""

    time: float
    motor_id: int
    command: Command


@dataclass
class _FaultRule:
    fault: Fault
    motor_id: int | None
    remaining: int | None
    delay: float


def _garble_can(frame: CanFrame, fault: Fault) -> CanFrame:
    if fault is Fault.BAD_LENGTH:
        return CanFrame(frame.arbitration_id, frame.data[:-1])
    if fault is Fault.BAD_HEADER:
        return CanFrame(frame.arbitration_id, b"\x00" + frame.data[1:])
    raise ValueError(f"{fault} has no CAN equivalent (the controller's CRC drops such frames)")


def _garble_serial(frame: bytes, fault: Fault) -> bytes:
    if fault is Fault.BAD_LENGTH:
        return frame[:-1]
    if fault is Fault.BAD_HEADER:
        return bytes([frame[0] ^ 0x01]) + frame[1:]
    if fault is Fault.BAD_CHECKSUM:
        return frame[:-1] + bytes([frame[-1] ^ 0xFF])
    raise ValueError(f"{fault} is not a garbling fault")


class PtyStream:
    """The master side of a pseudo-terminal as a :class:`~eyerl.hardware.transports.ByteStream`."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.timeout: float | None = _POLL

    def read(self, size: int = 1) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], self.timeout)
        return os.read(self.fd, size) if ready else b""

    def write(self, data: bytes, /) -> int:
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view) :]
        return len(data)

    def reset_input_buffer(self) -> None:
        while select.select([self.fd], [], [], 0)[0]:
            if not os.read(self.fd, 4096):
                break

    def close(self) -> None:
        os.close(self.fd)


class SimulatedMotors(Generic[FrameT]):
    """Motors ``{motor_id: SimMotorConfig}`` answering ``codec`` frames on ``transport``.

    Physics advance in real (monotonic) time. Start with :meth:`start` (the constructors
    below do) and stop with :meth:`close`; the thread polls its stop flag every 2 ms.
    ``error`` holds an exception that killed the thread, if any.
    """

    def __init__(
        self,
        codec: MotorCodec[FrameT],
        transport: Transport[FrameT],
        motors: Mapping[int, SimMotorConfig],
        garble: Callable[[FrameT, Fault], FrameT],
        *,
        on_close: Callable[[], None] | None = None,
    ) -> None:
        self.codec = codec
        self.transport = transport
        self.motors = {motor_id: MotorModel(config) for motor_id, config in motors.items()}
        self.garbled_commands = 0
        self.error: BaseException | None = None
        self.port = ""  # serial device path for on_pty; empty otherwise
        self._garble = garble
        self._on_close = on_close
        self._log: list[ReceivedCommand] = []
        self._fault: _FaultRule | None = None
        self._outbox: list[tuple[float, int, FrameT]] = []
        self._sequence = 0
        self._lock = threading.Lock()
        self._last_update = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="simulated-motors", daemon=True)

    @classmethod
    def on_can(
        cls, channel: str, motors: Mapping[int, SimMotorConfig], *, interface: str = "virtual"
    ) -> SimulatedMotors[CanFrame]:
        """LK-TECH motors on a python-can bus (the virtual bus by default), started."""
        bus = can.Bus(interface=interface, channel=channel)
        sim = SimulatedMotors(LKCanCodec(), CanTransport(bus), motors, _garble_can)
        return sim.start()

    @classmethod
    def on_pty(cls, motors: Mapping[int, SimMotorConfig]) -> SimulatedMotors[bytes]:
        """LK-TECH RS-485 motors behind a pty, started; open ``sim.port`` with pyserial."""
        import tty  # POSIX only; imported here so the module loads everywhere

        master, slave = os.openpty()
        tty.setraw(slave)  # binary-safe before the host opens it (pyserial sets raw again)
        codec = LKSerialCodec()
        transport = SerialTransport(PtyStream(master), codec, poll=_POLL)
        sim = SimulatedMotors(
            codec, transport, motors, _garble_serial, on_close=lambda: os.close(slave)
        )
        sim.port = os.ttyname(slave)  # the slave stays open here so the master never sees EIO
        return sim.start()

    # --- control from the test --------------------------------------------------------------

    def start(self) -> SimulatedMotors[FrameT]:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.transport.close()
        if self._on_close is not None:
            self._on_close()
            self._on_close = None

    def __enter__(self) -> SimulatedMotors[FrameT]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_fault(
        self,
        fault: Fault | None,
        *,
        motor_id: int | None = None,
        count: int | None = None,
        delay: float = 0.1,
    ) -> None:
        """Apply ``fault`` to the next ``count`` replies (all, if None) of ``motor_id`` (any,
        if None); ``delay`` in seconds for :attr:`Fault.DELAY`. ``None`` clears the fault."""
        if fault is not None and fault not in (Fault.DROP, Fault.DELAY):
            self._garble(self.codec.encode_reply(self._probe_reply()), fault)  # validate early
        with self._lock:
            self._fault = None if fault is None else _FaultRule(fault, motor_id, count, delay)

    def received(
        self, motor_id: int | None = None, kind: CommandKind | None = None, *, since: float = 0.0
    ) -> list[ReceivedCommand]:
        """Commands received so far (at or after ``since``), oldest first."""
        with self._lock:
            return [
                entry
                for entry in self._log
                if (motor_id is None or entry.motor_id == motor_id)
                and (kind is None or entry.command.kind is kind)
                and entry.time >= since
            ]

    def wait_for(
        self, motor_id: int, kind: CommandKind, *, since: float = 0.0, timeout: float = 1.0
    ) -> ReceivedCommand | None:
        """Poll (with a deadline) for the first matching command received at/after ``since``."""
        deadline = time.monotonic() + timeout
        while True:
            found = self.received(motor_id, kind, since=since)
            if found or time.monotonic() >= deadline:
                return found[0] if found else None
            time.sleep(_POLL)

    def state(self, motor_id: int) -> tuple[float, float]:
        """(angle rad, speed rad/s) of a motor, brought up to the present."""
        with self._lock:
            self._advance(time.monotonic())
            model = self.motors[motor_id]
            return model.angle, model.speed

    # --- the thread -------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._send_due()
                try:
                    frame = self.transport.receive(self._wait_time())
                except FrameError:
                    self.garbled_commands += 1
                    continue
                except LinkError:
                    self._stop.wait(_POLL)
                    continue
                if frame is not None:
                    self._handle(frame)
        except BaseException as error:  # keep it for the test to see; never hide it
            self.error = error
            raise

    def _handle(self, frame: FrameT) -> None:
        now = time.monotonic()
        try:
            motor_id, command = self.codec.decode_command(frame)
        except FrameError:
            self.garbled_commands += 1
            return
        with self._lock:
            self._log.append(ReceivedCommand(now, motor_id, command))
            model = self.motors.get(motor_id)
            if model is None:
                return  # nobody with that id on the bus: silence
            self._advance(now)
            model.apply(command)
            reply = self.codec.encode_reply(model.reply_to(motor_id, command))
            fault = self._take_fault(motor_id)
            if fault is None:
                due = now
            elif fault.fault is Fault.DROP:
                return
            elif fault.fault is Fault.DELAY:
                due = now + fault.delay
            else:
                reply = self._garble(reply, fault.fault)
                due = now
            self._sequence += 1
            heapq.heappush(self._outbox, (due, self._sequence, reply))
        self._send_due()

    def _take_fault(self, motor_id: int) -> _FaultRule | None:
        rule = self._fault
        if rule is None or rule.motor_id not in (None, motor_id):
            return None
        if rule.remaining is not None:
            rule.remaining -= 1
            if rule.remaining <= 0:
                self._fault = None
        return rule

    def _send_due(self) -> None:
        now = time.monotonic()
        while True:
            with self._lock:
                if not self._outbox or self._outbox[0][0] > now:
                    return
                _, _, frame = heapq.heappop(self._outbox)
            try:
                self.transport.send(frame)
            except LinkError:
                pass  # the host went away; a real motor would not notice either

    def _wait_time(self) -> float:
        with self._lock:
            if not self._outbox:
                return _POLL
            return max(0.0, min(_POLL, self._outbox[0][0] - time.monotonic()))

    def _advance(self, now: float) -> None:
        dt, self._last_update = now - self._last_update, now
        for model in self.motors.values():
            model.advance(dt)

    def _probe_reply(self) -> Reply:
        return MotorModel().reply_to(1, ReadStatus())

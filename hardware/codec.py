"""Motor commands, replies and the codec interface every motor family implements.

Commands and replies carry SI units (radians, rad/s, degrees Celsius). A codec turns them into
the bytes of one wire frame and back; wire units (LK-TECH's 0.01 deg, ODrive's turns) never
leave the codec. A motor family is one codec class per transport it speaks:

* CAN codecs produce and parse :class:`CanFrame` objects (11-bit id + up to 8 data bytes).
* Serial codecs produce and parse ``bytes`` holding exactly one frame, and tell the serial
  transport how long a frame is from its header (:class:`SerialCodec`).

Both directions are implemented (``encode_command`` / ``decode_command`` for the simulated
motor, ``encode_reply`` / ``decode_reply`` for the host), so every codec round-trips and the
simulators speak exactly the protocol the drivers do.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar, Protocol, TypeVar, runtime_checkable

from can.typechecking import CanFilter

__all__ = [
    "Ack",
    "AngleReading",
    "CanCodec",
    "CanFrame",
    "ChecksumError",
    "Command",
    "CommandKind",
    "FrameError",
    "HeaderError",
    "LengthError",
    "MotorCodec",
    "MotorStatus",
    "Off",
    "ReadAngle",
    "ReadStatus",
    "Reply",
    "Run",
    "SerialCodec",
    "SetPosition",
    "SetVelocity",
    "Stop",
    "UnknownCommandError",
]


# --- garbled input ---------------------------------------------------------------------------


class FrameError(ValueError):
    """A received frame is not a valid frame of the protocol (the base of all decode errors)."""


class HeaderError(FrameError):
    """Wrong header byte, wrong header checksum, or an id outside the protocol's range."""


class LengthError(FrameError):
    """The frame, or its data for the given command, has the wrong number of bytes."""


class ChecksumError(FrameError):
    """The data checksum does not match the data."""


class UnknownCommandError(FrameError):
    """The command code is not one this codec knows."""


# --- commands (host -> motor) ----------------------------------------------------------------


class CommandKind(enum.Enum):
    """What a command asks for; replies name the kind of request they answer."""

    RUN = "run"
    OFF = "off"
    STOP = "stop"
    VELOCITY = "velocity"
    POSITION = "position"
    READ_ANGLE = "read_angle"
    READ_STATUS = "read_status"


@dataclass(frozen=True)
class Run:
    """Enable the motor again after :class:`Off` or :class:`Stop`."""

    kind: ClassVar[CommandKind] = CommandKind.RUN


@dataclass(frozen=True)
class Off:
    """Disable the motor (no torque) and forget the last control command."""

    kind: ClassVar[CommandKind] = CommandKind.OFF


@dataclass(frozen=True)
class Stop:
    """Stop the motor; a later control command moves it again."""

    kind: ClassVar[CommandKind] = CommandKind.STOP


@dataclass(frozen=True)
class SetVelocity:
    """Speed loop. ``rate``: rad/s about the motor's own positive direction."""

    rate: float
    kind: ClassVar[CommandKind] = CommandKind.VELOCITY


@dataclass(frozen=True)
class SetPosition:
    """Multi-turn position loop. ``angle``: rad (motor frame); ``max_rate``: rad/s, >= 0."""

    angle: float
    max_rate: float
    kind: ClassVar[CommandKind] = CommandKind.POSITION


@dataclass(frozen=True)
class ReadAngle:
    """Ask for the multi-turn angle (answered by :class:`AngleReading`)."""

    kind: ClassVar[CommandKind] = CommandKind.READ_ANGLE


@dataclass(frozen=True)
class ReadStatus:
    """Ask for temperature, current, speed and encoder (answered by :class:`MotorStatus`)."""

    kind: ClassVar[CommandKind] = CommandKind.READ_STATUS


Command = Run | Off | Stop | SetVelocity | SetPosition | ReadAngle | ReadStatus


# --- replies (motor -> host) -----------------------------------------------------------------


@dataclass(frozen=True)
class Ack:
    """A bare acknowledgement of ``request`` (run, off, stop)."""

    motor_id: int
    request: CommandKind


@dataclass(frozen=True)
class MotorStatus:
    """Motor state, sent in answer to control commands and status reads.

    temperature: degrees Celsius. torque_current: the driver's raw current units (LK-TECH
    MF/MG: -2048..2048 for -33..33 A). speed: rad/s. encoder: raw single-turn encoder counts.
    """

    motor_id: int
    request: CommandKind
    temperature: float
    torque_current: int
    speed: float
    encoder: int


@dataclass(frozen=True)
class AngleReading:
    """The multi-turn shaft angle in radians (motor frame, no wrapping)."""

    motor_id: int
    angle: float

    @property
    def request(self) -> CommandKind:
        return CommandKind.READ_ANGLE


Reply = Ack | MotorStatus | AngleReading


# --- codec interfaces ------------------------------------------------------------------------


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN data frame: 11-bit ``arbitration_id`` and 0..8 ``data`` bytes."""

    arbitration_id: int
    data: bytes


FrameT = TypeVar("FrameT")


@runtime_checkable
class MotorCodec(Protocol[FrameT]):
    """Encodes and decodes one motor family's frames on one transport.

    ``decode_*`` raise a :class:`FrameError` subclass for anything that is not a valid frame;
    ``encode_*`` raise ``ValueError`` for a value the wire format cannot carry.
    """

    def encode_command(self, motor_id: int, command: Command) -> FrameT: ...

    def decode_command(self, frame: FrameT) -> tuple[int, Command]: ...

    def encode_reply(self, reply: Reply) -> FrameT: ...

    def decode_reply(self, frame: FrameT) -> Reply: ...


@runtime_checkable
class CanCodec(MotorCodec[CanFrame], Protocol):
    """A codec for CAN; it also names the frames a host should listen to."""

    def reply_filters(self, motor_ids: tuple[int, ...]) -> list[CanFilter]:
        """python-can acceptance filters that pass the replies of ``motor_ids`` only."""
        ...


@runtime_checkable
class SerialCodec(MotorCodec[bytes], Protocol):
    """A codec for a byte stream; it tells the transport where frames end.

    ``header_size`` bytes starting with ``start_byte`` begin every frame; ``frame_size`` reads
    such a header and returns the length of the whole frame (raising :class:`HeaderError` if
    the header is invalid), so the transport can read exactly one frame.
    """

    @property
    def start_byte(self) -> int: ...

    @property
    def header_size(self) -> int: ...

    def frame_size(self, header: bytes) -> int: ...

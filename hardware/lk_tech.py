"""LK-TECH (MF/MG/MS series) motor protocol, on CAN and on RS-485.

The command subset the eye gimbal uses:

====== ======================= ====================================================
code   command                 data (little-endian)
====== ======================= ====================================================
0x88   run                     none; the reply echoes the command
0x80   off                     none; the reply echoes the command
0x81   stop                    none; the reply echoes the command
0xA2   speed loop              int32 speed, 0.01 deg/s
0xA4   multi-turn position     CAN: uint16 max speed (1 deg/s) + int32 angle (0.01 deg);
                               RS-485: int64 angle (0.01 deg) + uint32 max speed (0.01 deg/s)
0x92   read multi-turn angle   reply: int64 angle, 0.01 deg (CAN: the low 7 bytes, in
                               payload bytes 1..7, sign-extended)
0x9C   read status             reply: int8 temperature (deg C), int16 torque current,
                               int16 speed (deg/s), uint16 encoder
====== ======================= ====================================================

0xA2 and 0xA4 are answered with the 0x9C status layout (under their own code).

CAN: arbitration id 0x140 + motor id (1..32), always 8 data bytes, byte 0 the command code;
replies use the same id. RS-485: ``3E cmd id len hsum data... dsum`` where ``hsum`` is the
sum of the first four bytes and ``dsum`` the sum of the data, both & 0xFF; a frame with
``len = 0`` has no data checksum.
"""

from __future__ import annotations

import math
import struct

from can.typechecking import CanFilter

from .codec import (
    Ack,
    AngleReading,
    CanFrame,
    ChecksumError,
    Command,
    CommandKind,
    HeaderError,
    LengthError,
    MotorStatus,
    Off,
    ReadAngle,
    ReadStatus,
    Reply,
    Run,
    SetPosition,
    SetVelocity,
    Stop,
    UnknownCommandError,
)

__all__ = ["LK_CAN_BASE_ID", "LK_START_BYTE", "LKCanCodec", "LKSerialCodec"]

LK_CAN_BASE_ID = 0x140
LK_START_BYTE = 0x3E
MOTOR_IDS = range(1, 33)

_CODES: dict[CommandKind, int] = {
    CommandKind.RUN: 0x88,
    CommandKind.OFF: 0x80,
    CommandKind.STOP: 0x81,
    CommandKind.VELOCITY: 0xA2,
    CommandKind.POSITION: 0xA4,
    CommandKind.READ_ANGLE: 0x92,
    CommandKind.READ_STATUS: 0x9C,
}
_KINDS = {code: kind for kind, code in _CODES.items()}
_BARE: dict[CommandKind, Command] = {
    CommandKind.RUN: Run(),
    CommandKind.OFF: Off(),
    CommandKind.STOP: Stop(),
}
_STATUS_KINDS = (CommandKind.VELOCITY, CommandKind.POSITION, CommandKind.READ_STATUS)

# Struct layouts after the code byte (CAN) or of the data field (RS-485).
_CAN_VELOCITY = struct.Struct("<3xi")
_CAN_POSITION = struct.Struct("<xHi")
_CAN_STATUS = struct.Struct("<bhhH")
_SERIAL_VELOCITY = struct.Struct("<i")
_SERIAL_POSITION = struct.Struct("<qI")
_SERIAL_STATUS = struct.Struct("<bhhH")
_SERIAL_ANGLE = struct.Struct("<q")


# --- unit conversion (the only place 0.01 deg exists) ------------------------------------------


def _centideg(radians: float) -> int:
    return round(math.degrees(radians) * 100.0)


def _from_centideg(value: int) -> float:
    return math.radians(value / 100.0)


def _deg(radians: float) -> int:
    return round(math.degrees(radians))


def _fits(value: int, bits: int, signed: bool, what: str) -> int:
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if not low <= value <= high:
        raise ValueError(f"{what} = {value} does not fit the protocol's {bits}-bit field")
    return value


def _check_motor_id(motor_id: int) -> int:
    if motor_id not in MOTOR_IDS:
        raise ValueError(f"LK-TECH motor id must be 1..32, got {motor_id}")
    return motor_id


def _kind_of(code: int) -> CommandKind:
    try:
        return _KINDS[code]
    except KeyError:
        raise UnknownCommandError(f"unknown LK-TECH command code 0x{code:02X}") from None


def _check_length(data: bytes, expected: int, kind: CommandKind) -> None:
    if len(data) != expected:
        raise LengthError(f"{kind.value}: expected {expected} data bytes, got {len(data)}")


def _status_fields(reply: MotorStatus) -> tuple[int, int, int, int]:
    return (
        _fits(round(reply.temperature), 8, True, "temperature"),
        _fits(reply.torque_current, 16, True, "torque_current"),
        _fits(_deg(reply.speed), 16, True, "speed (deg/s)"),
        _fits(reply.encoder, 16, False, "encoder"),
    )


def _status_reply(motor_id: int, kind: CommandKind, fields: tuple[int, ...]) -> MotorStatus:
    temperature, current, speed, encoder = fields
    return MotorStatus(motor_id, kind, float(temperature), current, math.radians(speed), encoder)


class LKCanCodec:
    """LK-TECH over CAN: 8-byte payloads on id 0x140 + motor id."""

    def reply_filters(self, motor_ids: tuple[int, ...]) -> list[CanFilter]:
        return [
            {"can_id": LK_CAN_BASE_ID + _check_motor_id(i), "can_mask": 0x7FF} for i in motor_ids
        ]

    def encode_command(self, motor_id: int, command: Command) -> CanFrame:
        code = bytes([_CODES[command.kind]])
        match command:
            case SetVelocity(rate=rate):
                body = _CAN_VELOCITY.pack(_fits(_centideg(rate), 32, True, "speed (0.01 deg/s)"))
            case SetPosition(angle=angle, max_rate=max_rate):
                body = _CAN_POSITION.pack(
                    _fits(_deg(max_rate), 16, False, "max speed (deg/s)"),
                    _fits(_centideg(angle), 32, True, "angle (0.01 deg)"),
                )
            case _:
                body = bytes(7)
        return CanFrame(self._arbitration_id(motor_id), code + body)

    def decode_command(self, frame: CanFrame) -> tuple[int, Command]:
        motor_id, kind, body = self._split(frame)
        if kind is CommandKind.VELOCITY:
            (speed,) = _CAN_VELOCITY.unpack(body)
            return motor_id, SetVelocity(_from_centideg(speed))
        if kind is CommandKind.POSITION:
            max_speed, angle = _CAN_POSITION.unpack(body)
            return motor_id, SetPosition(_from_centideg(angle), math.radians(max_speed))
        if kind is CommandKind.READ_ANGLE:
            return motor_id, ReadAngle()
        if kind is CommandKind.READ_STATUS:
            return motor_id, ReadStatus()
        return motor_id, _BARE[kind]

    def encode_reply(self, reply: Reply) -> CanFrame:
        code = bytes([_CODES[reply.request]])
        if isinstance(reply, MotorStatus):
            body = _CAN_STATUS.pack(*_status_fields(reply))
        elif isinstance(reply, AngleReading):
            angle = _fits(_centideg(reply.angle), 56, True, "angle (0.01 deg)")
            body = angle.to_bytes(7, "little", signed=True)
        else:
            body = bytes(7)
        return CanFrame(self._arbitration_id(reply.motor_id), code + body)

    def decode_reply(self, frame: CanFrame) -> Reply:
        motor_id, kind, body = self._split(frame)
        if kind in _STATUS_KINDS:
            return _status_reply(motor_id, kind, _CAN_STATUS.unpack(body))
        if kind is CommandKind.READ_ANGLE:
            return AngleReading(
                motor_id, _from_centideg(int.from_bytes(body, "little", signed=True))
            )
        return Ack(motor_id, kind)

    @staticmethod
    def _arbitration_id(motor_id: int) -> int:
        return LK_CAN_BASE_ID + _check_motor_id(motor_id)

    @staticmethod
    def _split(frame: CanFrame) -> tuple[int, CommandKind, bytes]:
        motor_id = frame.arbitration_id - LK_CAN_BASE_ID
        if motor_id not in MOTOR_IDS:
            raise HeaderError(f"CAN id 0x{frame.arbitration_id:03X} is not an LK-TECH motor id")
        if len(frame.data) != 8:
            raise LengthError(f"LK-TECH CAN frames carry 8 data bytes, got {len(frame.data)}")
        return motor_id, _kind_of(frame.data[0]), bytes(frame.data[1:])


class LKSerialCodec:
    """LK-TECH over RS-485: ``3E cmd id len hsum [data dsum]`` frames."""

    start_byte = LK_START_BYTE
    header_size = 5

    def frame_size(self, header: bytes) -> int:
        if len(header) != self.header_size:
            raise LengthError(f"an LK-TECH header has 5 bytes, got {len(header)}")
        if header[0] != LK_START_BYTE:
            raise HeaderError(f"frame starts with 0x{header[0]:02X}, expected 0x3E")
        if sum(header[:4]) & 0xFF != header[4]:
            raise HeaderError(
                f"header checksum 0x{header[4]:02X} != 0x{sum(header[:4]) & 0xFF:02X}"
            )
        length = header[3]
        return self.header_size + length + (1 if length else 0)

    def encode_command(self, motor_id: int, command: Command) -> bytes:
        match command:
            case SetVelocity(rate=rate):
                data = _SERIAL_VELOCITY.pack(_fits(_centideg(rate), 32, True, "speed (0.01 deg/s)"))
            case SetPosition(angle=angle, max_rate=max_rate):
                data = _SERIAL_POSITION.pack(
                    _fits(_centideg(angle), 64, True, "angle (0.01 deg)"),
                    _fits(_centideg(max_rate), 32, False, "max speed (0.01 deg/s)"),
                )
            case _:
                data = b""
        return self._pack(_CODES[command.kind], motor_id, data)

    def decode_command(self, frame: bytes) -> tuple[int, Command]:
        motor_id, kind, data = self._unpack(frame)
        if kind is CommandKind.VELOCITY:
            _check_length(data, _SERIAL_VELOCITY.size, kind)
            (speed,) = _SERIAL_VELOCITY.unpack(data)
            return motor_id, SetVelocity(_from_centideg(speed))
        if kind is CommandKind.POSITION:
            _check_length(data, _SERIAL_POSITION.size, kind)
            angle, max_speed = _SERIAL_POSITION.unpack(data)
            return motor_id, SetPosition(_from_centideg(angle), _from_centideg(max_speed))
        _check_length(data, 0, kind)
        if kind is CommandKind.READ_ANGLE:
            return motor_id, ReadAngle()
        if kind is CommandKind.READ_STATUS:
            return motor_id, ReadStatus()
        return motor_id, _BARE[kind]

    def encode_reply(self, reply: Reply) -> bytes:
        if isinstance(reply, MotorStatus):
            data = _SERIAL_STATUS.pack(*_status_fields(reply))
        elif isinstance(reply, AngleReading):
            data = _SERIAL_ANGLE.pack(_fits(_centideg(reply.angle), 64, True, "angle (0.01 deg)"))
        else:
            data = b""
        return self._pack(_CODES[reply.request], reply.motor_id, data)

    def decode_reply(self, frame: bytes) -> Reply:
        motor_id, kind, data = self._unpack(frame)
        if kind in _STATUS_KINDS:
            _check_length(data, _SERIAL_STATUS.size, kind)
            return _status_reply(motor_id, kind, _SERIAL_STATUS.unpack(data))
        if kind is CommandKind.READ_ANGLE:
            _check_length(data, _SERIAL_ANGLE.size, kind)
            return AngleReading(motor_id, _from_centideg(_SERIAL_ANGLE.unpack(data)[0]))
        _check_length(data, 0, kind)
        return Ack(motor_id, kind)

    @staticmethod
    def _pack(code: int, motor_id: int, data: bytes) -> bytes:
        header = bytes([LK_START_BYTE, code, _check_motor_id(motor_id), len(data)])
        frame = header + bytes([sum(header) & 0xFF]) + data
        return frame + bytes([sum(data) & 0xFF]) if data else frame

    def _unpack(self, frame: bytes) -> tuple[int, CommandKind, bytes]:
        if len(frame) < self.header_size:
            raise LengthError(f"an LK-TECH frame has at least 5 bytes, got {len(frame)}")
        size = self.frame_size(frame[: self.header_size])
        if len(frame) != size:
            raise LengthError(f"header announces a {size}-byte frame, got {len(frame)} bytes")
        data = frame[self.header_size : -1] if size > self.header_size else b""
        if data and sum(data) & 0xFF != frame[-1]:
            raise ChecksumError(f"data checksum 0x{frame[-1]:02X} != 0x{sum(data) & 0xFF:02X}")
        motor_id = frame[2]
        if motor_id not in MOTOR_IDS:
            raise HeaderError(f"motor id {motor_id} is outside 1..32")
        return motor_id, _kind_of(frame[1]), data

"""LK-TECH codec: exact wire vectors, round trips, garbled input, framing on real transports."""

from __future__ import annotations

import math
import uuid
from typing import Any

import can
import pytest
import serial

from eyerl.hardware.codec import (
    Ack,
    AngleReading,
    CanCodec,
    CanFrame,
    ChecksumError,
    Command,
    CommandKind,
    FrameError,
    HeaderError,
    LengthError,
    MotorCodec,
    MotorStatus,
    Off,
    ReadAngle,
    ReadStatus,
    Reply,
    Run,
    SerialCodec,
    SetPosition,
    SetVelocity,
    Stop,
    UnknownCommandError,
)
from eyerl.hardware.lk_tech import LKCanCodec, LKSerialCodec
from eyerl.hardware.transports import CanTransport, SerialTransport

CENTIDEG = math.radians(0.01)
SERIAL = LKSerialCodec()
CAN = LKCanCodec()


def test_codecs_implement_the_interfaces() -> None:
    assert isinstance(CAN, CanCodec)
    assert isinstance(SERIAL, SerialCodec)


def test_speed_100_dps_exact_vectors() -> None:
    command = SetVelocity(math.radians(100.0))
    assert SERIAL.encode_command(1, command) == bytes.fromhex("3E A2 01 04 E5 10 27 00 00 37")
    frame = CAN.encode_command(1, command)
    assert frame.arbitration_id == 0x141
    assert frame.data == bytes.fromhex("A2 00 00 00 10 27 00 00")


def test_more_exact_vectors() -> None:
    assert SERIAL.encode_command(1, Run()) == bytes.fromhex("3E 88 01 00 C7")
    assert SERIAL.encode_command(2, Off()) == bytes.fromhex("3E 80 02 00 C0")
    assert SERIAL.encode_command(1, Stop()) == bytes.fromhex("3E 81 01 00 C0")
    assert SERIAL.encode_command(1, ReadAngle()) == bytes.fromhex("3E 92 01 00 D1")
    assert CAN.encode_command(2, ReadStatus()) == CanFrame(0x142, bytes.fromhex("9C" + "00" * 7))
    # 0xA4: 90 deg at up to 360 deg/s.
    position = SetPosition(math.radians(90.0), math.radians(360.0))
    assert CAN.encode_command(1, position).data == bytes.fromhex("A4 00 68 01 28 23 00 00")
    assert SERIAL.encode_command(1, position) == bytes.fromhex(
        "3E A4 01 0C EF 28 23 00 00 00 00 00 00 A0 8C 00 00 77"
    )
    # Negative speed: -100 deg/s is -10000 = 0xFFFFD8F0 in two's complement.
    assert CAN.encode_command(1, SetVelocity(math.radians(-100.0))).data == bytes.fromhex(
        "A2 00 00 00 F0 D8 FF FF"
    )


def test_decode_known_replies() -> None:
    status = CAN.decode_reply(CanFrame(0x141, bytes.fromhex("9C 32 64 00 F4 01 00 20")))
    assert status == MotorStatus(1, CommandKind.READ_STATUS, 50.0, 100, math.radians(500), 0x2000)
    # 0x92 on CAN: the angle's low 7 bytes, sign-extended: -1 deg = -100.
    angle = CAN.decode_reply(CanFrame(0x142, bytes.fromhex("92 9C FF FF FF FF FF FF")))
    assert isinstance(angle, AngleReading)
    assert angle.motor_id == 2
    assert angle.angle == pytest.approx(math.radians(-1.0))
    # 0x92 on RS-485: a full int64 in 8 data bytes. 720 deg = 72000 = 0x011940.
    frame = bytes.fromhex("3E 92 01 08 D9 40 19 01 00 00 00 00 00 5A")
    assert SERIAL.decode_reply(frame) == AngleReading(1, math.radians(720.0))
    speed_reply = SERIAL.decode_reply(bytes.fromhex("3E A2 01 07 E8 1E 00 00 64 00 00 00 82"))
    assert isinstance(speed_reply, MotorStatus)
    assert speed_reply.request is CommandKind.VELOCITY
    assert speed_reply.temperature == 30.0
    assert speed_reply.speed == pytest.approx(math.radians(100))


COMMANDS = [
    Run(),
    Off(),
    Stop(),
    SetVelocity(2.5),
    SetVelocity(-0.123),
    SetPosition(-7.5, 3.0),
    SetPosition(40.0, 0.5),
    ReadAngle(),
    ReadStatus(),
]
REPLIES = [
    Ack(3, CommandKind.RUN),
    Ack(3, CommandKind.OFF),
    Ack(3, CommandKind.STOP),
    MotorStatus(3, CommandKind.VELOCITY, -5.0, -2000, math.radians(-250), 65535),
    MotorStatus(3, CommandKind.POSITION, 80.0, 1234, math.radians(12), 0),
    MotorStatus(3, CommandKind.READ_STATUS, 25.0, 0, 0.0, 777),
    AngleReading(3, -123.456),
    AngleReading(3, 1e5),  # far beyond int32 centidegrees: needs the 56/64-bit field
]


@pytest.mark.parametrize("codec", [CAN, SERIAL], ids=["can", "rs485"])
@pytest.mark.parametrize("command", COMMANDS, ids=repr)
def test_command_round_trip(codec: MotorCodec[Any], command: Command) -> None:
    motor_id, decoded = codec.decode_command(codec.encode_command(7, command))
    assert motor_id == 7
    assert type(decoded) is type(command)
    for name in ("rate", "angle"):
        if hasattr(command, name):
            assert getattr(decoded, name) == pytest.approx(getattr(command, name), abs=CENTIDEG)
    if isinstance(command, SetPosition):
        assert isinstance(decoded, SetPosition)
        resolution = math.radians(1.0) if codec is CAN else CENTIDEG  # CAN: 1 deg/s steps
        assert decoded.max_rate == pytest.approx(command.max_rate, abs=resolution)


@pytest.mark.parametrize("codec", [CAN, SERIAL], ids=["can", "rs485"])
@pytest.mark.parametrize("reply", REPLIES, ids=repr)
def test_reply_round_trip(codec: MotorCodec[Any], reply: Reply) -> None:
    decoded = codec.decode_reply(codec.encode_reply(reply))
    assert type(decoded) is type(reply)
    if isinstance(reply, AngleReading):
        assert isinstance(decoded, AngleReading)
        assert decoded.angle == pytest.approx(reply.angle, abs=CENTIDEG)
    elif isinstance(reply, MotorStatus):
        assert isinstance(decoded, MotorStatus)
        assert decoded.speed == pytest.approx(reply.speed, abs=math.radians(0.5))
        assert (decoded.temperature, decoded.torque_current, decoded.encoder) == (
            reply.temperature,
            reply.torque_current,
            reply.encoder,
        )
    else:
        assert decoded == reply


@pytest.mark.parametrize(
    ("frame", "error"),
    [
        (bytes.fromhex("3F A2 01 04 E6 10 27 00 00 37"), HeaderError),  # wrong start byte
        (bytes.fromhex("3E A2 01 04 E4 10 27 00 00 37"), HeaderError),  # header checksum
        (bytes.fromhex("3E A2 01 04 E5 10 27 00 00 38"), ChecksumError),  # data checksum
        (bytes.fromhex("3E A2 01 04 E5 10 27 00 37"), LengthError),  # a byte missing
        (bytes.fromhex("3E A2 01 04 E5 10 27 00 00 37 00"), LengthError),  # a byte extra
        (bytes.fromhex("3E A2 01"), LengthError),  # shorter than a header
        (bytes.fromhex("3E A2 01 03 E4 10 27 00 37"), LengthError),  # valid frame, wrong size
        (bytes.fromhex("3E 55 01 00 94"), UnknownCommandError),
        (bytes.fromhex("3E 88 00 00 C6"), HeaderError),  # motor id 0
    ],
)
def test_garbled_serial_frames_raise(frame: bytes, error: type[FrameError]) -> None:
    with pytest.raises(error):
        SERIAL.decode_command(frame)
    assert issubclass(error, FrameError)


@pytest.mark.parametrize(
    ("frame", "error"),
    [
        (CanFrame(0x141, bytes.fromhex("A2 00 00 00 10 27 00")), LengthError),
        (CanFrame(0x141, b""), LengthError),
        (CanFrame(0x200, bytes.fromhex("A2 00 00 00 10 27 00 00")), HeaderError),
        (CanFrame(0x140, bytes.fromhex("A2 00 00 00 10 27 00 00")), HeaderError),
        (CanFrame(0x141, bytes.fromhex("00 00 00 00 10 27 00 00")), UnknownCommandError),
    ],
)
def test_garbled_can_frames_raise(frame: CanFrame, error: type[FrameError]) -> None:
    with pytest.raises(error):
        CAN.decode_reply(frame)


def test_values_the_wire_cannot_carry_are_refused() -> None:
    with pytest.raises(ValueError, match="motor id"):
        CAN.encode_command(0, Run())
    with pytest.raises(ValueError, match="motor id"):
        SERIAL.encode_command(33, Run())
    with pytest.raises(ValueError, match="32-bit"):
        CAN.encode_command(1, SetVelocity(1e6))
    with pytest.raises(ValueError, match="max speed"):
        CAN.encode_command(1, SetPosition(0.0, -1.0))


def test_serial_transport_frames_on_loopback() -> None:
    port = serial.serial_for_url("loop://", timeout=0.01)
    transport = SerialTransport(port, SERIAL)
    frame = SERIAL.encode_command(1, SetVelocity(1.0))
    transport.send(frame)
    transport.send(SERIAL.encode_command(2, Run()))
    assert transport.receive(0.2) == frame
    assert SERIAL.decode_command(transport.receive(0.2) or b"") == (2, Run())
    assert transport.receive(0.02) is None  # silence: None after the timeout, no hang
    # Junk where a frame should start: a specific error, and the stream is clean afterwards.
    transport.send(b"\x00\x01\x02\x03\x04\x05")
    with pytest.raises(HeaderError):
        transport.receive(0.2)
    transport.send(frame)
    assert transport.receive(0.2) == frame
    # A frame cut short is a length error at the deadline.
    transport.send(frame[:7])
    with pytest.raises(LengthError):
        transport.receive(0.05)
    transport.close()


def test_can_transport_on_virtual_bus() -> None:
    channel = f"codec-{uuid.uuid4().hex}"
    host = CanTransport(can.Bus(interface="virtual", channel=channel))
    other = CanTransport(can.Bus(interface="virtual", channel=channel))
    try:
        frame = CAN.encode_command(1, SetVelocity(math.radians(100.0)))
        host.send(frame)
        assert other.receive(0.5) == frame
        assert other.receive(0.01) is None
    finally:
        host.close()
        other.close()

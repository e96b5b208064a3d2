"""A second motor family is one codec class: the gimbal and the simulator run it unchanged.

The family here is made up, in the style of ODrive CANSimple: arbitration id = node << 5 | cmd,
float32 payloads in turns and turns/s, and (unlike a real ODrive) every command acknowledged.
"""

from __future__ import annotations

import math
import struct
import time
import uuid

import can
import pytest
from can.typechecking import CanFilter

from eyerl.hardware.codec import (
    Ack,
    AngleReading,
    CanCodec,
    CanFrame,
    Command,
    CommandKind,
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
from eyerl.hardware.gimbal import Gimbal, GimbalConfig, GimbalFault
from eyerl.hardware.motor_model import SimMotorConfig
from eyerl.hardware.motor_sim import Fault, SimulatedMotors
from eyerl.hardware.transports import CanTransport

pytestmark = pytest.mark.timeout(60)

TURN = 2 * math.pi
STATE, ESTOP, POSITION, VELOCITY, ENCODER, STATUS = 0x07, 0x02, 0x0C, 0x0D, 0x09, 0x17
CODES = {
    CommandKind.RUN: STATE,
    CommandKind.OFF: STATE,
    CommandKind.STOP: ESTOP,
    CommandKind.POSITION: POSITION,
    CommandKind.VELOCITY: VELOCITY,
    CommandKind.READ_ANGLE: ENCODER,
    CommandKind.READ_STATUS: STATUS,
}
PAIR = struct.Struct("<ff")
CLOSED_LOOP, IDLE = 8, 1


class FloatCanCodec:
    """The made-up family's codec: the whole cost of supporting it."""

    def reply_filters(self, motor_ids: tuple[int, ...]) -> list[CanFilter]:
        return [{"can_id": node << 5, "can_mask": 0x7E0} for node in motor_ids]

    def encode_command(self, motor_id: int, command: Command) -> CanFrame:
        if isinstance(command, (Run, Off)):
            data = struct.pack("<I", CLOSED_LOOP if isinstance(command, Run) else IDLE)
        elif isinstance(command, SetVelocity):
            data = PAIR.pack(command.rate / TURN, 0.0)
        elif isinstance(command, SetPosition):
            data = PAIR.pack(command.angle / TURN, command.max_rate / TURN)
        else:
            data = b""
        return CanFrame(motor_id << 5 | CODES[command.kind], data)

    def decode_command(self, frame: CanFrame) -> tuple[int, Command]:
        node, code, data = frame.arbitration_id >> 5, frame.arbitration_id & 0x1F, frame.data
        if code == STATE:
            (state,) = struct.unpack("<I", data)
            return node, Run() if state == CLOSED_LOOP else Off()
        if code in (VELOCITY, POSITION):
            first, second = PAIR.unpack(data)
            if code == VELOCITY:
                return node, SetVelocity(first * TURN)
            return node, SetPosition(first * TURN, second * TURN)
        bare = {ESTOP: Stop(), ENCODER: ReadAngle(), STATUS: ReadStatus()}
        if code not in bare:
            raise UnknownCommandError(f"command 0x{code:02X}")
        return node, bare[code]

    def encode_reply(self, reply: Reply) -> CanFrame:
        if isinstance(reply, AngleReading):
            data = PAIR.pack(reply.angle / TURN, 0.0)
        elif isinstance(reply, MotorStatus):
            data = PAIR.pack(reply.speed / TURN, reply.temperature)
        else:
            data = struct.pack("<I", CLOSED_LOOP if reply.request is CommandKind.RUN else IDLE)
            data = b"" if reply.request is CommandKind.STOP else data
        return CanFrame(reply.motor_id << 5 | CODES[reply.request], data)

    def decode_reply(self, frame: CanFrame) -> Reply:
        node, code, data = frame.arbitration_id >> 5, frame.arbitration_id & 0x1F, frame.data
        expected = {STATE: 4, ESTOP: 0}.get(code, 8)
        if len(data) != expected:
            raise LengthError(f"command 0x{code:02X} replies carry {expected} bytes")
        if code == ENCODER:
            return AngleReading(node, PAIR.unpack(data)[0] * TURN)
        if code in (VELOCITY, POSITION, STATUS):
            speed, temperature = PAIR.unpack(data)
            kind = {VELOCITY: CommandKind.VELOCITY, POSITION: CommandKind.POSITION}
            request = kind.get(code, CommandKind.READ_STATUS)
            return MotorStatus(node, request, temperature, 0, speed * TURN, 0)
        if code == STATE:
            (state,) = struct.unpack("<I", data)
            return Ack(node, CommandKind.RUN if state == CLOSED_LOOP else CommandKind.OFF)
        if code == ESTOP:
            return Ack(node, CommandKind.STOP)
        raise UnknownCommandError(f"reply 0x{code:02X}")


def _truncate(frame: CanFrame, fault: Fault) -> CanFrame:
    return CanFrame(frame.arbitration_id, frame.data[:-1])


def test_second_family_drives_the_same_gimbal() -> None:
    codec = FloatCanCodec()
    assert isinstance(codec, CanCodec)
    channel = f"family-{uuid.uuid4().hex}"
    motors = {3: SimMotorConfig(), 4: SimMotorConfig()}
    bus = can.Bus(interface="virtual", channel=channel)
    sim = SimulatedMotors(codec, CanTransport(bus), motors, _truncate).start()
    config = GimbalConfig(watchdog_timeout=0.2)
    try:
        gimbal = Gimbal.from_can(channel, codec=codec, azimuth_id=3, elevation_id=4, config=config)
        start = time.monotonic()
        while time.monotonic() - start < 0.2:
            gimbal.command_velocity(1.0, -0.5)
            time.sleep(0.005)
        gimbal.stop()
        deadline = time.monotonic() + 1.0
        while (sim.state(3)[1], sim.state(4)[1]) != (0.0, 0.0) and time.monotonic() < deadline:
            time.sleep(0.005)  # the motors brake at their acceleration limit
        az, el = gimbal.read_angles()
        assert az == pytest.approx(sim.state(3)[0], abs=1e-4)
        assert el == pytest.approx(sim.state(4)[0], abs=1e-4)
        assert az == pytest.approx(0.2, abs=0.05)
        assert el == pytest.approx(-0.1, abs=0.03)
        # Its garbled frames fault the gimbal exactly like LK-TECH's.
        sim.set_fault(Fault.BAD_LENGTH, motor_id=4)
        with pytest.raises(GimbalFault) as raised:
            gimbal.read_angles()
        assert isinstance(raised.value.__cause__, LengthError)
        gimbal.close()
    finally:
        sim.close()
    assert sim.error is None

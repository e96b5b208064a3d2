"""Simulated motors: physics under limits, the protocol on both transports, fault injection."""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest
import serial

from eyerl.hardware.codec import (
    ChecksumError,
    CommandKind,
    HeaderError,
    LengthError,
    Off,
    ReadAngle,
    ReadStatus,
    Run,
    SetPosition,
    SetVelocity,
    Stop,
    UnknownCommandError,
)
from eyerl.hardware.lk_tech import LKCanCodec, LKSerialCodec
from eyerl.hardware.motor_model import MotorModel, SimMotorConfig
from eyerl.hardware.motor_sim import Fault, SimulatedMotors
from eyerl.hardware.transports import CanTransport, MotorLink, ReplyTimeout, SerialTransport

pytestmark = pytest.mark.timeout(60)

REPLY_TIMEOUT = 0.05  # s; for exchanges meant to fail
OK_TIMEOUT = 0.5  # s; for exchanges meant to succeed, generous for a loaded machine


def test_speed_mode_respects_speed_and_acceleration_limits() -> None:
    model = MotorModel(SimMotorConfig(max_speed=2.0, max_accel=10.0))
    model.apply(SetVelocity(5.0))  # above the motor's own limit
    model.advance(0.1)
    assert model.speed == pytest.approx(1.0)  # 10 rad/s^2 for 0.1 s
    assert model.angle == pytest.approx(0.5 * 10.0 * 0.1**2, rel=0.02)
    model.advance(1.0)
    assert model.speed == pytest.approx(2.0)
    model.apply(Stop())
    model.advance(0.1)
    assert model.speed == pytest.approx(1.0)
    model.advance(0.2)
    assert model.speed == pytest.approx(0.0)


def test_position_mode_reaches_target_under_its_speed_limit() -> None:
    model = MotorModel(SimMotorConfig(max_speed=10.0, max_accel=50.0))
    model.apply(SetPosition(1.0, 2.0))
    peak = 0.0
    for _ in range(200):
        model.advance(0.01)
        peak = max(peak, abs(model.speed))
    assert model.angle == pytest.approx(1.0, abs=1e-3)
    assert peak <= 2.0 + 1e-9


def test_off_ignores_motion_until_run() -> None:
    model = MotorModel()
    model.apply(Off())
    model.apply(SetVelocity(1.0))
    model.advance(0.2)
    assert model.angle == 0.0
    model.apply(Run())
    model.apply(SetVelocity(1.0))
    model.advance(0.2)
    assert model.angle > 0.1


def _open(kind: str) -> tuple[SimulatedMotors[Any], MotorLink[Any]]:
    motors = {1: SimMotorConfig(), 2: SimMotorConfig(initial_angle=-0.5)}
    if kind == "can":
        channel = f"sim-{uuid.uuid4().hex}"
        sim: SimulatedMotors[Any] = SimulatedMotors.on_can(channel, motors)
        can_codec = LKCanCodec()
        bus = can.Bus(
            interface="virtual", channel=channel, can_filters=can_codec.reply_filters((1, 2))
        )
        return sim, MotorLink(can_codec, CanTransport(bus))
    sim = SimulatedMotors.on_pty(motors)
    serial_codec = LKSerialCodec()
    stream = serial.serial_for_url(sim.port, baudrate=2_000_000, timeout=0.002)
    return sim, MotorLink(serial_codec, SerialTransport(stream, serial_codec))


@pytest.fixture(params=["can", "rs485"])
def sim_link(
    request: pytest.FixtureRequest,
) -> Iterator[tuple[SimulatedMotors[Any], MotorLink[Any]]]:
    sim, link = _open(request.param)
    yield sim, link
    link.close()
    sim.close()
    assert sim.error is None
    assert not sim._thread.is_alive()


def test_simulator_answers_the_protocol(
    sim_link: tuple[SimulatedMotors[Any], MotorLink[Any]],
) -> None:
    sim, link = sim_link
    reply = link.request(2, ReadAngle(), OK_TIMEOUT)
    assert reply.request is CommandKind.READ_ANGLE
    assert reply.angle == pytest.approx(-0.5, abs=1e-3)
    status = link.request(1, SetVelocity(1.5), OK_TIMEOUT)
    assert status.request is CommandKind.VELOCITY
    logged = sim.wait_for(1, CommandKind.VELOCITY, timeout=1.0)
    assert logged is not None
    assert logged.command.rate == pytest.approx(1.5, abs=1e-3)
    # The angle integrates the speed over time (poll with a deadline).
    angle0, _ = sim.state(1)
    deadline = time.monotonic() + 1.0
    while sim.state(1)[0] - angle0 < 0.05 and time.monotonic() < deadline:
        time.sleep(0.002)
    angle, speed = sim.state(1)
    assert angle - angle0 >= 0.05
    assert speed == pytest.approx(1.5, abs=1e-3)
    reading = link.request(1, ReadAngle(), OK_TIMEOUT)
    assert reading.angle == pytest.approx(sim.state(1)[0], abs=0.01)


def test_unknown_motor_never_answers(sim_link: tuple[SimulatedMotors[Any], MotorLink[Any]]) -> None:
    sim, link = sim_link
    with pytest.raises(ReplyTimeout):
        link.request(5, ReadAngle(), REPLY_TIMEOUT)
    assert sim.received(5)  # it was on the wire; nobody answered


@pytest.mark.parametrize("fault", [Fault.DROP, Fault.DELAY])
def test_lost_and_late_replies_time_out_then_recover(
    sim_link: tuple[SimulatedMotors[Any], MotorLink[Any]], fault: Fault
) -> None:
    sim, link = sim_link
    sim.set_fault(fault, motor_id=1, count=1, delay=2 * REPLY_TIMEOUT)
    with pytest.raises(ReplyTimeout):
        link.request(1, ReadAngle(), REPLY_TIMEOUT)
    # Later exchanges get their own replies; a late reply that turns up meanwhile is skipped.
    deadline = time.monotonic() + 4 * REPLY_TIMEOUT
    while time.monotonic() < deadline:
        reply = link.request(1, ReadStatus(), OK_TIMEOUT)
        assert reply.request is CommandKind.READ_STATUS
    assert link.stale_replies == (1 if fault is Fault.DELAY else 0)


def test_short_delay_is_tolerated(sim_link: tuple[SimulatedMotors[Any], MotorLink[Any]]) -> None:
    sim, link = sim_link
    sim.set_fault(Fault.DELAY, delay=0.1 * OK_TIMEOUT)
    for _ in range(3):
        assert link.request(2, ReadAngle(), OK_TIMEOUT).request is CommandKind.READ_ANGLE


@pytest.mark.parametrize(
    ("kind", "fault", "error"),
    [
        ("rs485", Fault.BAD_CHECKSUM, ChecksumError),
        ("rs485", Fault.BAD_LENGTH, LengthError),
        ("rs485", Fault.BAD_HEADER, HeaderError),
        ("can", Fault.BAD_LENGTH, LengthError),
        ("can", Fault.BAD_HEADER, UnknownCommandError),
    ],
)
def test_garbled_replies_raise_specific_errors(
    kind: str, fault: Fault, error: type[Exception]
) -> None:
    sim, link = _open(kind)
    try:
        sim.set_fault(fault, count=1)
        with pytest.raises(error):
            link.request(1, ReadAngle(), REPLY_TIMEOUT)
        link.flush()
        assert link.request(1, ReadAngle(), OK_TIMEOUT).request is CommandKind.READ_ANGLE
    finally:
        link.close()
        sim.close()


def test_can_refuses_faults_it_cannot_have() -> None:
    sim, link = _open("can")
    try:
        with pytest.raises(ValueError, match="CRC"):
            sim.set_fault(Fault.BAD_CHECKSUM)
    finally:
        link.close()
        sim.close()


def test_fault_count_and_motor_selection(
    sim_link: tuple[SimulatedMotors[Any], MotorLink[Any]],
) -> None:
    sim, link = sim_link
    sim.set_fault(Fault.DROP, motor_id=2, count=2)
    assert link.request(1, ReadAngle(), OK_TIMEOUT).motor_id == 1  # other motor unaffected
    for _ in range(2):
        with pytest.raises(ReplyTimeout):
            link.request(2, ReadAngle(), REPLY_TIMEOUT)
    assert link.request(2, ReadAngle(), OK_TIMEOUT).motor_id == 2
    assert math.isfinite(sim.state(2)[0])

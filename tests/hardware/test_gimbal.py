"""The gimbal against simulated LK-TECH motors on the virtual CAN bus and on an RS-485 pty."""

from __future__ import annotations

import math
import time

import pytest

from eyerl.hardware.codec import (
    ChecksumError,
    CommandKind,
    HeaderError,
    LengthError,
    UnknownCommandError,
)
from eyerl.hardware.gimbal import AxisConfig, GimbalFault, clamp_rate
from eyerl.hardware.motor_sim import Fault
from eyerl.hardware.transports import ReplyTimeout

from .sim_gimbal import CONFIG, TRANSPORTS, WATCHDOG, Factory, world

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_drives_to_commanded_angles_and_reads_them_back(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind)
    assert gimbal.read_angles() == pytest.approx((0.0, 0.0), abs=1e-3)
    target = (0.4, -0.25)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        angles = gimbal.read_angles()
        errors = [goal - angle for goal, angle in zip(target, angles, strict=True)]
        if max(abs(e) for e in errors) < 2e-3:
            break
        gimbal.command_velocity(8.0 * errors[0], 8.0 * errors[1])
        time.sleep(0.002)
    gimbal.stop()
    assert gimbal.read_angles() == pytest.approx(target, abs=5e-3)
    assert world(CONFIG, sim) == pytest.approx(target, abs=5e-3)
    # Azimuth has sign -1: turning left (positive world rate) is a negative motor rate.
    first = sim.received(1, CommandKind.VELOCITY)[1].command  # [0]: the zero of the safe start
    assert first.rate < 0
    assert sim.received(2, CommandKind.VELOCITY)[1].command.rate < 0
    assert gimbal.fault is None


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_rates_are_clamped_to_the_velocity_limits(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind)
    opened = time.monotonic()
    assert gimbal.command_velocity(100.0, -100.0) == (3.0, -2.0)
    assert gimbal.command_velocity(-1e9, 1e9) == (-3.0, 2.0)
    sent = sim.received(kind=CommandKind.VELOCITY, since=opened)
    rates = [(c.motor_id, c.command.rate) for c in sent]
    assert rates[0] == (1, pytest.approx(-3.0, abs=1e-3))  # sign -1 on azimuth
    assert rates[1] == (2, pytest.approx(-2.0, abs=1e-3))
    assert rates[2] == (1, pytest.approx(3.0, abs=1e-3))
    assert rates[3] == (2, pytest.approx(2.0, abs=1e-3))


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_soft_limits_clamp_what_the_motor_receives(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind, world_start=(0.99, 0.7))  # 0.01 inside / 0.1 outside
    opened = time.monotonic()
    az, el = gimbal.command_velocity(3.0, 1.0)
    assert az == pytest.approx(0.01 / WATCHDOG, abs=1e-3)  # reaches the limit at the watchdog
    assert el == 0.0  # already beyond the limit: no further out
    sent = sim.received(kind=CommandKind.VELOCITY, since=opened)
    assert sent[0].command.rate == pytest.approx(-az, abs=1e-3)
    assert sent[1].command.rate == 0.0
    assert gimbal.command_velocity(0.0, -1.0)[1] == -1.0  # back towards the range is allowed


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_pushing_into_a_limit_never_passes_it(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind, world_start=(0.8, -0.4))
    deadline = time.monotonic() + 0.6
    worst = (-math.inf, math.inf)
    while time.monotonic() < deadline:
        gimbal.command_velocity(3.0, -2.0)
        az, el = world(CONFIG, sim)
        worst = (max(worst[0], az), min(worst[1], el))
        time.sleep(0.002)
    assert worst[0] <= CONFIG.azimuth.max_angle + 1e-3
    assert worst[1] >= CONFIG.elevation.min_angle - 1e-3
    assert gimbal.read_angles()[0] > 0.95  # it did get close


def test_clamp_rate_hand_values() -> None:
    axis = AxisConfig(min_angle=-1.0, max_angle=1.0, max_rate=2.0)
    assert clamp_rate(axis, 0.0, 5.0, 0.5) == 2.0
    assert clamp_rate(axis, 0.0, -5.0, 0.5) == -2.0
    assert clamp_rate(axis, 0.9, 5.0, 0.5) == pytest.approx(0.2)
    assert clamp_rate(axis, -0.9, -5.0, 0.5) == pytest.approx(-0.2)
    assert clamp_rate(axis, 1.2, 1.0, 0.5) == 0.0
    assert clamp_rate(axis, 1.2, -1.0, 0.5) == -1.0
    assert clamp_rate(axis, 0.9, -1.5, 0.5) == -1.5


def test_non_finite_rates_are_refused_before_sending(make_gimbal: Factory) -> None:
    sim, gimbal = make_gimbal("can")
    opened = time.monotonic()
    with pytest.raises(ValueError, match="finite"):
        gimbal.command_velocity(math.nan, 0.0)
    assert not sim.received(kind=CommandKind.VELOCITY, since=opened)
    assert gimbal.fault is None


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_watchdog_stops_both_motors(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind)
    # Commands keep coming for longer than the watchdog limit: no stop.
    start = time.monotonic()
    while time.monotonic() - start < 2.5 * WATCHDOG:
        gimbal.command_velocity(0.5, 0.3)
        time.sleep(0.01)
    assert not sim.received(kind=CommandKind.STOP, since=start)
    last = sim.received(2, CommandKind.VELOCITY)[-1].time
    for motor_id in (1, 2):
        stop = sim.wait_for(motor_id, CommandKind.STOP, since=last, timeout=2.0)
        assert stop is not None
        assert WATCHDOG - 0.01 <= stop.time - last <= WATCHDOG + 0.1
    assert gimbal.watchdog_trips == 1
    deadline = time.monotonic() + 1.0
    while any(abs(sim.state(m)[1]) > 0 for m in (1, 2)) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert sim.state(1)[1] == 0.0 and sim.state(2)[1] == 0.0
    assert gimbal.fault is None
    gimbal.command_velocity(0.1, 0.1)  # a new command moves it again


FAULTS = [
    ("can", Fault.DROP, ReplyTimeout),
    ("can", Fault.DELAY, ReplyTimeout),
    ("can", Fault.BAD_LENGTH, LengthError),
    ("can", Fault.BAD_HEADER, UnknownCommandError),
    ("rs485", Fault.DROP, ReplyTimeout),
    ("rs485", Fault.DELAY, ReplyTimeout),
    ("rs485", Fault.BAD_CHECKSUM, ChecksumError),
    ("rs485", Fault.BAD_LENGTH, LengthError),
    ("rs485", Fault.BAD_HEADER, HeaderError),
]


@pytest.mark.parametrize(("kind", "fault", "cause"), FAULTS)
def test_bad_replies_stop_the_motors_and_raise(
    make_gimbal: Factory, kind: str, fault: Fault, cause: type[Exception]
) -> None:
    sim, gimbal = make_gimbal(kind)
    gimbal.command_velocity(0.3, 0.3)
    injected = time.monotonic()
    sim.set_fault(fault, motor_id=2, delay=0.1)
    with pytest.raises(GimbalFault) as raised:
        while time.monotonic() < injected + 2.0:
            gimbal.command_velocity(0.3, 0.3)
            time.sleep(0.005)
    assert isinstance(raised.value.__cause__, cause)
    stops = [sim.wait_for(m, CommandKind.STOP, since=injected, timeout=1.0) for m in (1, 2)]
    for stop in stops:
        assert stop is not None
        assert stop.time - injected <= WATCHDOG + 0.1
    last_stop = max(stop.time for stop in stops if stop is not None)
    assert not sim.received(kind=CommandKind.VELOCITY, since=last_stop)
    # The fault stays and is raised by every call in the caller's thread ...
    assert gimbal.fault is raised.value
    with pytest.raises(GimbalFault):
        gimbal.read_angles()
    with pytest.raises(GimbalFault):
        gimbal.command_velocity(0.0, 0.0)
    # ... until cleared once the bus is healthy again.
    sim.set_fault(None)
    gimbal.clear_fault()
    assert gimbal.fault is None
    gimbal.command_velocity(0.1, 0.1)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_absent_motor_fails_at_start(make_gimbal: Factory, kind: str) -> None:
    with pytest.raises(GimbalFault) as raised:
        make_gimbal(kind, motor_ids=(1,))
    assert isinstance(raised.value.__cause__, ReplyTimeout)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_fault_met_by_the_watchdog_reaches_the_caller(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind)
    gimbal.command_velocity(0.3, -0.3)
    sent = time.monotonic()
    sim.set_fault(Fault.DROP)  # every motor goes silent
    deadline = sent + 2.0
    while gimbal.fault is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert gimbal.fault is not None
    for motor_id in (1, 2):  # the stops went out even though no reply came back
        stop = sim.wait_for(motor_id, CommandKind.STOP, since=sent, timeout=1.0)
        assert stop is not None
        assert stop.time - sent <= WATCHDOG + 0.1
    with pytest.raises(GimbalFault):  # never reported yet: close() raises it
        gimbal.close()


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_context_manager_stops_motors_on_exit(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind)
    with gimbal:
        gimbal.command_velocity(0.5, 0.5)
        inside = time.monotonic()
    assert sim.received(1, CommandKind.STOP, since=inside)
    assert sim.received(2, CommandKind.STOP, since=inside)

"""Faults in the middle of a command, at start-up and while stopping (issue #16, items 1-4).

Each test injects one fault into a gimbal on simulated motors and checks what the motors
received: no motor is left turning, the watchdog stays alive, and a fault is worded by what was
actually sent.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from eyerl.hardware.codec import Command, CommandKind, Reply
from eyerl.hardware.gimbal import Gimbal, GimbalFault
from eyerl.hardware.motor_sim import Fault, SimulatedMotors
from eyerl.hardware.transports import SerialTransport, TransportError

from .sim_gimbal import TRANSPORTS, WATCHDOG, Factory

pytestmark = pytest.mark.timeout(60)

try:
    import termios
except ImportError:  # pragma: no cover - Windows
    termios = None  # type: ignore[assignment]

needs_termios = pytest.mark.skipif(termios is None, reason="POSIX serial ports only")


def _fail_once(gimbal: Gimbal, motor_id: int, kind: CommandKind, error: BaseException) -> None:
    """Make the gimbal's next ``kind`` request to ``motor_id`` raise ``error`` before sending."""
    request = gimbal.link.request
    pending = [error]

    def failing(target: int, command: Command, timeout: float) -> Reply:
        if pending and target == motor_id and command.kind is kind:
            raise pending.pop()
        return request(target, command, timeout)

    gimbal.link.request = failing  # type: ignore[method-assign]


def _wait_until_still(sim: SimulatedMotors[Any], timeout: float = 1.0) -> tuple[float, float]:
    """Poll (with a deadline) until both simulated motors are at rest; their speeds, rad/s."""
    deadline = time.monotonic() + timeout
    speeds = (sim.state(1)[1], sim.state(2)[1])
    while any(speeds) and time.monotonic() < deadline:
        time.sleep(0.005)
        speeds = (sim.state(1)[1], sim.state(2)[1])
    return speeds


@pytest.mark.parametrize("error", [RuntimeError("injected"), KeyboardInterrupt()])
def test_error_between_the_two_velocity_commands_stops_the_first_motor(
    make_gimbal: Factory, error: BaseException
) -> None:
    sim, gimbal = make_gimbal("can")
    _fail_once(gimbal, 2, CommandKind.VELOCITY, error)
    with pytest.raises(type(error)):
        gimbal.command_velocity(1.0, 1.0)
    sent = sim.received(1, CommandKind.VELOCITY)
    assert len(sent) == 2 and sent[-1].command.rate != 0.0  # motor 1 did get its command
    stop = sim.wait_for(1, CommandKind.STOP, since=sent[-1].time, timeout=2.0)
    assert stop is not None
    assert stop.time - sent[-1].time <= WATCHDOG + 0.1
    assert _wait_until_still(sim) == (0.0, 0.0)


def test_watchdog_is_armed_before_the_first_byte(make_gimbal: Factory) -> None:
    """Even when the immediate stop cannot run, the watchdog stops the commanded motor."""
    sim, gimbal = make_gimbal("can")
    _fail_once(gimbal, 2, CommandKind.VELOCITY, RuntimeError("injected"))
    gimbal._stop_quietly = lambda: None  # type: ignore[assignment, method-assign, return-value]
    with pytest.raises(RuntimeError):
        gimbal.command_velocity(1.0, 1.0)
    del gimbal._stop_quietly  # the watchdog's own stop works again
    sent = sim.received(1, CommandKind.VELOCITY)[-1]
    stop = sim.wait_for(1, CommandKind.STOP, since=sent.time, timeout=2.0)
    assert stop is not None
    assert WATCHDOG - 0.01 <= stop.time - sent.time <= WATCHDOG + 0.1
    assert gimbal.watchdog_trips == 1


@needs_termios
def test_serial_flush_turns_termios_errors_into_transport_errors() -> None:
    class BrokenStream:
        timeout: float | None = None

        def read(self, size: int = 1) -> bytes:
            return b""

        def write(self, data: bytes, /) -> int:
            return len(data)

        def reset_input_buffer(self) -> None:
            raise termios.error(5, "Input/output error")

        def close(self) -> None:
            pass

    from eyerl.hardware.lk_tech import LKSerialCodec

    transport = SerialTransport(BrokenStream(), LKSerialCodec())
    with pytest.raises(TransportError, match="flush"):
        transport.flush()


@needs_termios
@pytest.mark.parametrize("kind", TRANSPORTS)
def test_failing_flush_neither_kills_the_watchdog_nor_keeps_stop_from_going_out(
    make_gimbal: Factory, kind: str
) -> None:
    sim, gimbal = make_gimbal(kind)

    def broken_flush() -> None:
        raise termios.error(5, "Input/output error")

    gimbal.link.flush = broken_flush  # type: ignore[method-assign]
    gimbal.command_velocity(0.5, 0.5)
    commanded = time.monotonic()
    sim.set_fault(Fault.DROP, motor_id=2)  # motor 2's Stop goes unanswered: flush, retry
    for motor_id in (1, 2):  # the watchdog trips, and Stop reaches both motors
        assert sim.wait_for(motor_id, CommandKind.STOP, since=commanded, timeout=2.0)
    deadline = time.monotonic() + 2.0
    while gimbal.fault is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert gimbal._watchdog.is_alive()
    assert gimbal.fault is not None
    message = str(gimbal.fault)
    assert "Stop acknowledged by motor 1" in message
    assert "Stop sent to motor 2, no reply" in message
    assert "motors stopped" not in message
    assert _wait_until_still(sim) == (0.0, 0.0)
    with pytest.raises(GimbalFault):  # the watchdog's fault, never reported; not termios.error
        gimbal.close()


def test_watchdog_survives_an_error_in_a_round(make_gimbal: Factory) -> None:
    sim, gimbal = make_gimbal("can")
    real_stop = gimbal._stop_quietly
    calls = []

    def failing_stop() -> Any:
        calls.append(time.monotonic())
        if len(calls) == 1:
            raise ValueError("injected into the watchdog")
        return real_stop()

    gimbal._stop_quietly = failing_stop  # type: ignore[method-assign]
    gimbal.command_velocity(0.5, 0.5)
    deadline = time.monotonic() + 2.0
    while gimbal.fault is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert gimbal._watchdog.is_alive()
    assert gimbal.fault is not None and "watchdog round failed" in str(gimbal.fault)
    assert len(calls) >= 2  # the fault itself stopped the motors again
    assert _wait_until_still(sim) == (0.0, 0.0)


@pytest.mark.parametrize("kind", TRANSPORTS)
def test_opening_stops_motors_left_running(make_gimbal: Factory, kind: str) -> None:
    sim, gimbal = make_gimbal(kind, initial_speed=0.5)  # a crashed process left them turning
    for motor_id in (1, 2):
        first = sim.received(motor_id)
        kinds = [entry.command.kind for entry in first[:3]]
        assert kinds == [CommandKind.STOP, CommandKind.VELOCITY, CommandKind.RUN]
        assert first[1].command.rate == 0.0  # the old target is replaced before Run
    assert _wait_until_still(sim) == (0.0, 0.0)
    assert gimbal.startup_state is not None
    angles, speeds = gimbal.startup_state  # read after the Stop: slowing down, not faster
    assert angles == pytest.approx((0.0, 0.0), abs=0.05)
    assert all(abs(s) <= 0.5 + 1e-6 for s in speeds)
    assert gimbal.fault is None


def test_clear_fault_on_a_dead_bus_keeps_the_fault(make_gimbal: Factory) -> None:
    sim, gimbal = make_gimbal("can")
    sim.set_fault(Fault.DROP)
    with pytest.raises(GimbalFault):
        gimbal.command_velocity(0.1, 0.1)

    def dead_flush() -> None:
        raise TransportError("CAN receive failed: bus down")

    gimbal.link.flush = dead_flush  # type: ignore[method-assign]
    with pytest.raises(GimbalFault) as raised:
        gimbal.clear_fault()
    assert isinstance(raised.value.__cause__, TransportError)
    assert gimbal.fault is raised.value
    with pytest.raises(GimbalFault):
        gimbal.command_velocity(0.1, 0.1)


def test_clear_fault_does_not_resume_the_old_command(make_gimbal: Factory) -> None:
    sim, gimbal = make_gimbal("can")
    gimbal.command_velocity(0.5, 0.5)
    sim.set_fault(Fault.DROP, motor_id=2)
    with pytest.raises(GimbalFault):
        while True:
            gimbal.command_velocity(0.5, 0.5)
    sim.set_fault(None)
    cleared = time.monotonic()
    gimbal.clear_fault()
    after = [e.command for e in sim.received(2, since=cleared)]
    kinds = [c.kind for c in after]
    assert kinds.index(CommandKind.VELOCITY) < kinds.index(CommandKind.RUN)
    assert after[kinds.index(CommandKind.VELOCITY)].rate == 0.0
    assert gimbal.fault is None

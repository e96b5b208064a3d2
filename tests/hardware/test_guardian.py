"""The watchdog outside the driver's process (issue #16, item 3): motors left running by a
driver that hangs or is killed outright are stopped."""

from __future__ import annotations

import functools
import os
import time

import pytest

from eyerl.hardware.codec import CommandKind
from eyerl.hardware.guardian import StopGuardian, serial_link
from eyerl.hardware.motor_model import SimMotorConfig
from eyerl.hardware.motor_sim import SimulatedMotors

pytestmark = [
    pytest.mark.timeout(60),
    pytest.mark.skipif(not hasattr(os, "fork"), reason="POSIX only (pty, fork)"),
]


@pytest.fixture
def running_motors():
    """Two motors on an RS-485 pty, turning at 0.5 rad/s as a dead driver left them."""
    motors = {i: SimMotorConfig(initial_speed=0.5) for i in (1, 2)}
    with SimulatedMotors.on_pty(motors) as sim:
        yield sim


def _stopped(sim, since: float, timeout: float = 3.0) -> bool:
    return all(
        sim.wait_for(m, CommandKind.STOP, since=since, timeout=timeout) is not None for m in (1, 2)
    )


def test_guardian_stops_the_motors_when_the_beats_stop(running_motors):
    sim = running_motors
    guardian = StopGuardian(functools.partial(serial_link, sim.port), (1, 2), timeout=0.2)
    try:
        for _ in range(5):  # alive and in control: nothing is stopped
            guardian.beat()
            silent = time.monotonic()
            time.sleep(0.05)
        assert not sim.received(kind=CommandKind.STOP)
        assert _stopped(sim, silent)
        first = min(c.time for c in sim.received(kind=CommandKind.STOP))
        assert 0.19 <= first - silent <= 1.5
        deadline = time.monotonic() + 1.0
        while any(sim.state(m)[1] for m in (1, 2)) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sim.state(1)[1] == 0.0 and sim.state(2)[1] == 0.0
    finally:
        guardian.close()
    assert not guardian.process.is_alive()


def test_guardian_stops_the_motors_when_the_driver_is_killed(running_motors):
    sim = running_motors
    ready_r, ready_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the driver: starts a guardian, beats once, dies without any cleanup
        try:
            guardian = StopGuardian(functools.partial(serial_link, sim.port), (1, 2), timeout=30)
            guardian.beat()
            os.write(ready_w, b"r")
        finally:
            os._exit(0)
    os.close(ready_w)
    assert os.read(ready_r, 1) == b"r"
    os.close(ready_r)
    died = time.monotonic()
    os.waitpid(pid, 0)
    assert _stopped(sim, died - 0.01)  # long before the 30 s timeout: the pipe closed
    assert max(c.time for c in sim.received(kind=CommandKind.STOP)) - died < 3.0

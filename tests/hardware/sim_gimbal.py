"""Shared set-up of the gimbal tests: a gimbal config with distinct axes, and helpers.

The ``make_gimbal`` fixture (tests/hardware/conftest.py) opens a :class:`Gimbal` on simulated
LK-TECH motors over the virtual CAN bus ("can") or an RS-485 pty ("rs485").
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from eyerl.hardware.gimbal import AxisConfig, Gimbal, GimbalConfig
from eyerl.hardware.motor_sim import SimulatedMotors

WATCHDOG = 0.15  # s
REPLY_TIMEOUT = 0.08  # s; generous: on a loaded 2-core CI machine replies took 20-50+ ms (below the
# 0.1 s delay the fault tests inject, so those still time out)
CONFIG = GimbalConfig(
    azimuth=AxisConfig(sign=-1, zero_offset=0.3, min_angle=-1.0, max_angle=1.0, max_rate=3.0),
    elevation=AxisConfig(sign=1, zero_offset=-0.2, min_angle=-0.6, max_angle=0.6, max_rate=2.0),
    watchdog_timeout=WATCHDOG,
    reply_timeout=REPLY_TIMEOUT,
)
TRANSPORTS = ["can", "rs485"]

Factory = Callable[..., tuple[SimulatedMotors[Any], Gimbal]]


def world(config: GimbalConfig, sim: SimulatedMotors[Any]) -> tuple[float, float]:
    """The simulated motors' angles in the world convention, rad."""
    return config.azimuth.to_world(sim.state(1)[0]), config.elevation.to_world(sim.state(2)[0])

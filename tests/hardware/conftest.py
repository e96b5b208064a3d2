"""Hardware tests run real threads against 20-50 ms reply deadlines.

The root conftest imports torch, which leaves about a million long-lived objects; a full
garbage collection then pauses every thread for 50-80 ms, long enough for a simulated motor
(which shares this process) to miss a reply deadline. Freezing the objects that exist after
import keeps collections short. A real deployment that imports torch next to the gimbal
driver wants the same (``gc.freeze()`` once after start-up).
"""

from __future__ import annotations

import gc
import uuid
from collections.abc import Iterator
from typing import Any

import pytest

from eyerl.hardware.gimbal import Gimbal, GimbalConfig, GimbalFault
from eyerl.hardware.motor_model import SimMotorConfig
from eyerl.hardware.motor_sim import SimulatedMotors

from .sim_gimbal import CONFIG, Factory


@pytest.fixture(scope="session", autouse=True)
def _freeze_long_lived_objects() -> None:
    gc.collect()
    gc.freeze()


@pytest.fixture
def make_gimbal() -> Iterator[Factory]:
    """make_gimbal(kind, config=CONFIG, world_start=(0, 0), motor_ids=(1, 2),
    initial_speed=0.0) -> (sim, gimbal); everything is closed after the test."""
    opened: list[tuple[SimulatedMotors[Any], Gimbal | None]] = []

    def make(
        kind: str,
        config: GimbalConfig = CONFIG,
        world_start: tuple[float, float] = (0.0, 0.0),
        motor_ids: tuple[int, ...] = (1, 2),
        initial_speed: float = 0.0,
    ) -> tuple[SimulatedMotors[Any], Gimbal]:
        axes = (config.azimuth, config.elevation)
        motors = {
            i: SimMotorConfig(
                initial_angle=axes[i - 1].to_motor(world_start[i - 1]),
                initial_speed=initial_speed,
            )
            for i in motor_ids
        }
        if kind == "can":
            channel = f"gimbal-{uuid.uuid4().hex}"
            sim: SimulatedMotors[Any] = SimulatedMotors.on_can(channel, motors)
            opened.append((sim, None))
            gimbal = Gimbal.from_can(channel, config=config)
        else:
            sim = SimulatedMotors.on_pty(motors)
            opened.append((sim, None))
            gimbal = Gimbal.from_serial(sim.port, config=config)
        opened[-1] = (sim, gimbal)
        return sim, gimbal

    yield make
    for sim, gimbal in opened:
        if gimbal is not None:
            try:
                gimbal.close()
            except GimbalFault:
                pass
        sim.close()
        assert sim.error is None

"""recipes/deploy.py on its fake backend: every close runs, from any state (issue #16, item 5),
and the run's CSV log survives the error that ends it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from eyerl.hardware import GimbalFault
from eyerl.hardware.codec import CommandKind
from eyerl.hardware.motor_sim import Fault
from eyerl.render import eye_camera
from tests.recipes.test_scene_search import load

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def deploy(monkeypatch: pytest.MonkeyPatch) -> Any:
    """The deploy recipe, recording the simulated motors and fake cameras it opens."""
    module = load("deploy")
    module.opened_sims, module.opened_cameras = [], []
    on_can = module.SimulatedMotors.on_can

    def recording_motors(*args: Any, **kwargs: Any) -> Any:
        module.opened_sims.append(on_can(*args, **kwargs))
        return module.opened_sims[-1]

    class RecordingCamera(module.FakeCamera):
        closed = False

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            module.opened_cameras.append(self)

        def close(self) -> None:
            self.closed = True

    monkeypatch.setattr(module.SimulatedMotors, "on_can", staticmethod(recording_motors))
    monkeypatch.setattr(module, "FakeCamera", RecordingCamera)
    return module


def test_eye_hardware_closes_everything_from_the_fault_state(deploy: Any) -> None:
    cfg = deploy.DeployConfig(eye=Path("unused"), backend="fake", fake_camera_scale=0.1)
    with pytest.raises(GimbalFault):
        with deploy.eye_hardware(cfg, eye_camera()) as (gimbal, _camera):
            (sim,) = deploy.opened_sims
            gimbal.command_velocity(0.3, 0.3)
            sim.set_fault(Fault.DROP)  # the bus goes silent: the next command faults
            gimbal.command_velocity(0.3, 0.3)
    (camera,) = deploy.opened_cameras
    assert camera.closed
    assert gimbal._closed.is_set() and not gimbal._watchdog.is_alive()
    assert not sim._thread.is_alive()  # the simulator was closed too
    last_velocity = max(c.time for c in sim.received(kind=CommandKind.VELOCITY))
    for motor_id in (1, 2):
        assert sim.received(motor_id, CommandKind.STOP, since=last_velocity)


def test_eye_hardware_closes_the_simulator_when_the_camera_fails(deploy: Any) -> None:
    cfg = deploy.DeployConfig(eye=Path("unused"), backend="fake", panorama=Path("missing.jpg"))
    with pytest.raises(Exception, match=r"missing\.jpg"):
        with deploy.eye_hardware(cfg, eye_camera()):
            pass
    (sim,) = deploy.opened_sims
    assert not sim._thread.is_alive()


@pytest.mark.parametrize("field", ["steps", "rate_hz", "servo_hz"])
def test_deploy_refuses_non_positive_counts_before_any_work(deploy: Any, field: str) -> None:
    with pytest.raises(ValueError, match=f"--{field.replace('_', '-')} must be positive"):
        deploy.DeployConfig(eye=Path("unused"), **{field: 0})
    assert deploy.opened_sims == []

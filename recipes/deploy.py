"""Run a trained eye on the robot (or on its fakes) in a paced control loop.

Usage:
    python recipes/deploy.py --eye runs/demo --backend fake --steps 300        # no robot needed
    python recipes/deploy.py --eye runs/demo --backend can --can-channel can0 --camera 0
    python recipes/deploy.py --eye runs/demo --backend serial --serial-port /dev/ttyUSB0

The fake backend runs simulated motors on python-can's virtual bus and a camera that renders
what the eye would see in a panorama, so the whole loop runs anywhere. Ctrl-C (or any error)
stops every motor before exiting. Writes a CSV of the gaze per step when --log is given.
"""

from __future__ import annotations

import contextlib
import csv
import gc
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import tyro
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data import default_panorama, load_panorama
from eyerl.envs import ACTION_SETS, RealEnvConfig, RealEyeRobotEnv
from eyerl.hardware import Gimbal, GimbalConfig, SimMotorConfig, SimulatedMotors
from eyerl.hardware.camera import CameraStream, FakeCamera
from eyerl.hardware.eye_controller import EyeControllerConfig
from eyerl.models import make_eye_operator
from eyerl.train.loading import load_fort


@dataclass(frozen=True)
class DeployConfig:
    eye: Path
    """The eye's run directory or checkpoint (AVP / scene search / BC-RL)."""
    backend: Literal["fake", "can", "serial"] = "fake"
    can_channel: str = "can0"
    can_interface: str = "socketcan"
    serial_port: str = "/dev/ttyUSB0"
    camera: str = "0"
    """OpenCV camera index or URL (real backends)."""
    panorama: Path = default_panorama()
    """What the fake camera sees."""
    steps: int = 300
    rate_hz: float = 30.0
    smoothing: float = 0.5
    """EMA weight of the newest eye velocity (paper 0.05, released code 0.5)."""
    pace: bool = True
    """Hold each step to 1 / rate_hz seconds."""
    log: Path | None = None


@contextlib.contextmanager
def eye_hardware(cfg: DeployConfig, camera_model) -> Iterator[tuple[Gimbal, object]]:
    """The gimbal and camera for the backend; everything is stopped and closed on exit."""
    sim = None
    if cfg.backend == "fake":
        gc.collect()
        gc.freeze()  # keep garbage collections short next to the motor replies
        channel = f"eyerl-deploy-{uuid.uuid4().hex[:8]}"
        sim = SimulatedMotors.on_can(channel, {1: SimMotorConfig(), 2: SimMotorConfig()})
        gimbal = Gimbal.from_can(channel, config=GimbalConfig(watchdog_timeout=2.0))
        camera = FakeCamera(
            load_panorama(cfg.panorama, size=(1024, 512)), camera_model, gimbal.read_angles
        )
    elif cfg.backend == "can":
        gimbal = Gimbal.from_can(cfg.can_channel, interface=cfg.can_interface)
        camera = CameraStream(int(cfg.camera) if cfg.camera.isdigit() else cfg.camera)
    else:
        gimbal = Gimbal.from_serial(cfg.serial_port)
        camera = CameraStream(int(cfg.camera) if cfg.camera.isdigit() else cfg.camera)
    try:
        yield gimbal, camera
    finally:
        gimbal.stop()
        gimbal.close()
        camera.close()
        if sim is not None:
            sim.close()


def main(cfg: DeployConfig) -> list[tuple[float, float]]:
    """Runs the loop; returns the gaze (azimuth, elevation) after every step."""
    fort, run = load_fort(cfg.eye)
    policy = make_eye_operator(fort).get_policy_operator()
    pyramid = fort.config.pyramid
    env_cfg = RealEnvConfig(
        pyramid=pyramid,
        action_set=ACTION_SETS[run["action_set"]],
        controller=EyeControllerConfig(step_period=1 / cfg.rate_hz, smoothing=cfg.smoothing),
        episode_steps=cfg.steps,
        pace=cfg.pace,
    )
    gazes: list[tuple[float, float]] = []
    with eye_hardware(cfg, pyramid.camera) as (gimbal, camera):
        env = RealEyeRobotEnv(gimbal, camera, env_cfg)
        try:
            td = env.reset()
            start = time.monotonic()
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                for _ in range(cfg.steps):
                    td = env.step(policy(td))["next"]
                    az, el = (float(x) for x in td["gaze_angles"][0])
                    gazes.append((az, el))
            rate = cfg.steps / (time.monotonic() - start)
            print(
                f"ran {cfg.steps} steps at {rate:.1f} Hz; final gaze az {az:+.3f} rad, el {el:+.3f} rad"
            )
        except KeyboardInterrupt:
            print("interrupted: stopping the eye", file=sys.stderr)
        finally:
            env.close()
    if cfg.log is not None:
        cfg.log.parent.mkdir(parents=True, exist_ok=True)
        with cfg.log.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "azimuth_rad", "elevation_rad"])
            writer.writerows((i, a, e) for i, (a, e) in enumerate(gazes))
    return gazes


if __name__ == "__main__":
    main(tyro.cli(DeployConfig))

"""Run a trained eye, and a trained hand on the arm, on the robot (or on its fakes), at 30 Hz.

Usage:
    python recipes/deploy.py --eye runs/bcrl --backend fake --steps 300         # no robot needed
    python recipes/deploy.py --eye runs/demo --backend fake                      # an eye alone
    python recipes/deploy.py --eye runs/bcrl --backend can --can-channel can0 --camera 0 \
        --arm-host 192.168.1.10 --gripper-host 192.168.1.10
    python recipes/deploy.py --eye runs/avp --hand runs/bcrl --backend serial --serial-port /dev/ttyUSB0

The fake backend runs simulated eye motors on python-can's virtual bus, a camera that renders
what the eye would see in a panorama, a fake arm and a fake Robotiq gripper server on
127.0.0.1, so the whole loop runs anywhere. Each step the eye acts on the newest frame and the
hand's chunk (from the same observation) goes to the arm's servo loop (eyerl.deploy.HandDriver:
decoded around the measured joints, clamped to the demonstrated workspace, ensembled and rate
limited by eyerl.hardware.ChunkFollower at --servo-hz). Ctrl-C (or any error) stops every motor
before exiting. Writes a CSV of the gaze and arm joints per step when --log is given;
--view-port 8080 serves a live view (pyramid, gaze, joints) at http://127.0.0.1:8080.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import gc
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import tyro
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data import default_panorama, load_panorama
from eyerl.deploy import HandDriver, HandDriverConfig
from eyerl.envs import ACTION_SETS, RealEnvConfig, RealEyeRobotEnv
from eyerl.errors import run_cli
from eyerl.hardware import (
    ChunkFollower,
    ChunkFollowerConfig,
    FakeArm,
    FakeRobotiqServer,
    Gimbal,
    GimbalConfig,
    RobotiqGripper,
    ServoLoop,
    SimMotorConfig,
    SimulatedMotors,
    URArm,
    URArmConfig,
)
from eyerl.hardware.camera import CameraStream, FakeCamera
from eyerl.hardware.eye_controller import EyeControllerConfig
from eyerl.io import atomic_path
from eyerl.models import make_eye_operator, make_hand_module
from eyerl.train.loading import HAND_FILE, HandSpec, load_fort, load_hand_spec, run_dir_of
from eyerl.viewer.live import LiveView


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
    fake_camera_scale: float = 0.25
    """The fake camera renders at this fraction of the eye camera's size and resizes up (1.0:
    full detail, but each new elevation's fisheye map then costs ~0.2 s on a CPU)."""
    steps: int = 300
    rate_hz: float = 30.0
    smoothing: float = 0.5
    """EMA weight of the newest eye velocity (paper 0.05, released code 0.5)."""
    pace: bool = True
    """Hold each step to 1 / rate_hz seconds."""
    hand_delay: float = 2.0
    """Seconds the eye searches alone before the hand may move the arm."""
    hand: Path | None = None
    """The hand's BC-RL run (directory or checkpoint); None: the eye's run when it has a hand
    (RUN_DIR/hand.json), otherwise the eye runs alone."""
    arm_host: str | None = None
    """The UR arm's IP (real backends; needs eyerl[robot]); the fake backend uses a fake arm."""
    gripper_host: str | None = None
    """The Robotiq gripper's IP (real backends); the fake backend runs a fake gripper server."""
    servo_hz: float = 500.0
    """The arm's control rate (UR e-Series 500, CB3 125)."""
    follower: ChunkFollowerConfig = field(default_factory=ChunkFollowerConfig)
    """Chunk ensembling and joint speed / acceleration limits (its step_period and
    control_period are set from the hand's chunk period and --servo-hz)."""
    driver: HandDriverConfig = field(default_factory=HandDriverConfig)
    view_port: int | None = None
    """Serve a live browser view (pyramid, gaze, arm joints) on this port (127.0.0.1)."""
    log: Path | None = None
    """CSV of the gaze and arm joints per step; written however the run ends (error, Ctrl-C),
    up to the last step completed."""

    def __post_init__(self) -> None:
        for name in ("steps", "rate_hz", "servo_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}"
                )
        if not 0 < self.fake_camera_scale <= 1:
            raise ValueError(f"--fake-camera-scale must be in (0, 1], got {self.fake_camera_scale}")


@dataclass
class DeployLog:
    """What a run did, per step: the gaze (azimuth, elevation; rad) and the arm's measured
    joints (rad; None without an arm); and how many hand chunks went to the arm."""

    gazes: list[tuple[float, float]] = field(default_factory=list)
    joints: list[np.ndarray | None] = field(default_factory=list)
    chunks_sent: int = 0


@contextlib.contextmanager
def eye_hardware(cfg: DeployConfig, camera_model) -> Iterator[tuple[Gimbal, object]]:
    """The gimbal and camera for the backend; on exit every one of them is closed (the
    gimbal's close stops both motors, also in its fault state), whatever the others raise."""
    with contextlib.ExitStack() as stack:
        if cfg.backend == "fake":
            gc.collect()
            gc.freeze()  # keep garbage collections short next to the motor replies
            channel = f"eyerl-deploy-{uuid.uuid4().hex[:8]}"
            sim = SimulatedMotors.on_can(channel, {1: SimMotorConfig(), 2: SimMotorConfig()})
            stack.callback(sim.close)
            # The simulated motors share this process (and its CPU) with the model: a slow
            # step must not read as a lost reply.
            fake = GimbalConfig(watchdog_timeout=2.0, reply_timeout=0.2)
            gimbal = stack.enter_context(Gimbal.from_can(channel, config=fake))
            camera: Any = FakeCamera(
                load_panorama(cfg.panorama, size=(1024, 512)), camera_model, gimbal.read_angles,
                render_scale=cfg.fake_camera_scale,
            )  # fmt: skip
        else:
            if cfg.backend == "can":
                gimbal = Gimbal.from_can(cfg.can_channel, interface=cfg.can_interface)
            else:
                gimbal = Gimbal.from_serial(cfg.serial_port)
            stack.enter_context(gimbal)
            camera = CameraStream(int(cfg.camera) if cfg.camera.isdigit() else cfg.camera)
        stack.callback(camera.close)
        yield gimbal, camera


@contextlib.contextmanager
def arm_hardware(
    cfg: DeployConfig, spec: HandSpec
) -> Iterator[tuple[ServoLoop | None, RobotiqGripper | None]]:
    """The arm's running servo loop and the gripper (None when this backend has none); on exit
    the servo loop stops the arm and everything is disconnected."""
    with contextlib.ExitStack() as stack:
        if cfg.backend == "fake":
            home = np.asarray(spec.codec.stats.absolute.mean[:6])  # start where the demos were
            arm: Any = FakeArm(home, rate_hz=cfg.servo_hz)
            server = stack.enter_context(FakeRobotiqServer())
            host, port = server.address
        elif cfg.arm_host is not None:
            arm = URArm(URArmConfig(cfg.arm_host, frequency=cfg.servo_hz))
            host, port = cfg.gripper_host, 63352
        else:
            yield None, None
            return
        gripper = None
        if host is not None:
            gripper = stack.enter_context(RobotiqGripper(host, port).connect())
            gripper.activate()
        arm.connect()
        stack.callback(arm.disconnect)
        follower_cfg = dataclasses.replace(
            cfg.follower, step_period=spec.step_period, control_period=1.0 / cfg.servo_hz
        )
        servo = stack.enter_context(ServoLoop(ChunkFollower(arm, follower_cfg), cfg.servo_hz))
        yield servo, gripper


def hand_run(cfg: DeployConfig) -> Path | None:
    """The run whose hand drives the arm, or None (eye only)."""
    if cfg.hand is not None:
        return cfg.hand
    return cfg.eye if (run_dir_of(cfg.eye) / HAND_FILE).exists() else None


StepHook = Callable[[TensorDictBase, int, np.ndarray | None], object]


def main(cfg: DeployConfig, hook: StepHook | None = None) -> DeployLog:
    """Runs the loop; returns what it did (:class:`DeployLog`). ``hook(observation, step,
    arm_joints)`` is called after every step (e.g. a viewer; ``--view-port`` uses
    :class:`eyerl.viewer.live.LiveView`); it must return quickly."""
    fort, run = load_fort(cfg.eye)
    hand_path = hand_run(cfg)
    same_model = hand_path is not None and run_dir_of(hand_path) == run_dir_of(cfg.eye)
    policy = make_eye_operator(fort, with_hand=same_model).get_policy_operator()
    hand = None
    if hand_path is not None and not same_model:
        hand_fort, _ = load_fort(hand_path)
        if hand_fort.config.pyramid != fort.config.pyramid:
            raise ValueError(
                f"--hand {hand_path}: its model sees another foveal pyramid than the eye's "
                f"({cfg.eye}); train both on the same one"
            )
        hand = make_hand_module(hand_fort)
    pyramid = fort.config.pyramid
    env_cfg = RealEnvConfig(
        pyramid=pyramid,
        action_set=ACTION_SETS[run["action_set"]],
        controller=EyeControllerConfig(
            step_period=1 / cfg.rate_hz, smoothing=cfg.smoothing, hand_delay=cfg.hand_delay
        ),
        episode_steps=cfg.steps,
        pace=cfg.pace,
    )
    spec = load_hand_spec(hand_path) if hand_path is not None else None
    log = DeployLog()
    with contextlib.ExitStack() as stack:
        if cfg.log is not None:  # runs last, after every motor has stopped, however we leave
            stack.callback(write_log, cfg.log, log)
        if hook is None and cfg.view_port is not None:
            view = stack.enter_context(LiveView(cfg.view_port))
            print(f"live view at http://127.0.0.1:{view.port}")
            hook = view.update
        gimbal, camera = stack.enter_context(eye_hardware(cfg, pyramid.camera))
        servo, gripper = (
            stack.enter_context(arm_hardware(cfg, spec)) if spec is not None else (None, None)
        )
        driver = (
            HandDriver(servo, spec, gripper, cfg.driver)
            if servo is not None and spec is not None
            else None
        )
        env = RealEyeRobotEnv(
            gimbal, camera, env_cfg, proprio=driver.proprio if driver is not None else None
        )
        stack.callback(env.close)
        try:
            td = env.reset()
            observed_at = time.monotonic()
            start = observed_at
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                for _ in range(cfg.steps):
                    td = policy(td)
                    if hand is not None:
                        td = hand(td)
                    if driver is not None:
                        driver.act(td, observed_at)
                    td = env.step(td)["next"]
                    observed_at = time.monotonic()
                    az, el = (float(x) for x in td["gaze_angles"][0])
                    log.gazes.append((az, el))
                    log.joints.append(servo.joints() if servo is not None else None)
                    if hook is not None:
                        hook(td, len(log.gazes) - 1, log.joints[-1])
            rate = cfg.steps / (time.monotonic() - start)
            arm_note = f", {driver.chunks_sent} hand chunks to the arm" if driver else ", no arm"
            print(
                f"ran {cfg.steps} steps at {rate:.1f} Hz{arm_note}; "
                f"final gaze az {az:+.3f} rad, el {el:+.3f} rad"
            )
        except KeyboardInterrupt:
            print("interrupted: stopping the eye and the arm", file=sys.stderr)
        log.chunks_sent = driver.chunks_sent if driver is not None else 0
    return log


def write_log(path: Path, log: DeployLog) -> None:
    """One CSV row per step: gaze angles and the arm's joints (empty without an arm)."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "azimuth_rad", "elevation_rad", *(f"q{j}_rad" for j in range(6))])
        for i, ((a, e), q) in enumerate(zip(log.gazes, log.joints, strict=True)):
            writer.writerow([i, a, e, *(q if q is not None else [""] * 6)])


if __name__ == "__main__":
    run_cli(lambda: main(tyro.cli(DeployConfig)))

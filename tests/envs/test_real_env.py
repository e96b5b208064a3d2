"""RealEyeRobotEnv on fakes: simulated motors on a virtual CAN bus, a rendering camera."""

from __future__ import annotations

import gc
import uuid

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from eyerl.envs import ACTION_SETS, EyeGym, EyeGymConfig
from eyerl.envs.real import RealEnvConfig, RealEyeRobotEnv
from eyerl.hardware import Gimbal, GimbalConfig, SimMotorConfig, SimulatedMotors
from eyerl.hardware.camera import FakeCamera
from eyerl.hardware.eye_controller import EyeControllerConfig
from eyerl.render import FisheyeCamera, FovealPyramid

CAM = FisheyeCamera(192, 120, (105.9, 105.9, 95.5, 59.5), (-0.06, 0.0, 0.0, 0.0))
PYR = FovealPyramid(camera=CAM, levels=2, resolution=32, fovea_px=48.0)


@pytest.fixture
def real_env(jordan_pond_small):
    gc.collect()
    gc.freeze()  # keep collections short next to the 20 ms motor replies
    channel = f"eye-{uuid.uuid4().hex}"
    sim = SimulatedMotors.on_can(channel, {1: SimMotorConfig(), 2: SimMotorConfig()})
    # Replies get 0.2 s (real motors: 20 ms): the fake camera renders in this process and may
    # hold the GIL past 20 ms on a loaded machine; reply timing has tests of its own.
    gimbal = Gimbal.from_can(channel, config=GimbalConfig(watchdog_timeout=2.0, reply_timeout=0.2))
    camera = FakeCamera(jordan_pond_small, CAM, gimbal.read_angles)
    config = RealEnvConfig(
        pyramid=PYR,
        controller=EyeControllerConfig(step_period=0.02, hand_delay=0.0),
        episode_steps=200,
        pace=True,
    )
    env = RealEyeRobotEnv(gimbal, camera, config)
    yield env
    env.close()
    gimbal.close()
    sim.close()


def test_specs_match_eyegym(real_env, panoramas_dir):
    sim = EyeGym(
        [panoramas_dir / "earth_blue_marble_1024x512.jpg"],
        EyeGymConfig(pyramid=PYR, panorama_width=256),
        batch_size=1,
    )
    assert real_env.observation_spec == sim.observation_spec
    assert real_env.action_spec == sim.action_spec
    assert real_env.done_spec == sim.done_spec and real_env.reward_spec == sim.reward_spec


def test_check_env_specs_and_a_100_step_rollout(real_env):
    check_env_specs(real_env)
    td = real_env.rollout(100, break_when_any_done=False)
    assert td["next", "pyramid"].shape == (1, 100, 2, 3, 32, 32)
    assert float(td["next", "pyramid"].std()) > 0.05


def test_actions_move_the_real_eye(real_env):
    td = real_env.reset()
    left = ACTION_SETS["paper"].index("left 10")
    start = float(td["gaze_angles"][0, 0])
    for _ in range(15):
        td["action"] = torch.tensor([left])
        td = real_env.step(td)["next"]
    assert float(td["gaze_angles"][0, 0]) > start + 0.2  # turned left (positive azimuth)

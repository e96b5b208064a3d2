"""The hand driver (eyerl.deploy) and the hand spec a BC-RL run saves for it."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from eyerl.data.stats import ChunkCodec, DemoStats
from eyerl.deploy import HandDriver, HandDriverConfig
from eyerl.hardware import ChunkFollower, ChunkFollowerConfig, FakeArm, RobotiqGripper, ServoLoop
from eyerl.hardware.fake_robotiq import FakeRobotiqServer
from eyerl.train.loading import HandSpec, load_hand_spec, save_hand_spec

PERIOD = 1 / 15


def _codec(parameterization="relative") -> ChunkCodec:
    t = np.linspace(0, 1, 40)[:, None]
    states = np.concatenate([0.3 * np.sin(t + np.arange(6)), (t > 0.5).astype(float)], axis=1)
    return ChunkCodec(DemoStats.compute([states], chunk_length=5), parameterization)


def _obs(chunk: torch.Tensor, paused: bool = False) -> TensorDict:
    return TensorDict(
        {"hand_chunk": chunk[None], "paused": torch.tensor([[paused]])}, batch_size=[1]
    )


@pytest.fixture
def servo():
    arm = FakeArm(np.zeros(6))
    arm.connect()
    config = ChunkFollowerConfig(step_period=PERIOD, control_period=1 / 500)
    with ServoLoop(ChunkFollower(arm, config), 500.0) as loop:
        yield loop


def test_codec_and_hand_spec_round_trip(tmp_path):
    codec = _codec()
    again = ChunkCodec.from_json(json.loads(json.dumps(codec.to_json())), "codec")
    assert again.parameterization == "relative" and again.stats.close_to(codec.stats, atol=0)
    (tmp_path / "config.json").write_text("{}")  # a run directory
    save_hand_spec(tmp_path, HandSpec(codec, PERIOD))
    spec = load_hand_spec(tmp_path)
    assert spec.step_period == pytest.approx(PERIOD)
    x = torch.rand(5, 7) * 2 - 1
    state = torch.rand(7)
    assert torch.equal(spec.codec.decode(x, state), codec.decode(x, state))


def test_a_bad_hand_spec_names_the_file(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"hand\.json"):
        load_hand_spec(tmp_path)
    (tmp_path / "hand.json").write_text('{"codec": {"parameterization": "sideways"}}')
    with pytest.raises(ValueError, match=r"hand\.json"):
        load_hand_spec(tmp_path)
    with pytest.raises(ValueError, match="step_period"):
        HandSpec(_codec(), 0.0)


def test_driver_decodes_around_the_measured_joints_and_clamps_to_the_workspace(servo):
    codec = _codec()
    driver = HandDriver(servo, HandSpec(codec, PERIOD), config=HandDriverConfig(0.05))
    state = np.concatenate([servo.joints(), [0.0]])
    inside = torch.zeros(5, 7)  # the centre of the demonstrated offsets
    sent = driver.act(_obs(inside), observed_at=time.monotonic())
    assert sent is not None
    expected = codec.decode(inside.double(), torch.as_tensor(state)).numpy()
    expected[:, :6] = np.clip(expected[:, :6], driver.lower, driver.upper)
    np.testing.assert_allclose(sent, expected, atol=1e-12)
    # A chunk asking for far more than the demos did is held at their range + the margin.
    far = driver.act(_obs(torch.full((5, 7), 50.0)), observed_at=time.monotonic())
    assert far is not None
    upper = np.asarray(codec.stats.absolute.max[:6]) + 0.05
    np.testing.assert_allclose(far[:, :6], np.broadcast_to(upper, (5, 6)))
    assert (far[:, 6] == 1.0).all() and driver.chunks_sent == 2


def test_driver_sends_nothing_while_the_eye_is_paused(servo):
    driver = HandDriver(servo, HandSpec(_codec(), PERIOD))
    assert driver.act(_obs(torch.zeros(5, 7), paused=True), observed_at=0.0) is None
    assert driver.chunks_sent == 0 and servo.target(PERIOD) is None


def test_proprio_is_the_measured_state_normalised_like_the_demos(servo):
    codec = _codec()
    driver = HandDriver(servo, HandSpec(codec, PERIOD))
    expected = codec.normalize_state(torch.zeros(7, dtype=torch.float64)).float().numpy()
    np.testing.assert_allclose(driver.proprio(), expected)


def test_follower_period_must_match_the_hand(servo):
    with pytest.raises(ValueError, match="step_period"):
        HandDriver(servo, HandSpec(_codec(), 1 / 30))


def test_gripper_follows_the_chunks_past_the_deadband(servo):
    codec = _codec("absolute")
    with FakeRobotiqServer() as server, RobotiqGripper(*server.address).connect() as gripper:
        gripper.activate()
        driver = HandDriver(servo, HandSpec(codec, PERIOD), gripper, HandDriverConfig(0.1, 0.2))
        closed = torch.zeros(5, 7)
        closed[:, 6] = 1.0  # normalised max: fully closed
        driver.act(_obs(closed), observed_at=time.monotonic())
        moves = [line for line in server.lines if line.startswith("SET") and "POS" in line]
        assert moves and "POS 255" in moves[-1]
        driver.act(_obs(closed), observed_at=time.monotonic())  # the same command is not sent again
        assert len([line for line in server.lines if "POS" in line and "SET" in line]) == len(moves)

"""Chunk follower: ensembling weights, interpolation, limits, staleness, on simulated time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eyerl.hardware.arm import ArmBackend, FakeArm
from eyerl.hardware.follower import (
    ChunkFollower,
    ChunkFollowerConfig,
    ensemble_weights,
    interpolate_chunk,
    limit_motion,
)

DT = 1.0 / 30.0  # chunk step period
RATE = 500.0  # arm control rate, Hz


class SimClock:
    """A clock the test advances by hand (seconds)."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now


def ramp_chunk(offset: float = 0.0, slope: float = 0.1, length: int = 30) -> np.ndarray:
    """(length, 7): every joint = offset + slope * step; gripper 0.5."""
    chunk = np.zeros((length, 7))
    chunk[:, :6] = (offset + slope * np.arange(length))[:, None]
    chunk[:, 6] = 0.5
    return chunk


def make(config: ChunkFollowerConfig, clock: SimClock) -> tuple[ChunkFollower, FakeArm]:
    arm = FakeArm(rate_hz=RATE)
    arm.connect()
    return ChunkFollower(arm, config, clock=clock), arm


def test_ensemble_weights_hand_values() -> None:
    e = math.exp
    expected = np.array([1.0, e(-0.5), e(-1.0)]) / (1.0 + e(-0.5) + e(-1.0))
    assert ensemble_weights(3, 0.5) == pytest.approx(expected)
    assert ensemble_weights(3, 0.5, favour_newest=True) == pytest.approx(expected[::-1])
    assert ensemble_weights(4, 0.0) == pytest.approx([0.25] * 4)
    assert ensemble_weights(1, 3.0) == pytest.approx([1.0])


def test_interpolation_by_elapsed_time() -> None:
    chunk = ramp_chunk()

    def joint0(elapsed: float) -> float:
        value = interpolate_chunk(chunk, elapsed, DT)
        assert value is not None
        return float(value[0])

    assert joint0(0.0) == pytest.approx(0.0)
    assert joint0(0.5 * DT) == pytest.approx(0.05)
    assert joint0(2.25 * DT) == pytest.approx(0.225)
    # Past the second step it keeps going along the chunk (no saturation at step 1).
    assert joint0(10.5 * DT) == pytest.approx(1.05)
    assert joint0(29 * DT) == pytest.approx(2.9)
    assert joint0(-1.0) == pytest.approx(0.0)  # before the first step: hold it
    assert interpolate_chunk(chunk, 29.5 * DT, DT) is None  # the chunk is over


@pytest.mark.parametrize("favour_newest", [False, True])
def test_temporal_ensemble_hand_computed(favour_newest: bool) -> None:
    clock = SimClock()
    config = ChunkFollowerConfig(ensemble_decay=0.3, favour_newest=favour_newest)
    follower, _ = make(config, clock)
    t0 = clock.now
    follower.add_chunk(ramp_chunk(0.0), t0)  # oldest: at 2.5 steps -> 0.25
    follower.add_chunk(ramp_chunk(1.0), t0 + DT)  # newer: at 1.5 steps -> 1.15
    target = follower.target(t0 + 2.5 * DT)
    assert target is not None
    w_old, w_new = 1.0 / (1.0 + math.exp(-0.3)), math.exp(-0.3) / (1.0 + math.exp(-0.3))
    if favour_newest:
        w_old, w_new = w_new, w_old
    assert target[:6] == pytest.approx([w_old * 0.25 + w_new * 1.15] * 6)
    assert target[6] == pytest.approx(0.5)
    # Once the oldest chunk is over, only the newer one counts.
    late = follower.target(t0 + 29.5 * DT)
    assert late is not None
    assert late[0] == pytest.approx(1.0 + 0.1 * 28.5)


def test_limit_motion_hand_values() -> None:
    position, velocity = np.zeros(2), np.zeros(2)
    target = np.array([1.0, -1e-4])
    new_position, new_velocity = limit_motion(position, velocity, target, 0.01, 1.0, 4.0)
    # Joint 0: accel-limited to 4 * 0.01 = 0.04 rad/s. Joint 1: reaches its nearby target.
    assert new_velocity == pytest.approx([0.04, -0.01])
    assert new_position == pytest.approx([0.0004, -1e-4])
    fast = limit_motion(np.zeros(1), np.array([0.99]), np.array([5.0]), 0.01, 1.0, 4.0)
    assert fast[1] == pytest.approx([1.0])  # capped at max speed


def test_fake_arm_is_an_arm_backend() -> None:
    assert isinstance(FakeArm(), ArmBackend)


def test_adversarial_chunks_never_exceed_speed_or_acceleration() -> None:
    rng = np.random.default_rng(0)
    clock = SimClock()
    config = ChunkFollowerConfig(max_joint_speed=1.0, max_joint_accel=4.0)
    follower, arm = make(config, clock)
    next_chunk = clock.now
    for _ in range(int(4.0 * RATE)):  # 4 s of simulated time at 500 Hz
        if clock.now >= next_chunk:
            chunk = rng.uniform(-3.0, 3.0, size=(30, 7))  # a fresh random jump every chunk
            chunk[::2, :6] *= -1.0  # and zig-zag within it
            follower.add_chunk(chunk, clock.now)
            next_chunk += DT
        follower.step()
        clock.now += 1.0 / RATE
    assert len(arm.velocities) == int(4.0 * RATE)
    assert arm.max_speed <= config.max_joint_speed + 1e-9
    assert np.abs(arm.accelerations()).max() <= config.max_joint_accel + 1e-6
    assert arm.max_speed > 0.5 * config.max_joint_speed  # it did move, hard


def test_late_cycles_move_less_never_faster() -> None:
    rng = np.random.default_rng(1)
    clock = SimClock()
    config = ChunkFollowerConfig(max_joint_speed=1.0, max_joint_accel=4.0)
    follower, arm = make(config, clock)
    for _ in range(1000):
        follower.add_chunk(np.full((30, 7), 3.0), clock.now)  # far away: full speed wanted
        follower.step()
        clock.now += rng.uniform(0.2, 5.0) / RATE  # jittery loop, some cycles 2.5x late
    steps = np.abs(np.diff(np.array(arm.positions), axis=0))
    assert steps.max() <= config.max_joint_speed * config.control_period + 1e-12


def test_smooth_chunks_are_tracked() -> None:
    clock = SimClock()
    follower, arm = make(ChunkFollowerConfig(max_joint_speed=1.0, max_joint_accel=4.0), clock)
    goal = np.array([0.3, -0.2, 0.1, 0.0, 0.25, -0.3, 1.0])
    next_chunk = clock.now
    for _ in range(int(2.0 * RATE)):
        if clock.now >= next_chunk:
            follower.add_chunk(np.tile(goal, (30, 1)), clock.now)
            next_chunk += DT
        step = follower.step()
        clock.now += 1.0 / RATE
    assert arm.get_joints() == pytest.approx(goal[:6], abs=1e-3)
    assert step.gripper == pytest.approx(1.0)


def test_stale_chunk_stops_the_arm_and_fresh_one_resumes() -> None:
    clock = SimClock()
    config = ChunkFollowerConfig(stale_after=0.5)
    follower, arm = make(config, clock)
    assert follower.step().holding  # nothing yet: hold, nothing sent
    assert arm.events == []
    last_chunk = clock.now
    follower.add_chunk(ramp_chunk(0.0, slope=0.01), last_chunk)
    steps = []
    while clock.now < last_chunk + 0.8:
        steps.append(follower.step())
        clock.now += 1.0 / RATE
    moving = [s for s in steps if not s.holding]
    held = [s for s in steps if s.holding]
    assert moving and held
    assert max(s.time for s in moving) <= last_chunk + config.stale_after
    assert min(s.time for s in held) - last_chunk == pytest.approx(
        config.stale_after, abs=1.5 / RATE
    )
    assert arm.events.count("stop") == 1  # stopped once, at the transition
    assert arm.events[-1] == "stop"
    # A fresh chunk restarts from where the arm is, at rest.
    resume_from = arm.get_joints()
    follower.add_chunk(ramp_chunk(5.0), clock.now)
    first = follower.step()
    assert not first.holding
    assert first.joints == pytest.approx(resume_from)


def test_bad_chunks_are_refused() -> None:
    follower, _ = make(ChunkFollowerConfig(), SimClock())
    with pytest.raises(ValueError, match="chunk"):
        follower.add_chunk(np.zeros((30, 6)), 0.0)
    bad = ramp_chunk()
    bad[3, 2] = math.nan
    with pytest.raises(ValueError, match="finite"):
        follower.add_chunk(bad, 0.0)


def test_chunks_stamped_on_another_clock_are_refused() -> None:
    import time

    arm = FakeArm()
    arm.connect()
    follower = ChunkFollower(arm, ChunkFollowerConfig(), clock=time.monotonic)
    with pytest.raises(ValueError, match="follower's clock"):
        follower.add_chunk(ramp_chunk(), time.time())  # wall clock on a monotonic follower
    with pytest.raises(ValueError, match="follower's clock"):
        follower.add_chunk(ramp_chunk(), time.monotonic() + 60.0)
    follower.add_chunk(ramp_chunk(), time.monotonic() - 0.5)  # late, within the window: kept
    assert follower.target(time.monotonic()) is not None

"""Following the hand policy's action chunks on an arm, at the arm's control rate.

The policy emits, at up to 30 Hz, a chunk of K joint targets (K, 7): 6 UR joints in radians
plus the gripper in 0..1 (0 open, 1 closed), one step every ``step_period`` seconds starting at
the chunk's timestamp (the time of the observation it was computed from). At every control
cycle the follower:

1. interpolates each live chunk linearly at the elapsed time (a chunk is live until its last
   step has passed);
2. ensembles them as ACT does: weights exp(-m * i) with i = 0 the *oldest* live chunk, or, with
   ``favour_newest``, i = 0 the newest (the released EyeRobot code's variant);
3. limits joint speed and acceleration and sends the result with ``servo_joints``;
4. stops the arm (once) when the newest chunk is older than ``stale_after`` seconds, and
   restarts from the arm's measured joints when fresh chunks arrive.

Time comes from the injected ``clock`` (seconds), so tests run on simulated time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from jaxtyping import Float

from .arm import NUM_ARM_JOINTS, ArmBackend

__all__ = [
    "ChunkFollower",
    "ChunkFollowerConfig",
    "FollowerStep",
    "ensemble_weights",
    "interpolate_chunk",
    "limit_motion",
]

NUM_JOINTS = NUM_ARM_JOINTS + 1  # J: 6 arm joints + gripper


@dataclass(frozen=True)
class ChunkFollowerConfig:
    """How chunks are followed (seconds, radians).

    step_period: s between a chunk's steps (1/30 for a 30 Hz policy). ensemble_decay: m in
    exp(-m * i), >= 0. favour_newest: weight newer chunks more (the released code) instead of
    older ones (ACT). max_joint_speed: rad/s, per joint. max_joint_accel: rad/s^2, per joint.
    stale_after: s; a newest chunk older than this stops the arm. control_period: s, the arm's
    servo period (servoJ carries each target out over it); one cycle never moves a joint
    further than the limits allow in this time, so a late cycle moves less, never faster.
    max_chunks: live chunks kept at most. timestamp_window: s; a chunk stamped further than
    this from the follower's clock (either way) is refused, as it was stamped on another clock
    (``time.time()`` against ``time.monotonic()``) and would never go stale.
    """

    step_period: float = 1.0 / 30.0
    ensemble_decay: float = 0.01
    favour_newest: bool = False
    max_joint_speed: float = 1.0
    max_joint_accel: float = 4.0
    stale_after: float = 0.5
    control_period: float = 1.0 / 500.0
    max_chunks: int = 64
    timestamp_window: float = 10.0

    def __post_init__(self) -> None:
        positive = (
            "step_period",
            "max_joint_speed",
            "max_joint_accel",
            "stale_after",
            "control_period",
            "timestamp_window",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if self.ensemble_decay < 0:
            raise ValueError("ensemble_decay must be >= 0")
        if self.max_chunks < 1:
            raise ValueError("max_chunks must be >= 1")


def ensemble_weights(count: int, decay: float, *, favour_newest: bool = False) -> np.ndarray:
    """(count,) normalised weights over live chunks ordered oldest first.

    ACT: w_i = exp(-decay * i), i = 0 the oldest. ``favour_newest``: i = 0 the newest.
    """
    weights = np.exp(-decay * np.arange(count, dtype=np.float64))
    if favour_newest:
        weights = weights[::-1]
    return weights / weights.sum()


def interpolate_chunk(
    chunk: Float[np.ndarray, "K J"], elapsed: float, step_period: float
) -> Float[np.ndarray, " J"] | None:
    """The chunk's target ``elapsed`` s after its first step, linear between steps.

    Before the first step the first step is held; after the last step the chunk is over and
    ``None`` is returned.
    """
    last = chunk.shape[0] - 1
    position = max(0.0, elapsed / step_period)
    if position > last + 1e-9:  # tolerance for float timestamps landing on the last step
        return None
    if last == 0:
        return chunk[0].copy()
    index = min(int(position), last - 1)
    fraction = min(1.0, position - index)
    return (1.0 - fraction) * chunk[index] + fraction * chunk[index + 1]


def limit_motion(
    position: Float[np.ndarray, " N"],
    velocity: Float[np.ndarray, " N"],
    target: Float[np.ndarray, " N"],
    dt: float,
    max_speed: float,
    max_accel: float,
) -> tuple[Float[np.ndarray, " N"], Float[np.ndarray, " N"]]:
    """One control cycle of ``dt`` s toward ``target`` under speed and acceleration limits.

    The chosen speed is the fastest that still lets each joint brake to rest at the target,
    changed by at most ``max_accel * dt`` and capped at ``max_speed``. Returns the new
    (position rad, velocity rad/s).
    """
    if dt <= 0:
        return position.copy(), velocity.copy()
    error = target - position
    distance = np.abs(error)
    reach = np.minimum(distance / dt, np.sqrt(2.0 * max_accel * distance))
    desired = np.sign(error) * reach
    step = max_accel * dt
    new_velocity = np.clip(
        np.clip(desired, velocity - step, velocity + step), -max_speed, max_speed
    )
    return position + new_velocity * dt, new_velocity


@dataclass(frozen=True)
class FollowerStep:
    """What one control cycle did. time: s (clock). joints: the (6,) target sent, or None when
    holding. gripper: ensembled gripper command 0..1, or None when holding."""

    time: float
    joints: np.ndarray | None
    gripper: float | None
    holding: bool


class ChunkFollower:
    """Turns timestamped action chunks into rate-limited servo targets on an ``ArmBackend``."""

    def __init__(
        self,
        arm: ArmBackend,
        config: ChunkFollowerConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.arm = arm
        self.config = config or ChunkFollowerConfig()
        self.clock = clock
        self._chunks: list[tuple[float, np.ndarray]] = []  # (timestamp, (K, J)), oldest first
        self._position: np.ndarray | None = None  # last commanded joints; None while holding
        self._velocity = np.zeros(NUM_ARM_JOINTS)
        self._last_time = 0.0
        self.holding = True

    def add_chunk(self, chunk: Float[np.ndarray, "K J"], timestamp: float) -> None:
        """Queue a (K, 7) chunk whose first step is at ``timestamp`` (clock seconds)."""
        array = np.array(chunk, dtype=np.float64)
        if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != NUM_JOINTS:
            raise ValueError(f"a chunk is (K, {NUM_JOINTS}) joints + gripper, got {array.shape}")
        if not (np.all(np.isfinite(array)) and math.isfinite(timestamp)):
            raise ValueError("chunk and timestamp must be finite")
        now = self.clock()
        if abs(timestamp - now) > self.config.timestamp_window:
            raise ValueError(
                f"chunk timestamp {timestamp:.3f} s is {timestamp - now:+.1f} s from the "
                f"follower's clock ({now:.3f} s): stamp chunks with the follower's clock "
                "(time.monotonic() by default)"
            )
        array[:, NUM_ARM_JOINTS] = np.clip(array[:, NUM_ARM_JOINTS], 0.0, 1.0)
        self._chunks.append((timestamp, array))
        self._chunks.sort(key=lambda item: item[0])
        del self._chunks[: -self.config.max_chunks]

    def target(self, now: float) -> Float[np.ndarray, " J"] | None:
        """The ensembled (7,) target at clock time ``now`` (no limits), or None if no chunk is
        live. Chunks that are over are forgotten."""
        period = self.config.step_period
        live = [
            (timestamp, chunk)
            for timestamp, chunk in self._chunks
            if now - timestamp <= (chunk.shape[0] - 1) * period + 1e-9
        ]
        self._chunks = live
        if not live:
            return None
        targets = np.zeros((len(live), NUM_JOINTS))
        for row, (timestamp, chunk) in enumerate(live):
            value = interpolate_chunk(chunk, now - timestamp, period)
            targets[row] = chunk[-1] if value is None else value
        weights = ensemble_weights(
            len(live), self.config.ensemble_decay, favour_newest=self.config.favour_newest
        )
        return weights @ targets

    def is_stale(self, now: float) -> bool:
        """True when there is no chunk or the newest is older than ``stale_after``."""
        return not self._chunks or now - self._chunks[-1][0] > self.config.stale_after

    def step(self) -> FollowerStep:
        """One control cycle at ``clock()``: send a limited target, or stop and hold."""
        now = self.clock()
        target = None if self.is_stale(now) else self.target(now)
        if target is None:
            if not self.holding:
                self.arm.stop()
                self.holding = True
            self._position = None
            return FollowerStep(now, None, None, holding=True)
        if self._position is None:  # (re)start from where the arm really is, at rest
            self._position = np.asarray(self.arm.get_joints(), dtype=np.float64)
            self._velocity = np.zeros(NUM_ARM_JOINTS)
            self._last_time = now
        dt = min(max(0.0, now - self._last_time), self.config.control_period)
        self._position, self._velocity = limit_motion(
            self._position,
            self._velocity,
            target[:NUM_ARM_JOINTS],
            dt,
            self.config.max_joint_speed,
            self.config.max_joint_accel,
        )
        self._last_time = now
        self.arm.servo_joints(self._position)
        self.holding = False
        gripper = float(target[NUM_ARM_JOINTS])
        return FollowerStep(now, self._position.copy(), gripper, holding=False)

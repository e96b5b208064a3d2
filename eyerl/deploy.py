"""The hand on a real (or fake) arm: hand chunks -> joint targets -> the arm's servo loop.

Per policy step, :class:`HandDriver` takes the hand's normalised chunk (K, 7) computed from the
step's observation, decodes it with the run's :class:`~eyerl.train.loading.HandSpec` around the
arm's measured state (6 joints in rad + gripper closure 0..1), clamps every joint to the
demonstrated range widened by ``workspace_margin`` (a hand can ask for any value in [-1, 1];
the arm only goes where the demos went), and queues it on the
:class:`~eyerl.hardware.ServoLoop`, which ensembles, interpolates and rate-limits it at the
arm's control rate and stops the arm once chunks go stale. While the eye is paused ("paused"
True) no chunk is sent, so the arm holds. The gripper, if any, follows the ensembled gripper
channel (at the new chunk's first step) whenever it changes by more than
``gripper_deadband``.

The same driver also supplies the env's "proprio": the measured state, normalised like the
demos' (:meth:`HandDriver.proprio`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from jaxtyping import Float
from tensordict import TensorDictBase

from eyerl.hardware import ServoLoop
from eyerl.hardware.arm import NUM_ARM_JOINTS
from eyerl.train.loading import HandSpec


class Gripper(Protocol):
    """What the driver needs of a gripper (e.g. :class:`eyerl.hardware.RobotiqGripper`)."""

    def move_fraction(self, closure: float) -> None: ...

    def position(self) -> int: ...


@dataclass(frozen=True)
class HandDriverConfig:
    """Args:
    workspace_margin: rad added on each side of the demonstrated joint range before clamping.
    gripper_deadband: smallest change of the gripper command (0..1) that is sent.
    """

    workspace_margin: float = 0.1
    gripper_deadband: float = 0.05

    def __post_init__(self) -> None:
        if self.workspace_margin < 0 or not 0 <= self.gripper_deadband <= 1:
            raise ValueError(
                f"HandDriverConfig: need margin >= 0 and deadband in [0, 1], got {self}"
            )


class HandDriver:
    """Feeds one arm (batch size 1) with a hand's chunks.

    Args:
        servo: the arm's running servo loop (its follower's ``step_period`` must be the spec's).
        spec: the hand's codec and chunk period.
        gripper: optional gripper; without one the gripper state reads as open (0).
        config: :class:`HandDriverConfig`.
    """

    def __init__(
        self,
        servo: ServoLoop,
        spec: HandSpec,
        gripper: Gripper | None = None,
        config: HandDriverConfig | None = None,
    ):
        period = servo.follower.config.step_period
        if abs(period - spec.step_period) > 1e-9:
            raise ValueError(
                f"HandDriver: the follower's step_period ({period} s) must be the hand's chunk "
                f"period ({spec.step_period} s)"
            )
        self.servo, self.spec, self.gripper = servo, spec, gripper
        self.config = config or HandDriverConfig()
        absolute = spec.codec.stats.absolute
        margin = np.full(NUM_ARM_JOINTS, self.config.workspace_margin)
        self.lower = np.asarray(absolute.min[:NUM_ARM_JOINTS]) - margin
        self.upper = np.asarray(absolute.max[:NUM_ARM_JOINTS]) + margin
        self.chunks_sent = 0
        self._gripper_sent: float | None = None

    def state(self) -> Float[np.ndarray, " 7"]:
        """Measured arm state: 6 joints (rad) and the gripper closure (0 open .. 1 closed)."""
        joints = self.servo.joints()
        closure = 0.0 if self.gripper is None else self.gripper.position() / 255.0
        return np.concatenate([joints, [closure]])

    def proprio(self) -> Float[np.ndarray, " 7"]:
        """The state normalised as the demos' "proprio" (the hand's input)."""
        state = torch.as_tensor(self.state(), dtype=torch.float64)
        return self.spec.codec.normalize_state(state).float().numpy()

    def joint_chunk(
        self, chunk: Float[torch.Tensor, "K 7"], state: Float[np.ndarray, " 7"]
    ) -> Float[np.ndarray, "K 7"]:
        """A normalised chunk -> absolute joint targets (rad; gripper 0..1), clamped to the
        demonstrated workspace."""
        joints = self.spec.codec.decode(
            chunk.detach().to(torch.float64).cpu(), torch.as_tensor(state, dtype=torch.float64)
        ).numpy()
        joints[:, :NUM_ARM_JOINTS] = np.clip(joints[:, :NUM_ARM_JOINTS], self.lower, self.upper)
        joints[:, NUM_ARM_JOINTS] = np.clip(joints[:, NUM_ARM_JOINTS], 0.0, 1.0)
        return joints

    def act(self, td: TensorDictBase, observed_at: float) -> Float[np.ndarray, "K 7"] | None:
        """Queue the chunk in ``td["hand_chunk"]`` (1, K, 7), computed from an observation taken
        at clock time ``observed_at``; returns the joint chunk sent, or None while paused."""
        if bool(td["paused"].reshape(-1)[0]):
            return None
        joints = self.joint_chunk(
            td["hand_chunk"].reshape(-1, td["hand_chunk"].shape[-1]), self.state()
        )
        # Row k of a chunk is the state k + 1 frames after the observation.
        first = observed_at + self.spec.step_period
        self.servo.add_chunk(joints, first)
        self.chunks_sent += 1
        self._follow_gripper(first)
        return joints

    def _follow_gripper(self, now: float) -> None:
        """Send the ensembled gripper command at ``now`` when it moved past the deadband."""
        target = self.servo.target(now)
        if self.gripper is None or target is None:
            return
        closure = float(target[NUM_ARM_JOINTS])
        last = self._gripper_sent
        if last is None or abs(closure - last) > self.config.gripper_deadband:
            self.gripper.move_fraction(closure)
            self._gripper_sent = closure

"""The real-robot environment: EyeGym's specs and keys, backed by a gimbal, a camera and an arm.

Swap it in for EyeGym to deploy a policy unchanged. Every component has a fake with the same
interface (simulated motors on a virtual CAN bus, a camera that renders from a panorama, a
fake arm), so the env runs and is tested with no robot attached.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from eyerl.hardware.camera import FrameSource
from eyerl.hardware.eye_controller import EyeController, EyeControllerConfig, VelocityGimbal
from eyerl.render import FovealPyramid, gaze_direction, pyramid_from_frame

from .actions import ACTION_SETS, EyeActionSet
from .specs import eye_specs


@dataclass(frozen=True)
class RealEnvConfig:
    """Args:
    pyramid: must match the camera's model (its crops are cut from real frames).
    action_set: the eye's discrete moves (the policy's).
    controller: eye velocity control and smoothing.
    episode_steps: steps before the env reports truncation.
    pace: sleep so each step lasts ``controller.step_period`` (off for fakes in tests).
    """

    pyramid: FovealPyramid = field(default_factory=FovealPyramid)
    action_set: EyeActionSet = ACTION_SETS["paper"]
    controller: EyeControllerConfig = field(default_factory=EyeControllerConfig)
    episode_steps: int = 130
    pace: bool = True


class RealEyeRobotEnv(EnvBase):
    """One real eye (batch size 1) behind EyeGym's specs.

    Args:
        gimbal: the eye's gimbal (or a fake with the same methods).
        camera: a frame source whose frames match ``config.pyramid.camera``'s size.
        config: :class:`RealEnvConfig`.
        proprio: optional callable returning the arm's normalised state (7,) (zeros if None).
        target_view: optional (3, R, R) image of what to look for.
    """

    def __init__(
        self,
        gimbal: VelocityGimbal,
        camera: FrameSource,
        config: RealEnvConfig | None = None,
        *,
        proprio: Callable[[], np.ndarray] | None = None,
        target_view: torch.Tensor | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        super().__init__(batch_size=torch.Size([1]), device="cpu")
        self.config = cfg = config or RealEnvConfig()
        self.gimbal, self.camera = gimbal, camera
        self.controller = EyeController(gimbal, cfg.controller, clock=clock)
        self.proprio_fn = proprio
        r = cfg.pyramid.resolution
        self.target_view = torch.zeros(3, r, r) if target_view is None else target_view.float()
        if self.target_view.shape != (3, r, r):
            raise ValueError(
                f"target_view: expected (3, {r}, {r}), got {tuple(self.target_view.shape)}"
            )
        self.deltas = cfg.action_set.deltas(dtype=torch.float64)
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = eye_specs(
            self.batch_size, cfg.pyramid, cfg.action_set.n, self.device
        )
        self.clock = clock
        self._step_count = 0
        self._last_tick = clock()

    def _observe(self, done: bool) -> TensorDict:
        frame, _ = self.camera.read()
        pyramid = pyramid_from_frame(frame, self.config.pyramid)
        az, el = self.gimbal.read_angles()
        angles = torch.tensor([[az, el]], dtype=torch.float64)
        proprio = (
            torch.zeros(1, 7)
            if self.proprio_fn is None
            else torch.as_tensor(self.proprio_fn(), dtype=torch.float32).reshape(1, 7)
        )
        flag = torch.tensor([[done]])
        return TensorDict(
            {
                "pyramid": pyramid.unsqueeze(0).clamp(0, 1),
                "gaze": gaze_direction(angles[:, 0], angles[:, 1]).float(),
                "gaze_angles": angles.float(),
                "proprio": proprio,
                "target_view": self.target_view.unsqueeze(0),
                "target_direction": torch.tensor([[1.0, 0.0, 0.0]]),  # unknown on the robot
                "target_radius": torch.zeros(1, 1),
                "paused": torch.tensor([[not self.controller.hand_enabled()]]),
                "eye_valid": torch.ones(1, 1, dtype=torch.bool),
                "target_found": torch.zeros(1, 1, dtype=torch.bool),  # no known target here
                "done": flag,
                "terminated": torch.zeros(1, 1, dtype=torch.bool),
                "truncated": flag.clone(),
            },
            batch_size=self.batch_size,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.controller.reset()
        self._step_count = 0
        self._last_tick = self.clock()
        return self._observe(False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        delta = self.deltas[int(tensordict["action"].reshape(-1)[0])]
        self.controller.act(float(delta[0]), float(delta[1]))
        if self.config.pace:
            wait = self._last_tick + self.config.controller.step_period - self.clock()
            if wait > 0:
                time.sleep(wait)
        self._last_tick = self.clock()
        self._step_count += 1
        out = self._observe(self._step_count >= self.config.episode_steps)
        out["reward"] = torch.zeros(1, 1)
        return out

    def _set_seed(self, seed: int | None) -> None:
        pass  # the world chooses

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Stop the eye's motors (the gimbal and camera are closed by their owner)."""
        self.controller.stop()
        super().close(raise_if_closed=raise_if_closed)

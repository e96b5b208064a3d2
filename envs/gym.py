"""A gymnasium view of EyeGym (one environment, numpy observations) for users outside TorchRL.

import gymnasium, eyerl.envs
env = gymnasium.make("eyerl/EyeGym-v0", panoramas=["pano.jpg"], task="scene_search")
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from .factory import make_search_env

OBSERVATION_KEYS = ("pyramid", "gaze", "gaze_angles", "proprio", "target_view")


class EyeGymEnv(gymnasium.Env):
    """Single-environment gymnasium wrapper; keyword arguments go to ``make_search_env``."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it an instance attribute)

    def __init__(self, **kwargs: Any):
        kwargs.setdefault("batch_size", 1)
        if kwargs["batch_size"] != 1:
            raise ValueError("EyeGymEnv is a single environment: batch_size must be 1")
        self._env = make_search_env(**kwargs)
        spec = self._env.observation_spec
        cfg = self._env.base_env.config
        nl, r = cfg.pyramid.levels, cfg.pyramid.resolution
        box = lambda lo, hi, shape: spaces.Box(lo, hi, shape=shape, dtype=np.float32)  # noqa: E731
        self.observation_space = spaces.Dict(
            {
                "pyramid": box(0.0, 1.0, (nl, 3, r, r)),
                "gaze": box(-1.0, 1.0, (3,)),
                "gaze_angles": spaces.Box(
                    np.array([-math.pi, -math.pi / 2], np.float32),
                    np.array([math.pi, math.pi / 2], np.float32),
                    dtype=np.float32,
                ),
                "proprio": box(-1.0, 1.0, (7,)),
                "target_view": box(0.0, 1.0, (3, r, r)),
            }
        )
        assert set(OBSERVATION_KEYS) <= set(spec.keys())
        self.action_space = spaces.Discrete(cfg.dynamics.action_set.n)
        self._td = None

    def _obs(self, td) -> dict[str, np.ndarray]:
        return {k: td[k][0].detach().cpu().numpy().astype(np.float32) for k in OBSERVATION_KEYS}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        return self._obs(self._td), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td.clone(False)
        td["action"] = torch.as_tensor([int(action)], device=self._env.device)
        out = self._env.step(td)["next"]
        self._td = out
        reward = float(out["reward"][0, 0])
        return (
            self._obs(out),
            reward,
            bool(out["terminated"][0, 0]),
            bool(out["truncated"][0, 0]),
            {},
        )

    def close(self) -> None:
        self._env.close()


def register() -> None:
    """Register "eyerl/EyeGym-v0" with gymnasium (idempotent)."""
    if "eyerl/EyeGym-v0" not in gymnasium.registry:
        gymnasium.register(id="eyerl/EyeGym-v0", entry_point="eyerl.envs.gym:EyeGymEnv")

"""gymnasium views of EyeGym, for users and RL libraries outside TorchRL.

    import gymnasium, eyerl.envs
    env = gymnasium.make("eyerl/EyeGym-v0", panoramas=["pano.jpg"], task="scene_search")
    envs = gymnasium.make_vec("eyerl/EyeGym-v0", num_envs=16, panoramas=["pano.jpg"])

Keyword arguments go to :func:`eyerl.envs.make_search_env` (e.g. ``episode_steps``, ``pyramid``,
``action_set``, ``reward``), plus ``image_format``.

Observations are a ``Dict``; images follow gymnasium's convention by default
(``image_format="uint8_hwc"``):

- ``pyramid`` (L, R, R, 3) uint8: the foveal pyramid, level 0 the fovea (R = its resolution);
- ``target_view`` (R, R, 3) uint8: the target's view (zeros in scene search without one);
- ``gaze`` (3,) float32 unit vector, ``gaze_angles`` (2,) float32 (azimuth, elevation) rad,
  ``proprio`` (7,) float32.

``image_format="float_chw"`` gives EyeGym's own float32 images in [0, 1], channels first:
``pyramid`` (L, 3, R, R), ``target_view`` (3, R, R). The action is ``Discrete(n)``, an index
into the eye's action set (``eyerl.envs.ACTION_SETS``).

Batching. EyeGym is natively batched: one EyeGym of ``batch_size`` B renders all B views in one
sampler call. ``gymnasium.make_vec`` builds, by ``vectorization_mode``:

- ``"vector_entry_point"`` (the default for this id): :class:`EyeGymVectorEnv`, one EyeGym
  with B = ``num_envs``: one batched render, reset and step per call, no per-env loop;
- ``"sync"`` / ``"async"``: gymnasium's Sync/AsyncVectorEnv over ``num_envs`` separate
  :class:`EyeGymEnv` (each an EyeGym with B = 1): a render per env and step.

Both reset finished envs within the step (gymnasium's ``SAME_STEP`` autoreset for the native
one; the obs returned for a finished env is its next episode's first, the last one is in
``info["final_obs"]``), and return the same per-env observations.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDictBase

from .factory import make_search_env

ImageFormat = Literal["uint8_hwc", "float_chw"]
OBSERVATION_KEYS = ("pyramid", "gaze", "gaze_angles", "proprio", "target_view")
IMAGE_KEYS = ("pyramid", "target_view")
ENV_ID = "eyerl/EyeGym-v0"


def observation_space(levels: int, resolution: int, image_format: ImageFormat) -> spaces.Dict:
    """The single-env observation space (module docstring)."""
    r = resolution
    pyramid: spaces.Box
    target: spaces.Box
    if image_format == "uint8_hwc":
        pyramid = spaces.Box(0, 255, shape=(levels, r, r, 3), dtype=np.uint8)
        target = spaces.Box(0, 255, shape=(r, r, 3), dtype=np.uint8)
    elif image_format == "float_chw":
        pyramid = spaces.Box(0.0, 1.0, shape=(levels, 3, r, r), dtype=np.float32)
        target = spaces.Box(0.0, 1.0, shape=(3, r, r), dtype=np.float32)
    else:
        raise ValueError(f"image_format: {image_format!r} is not 'uint8_hwc' or 'float_chw'")
    return spaces.Dict(
        {
            "pyramid": pyramid,
            "gaze": spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32),
            "gaze_angles": spaces.Box(
                np.array([-math.pi, -math.pi / 2], np.float32),
                np.array([math.pi, math.pi / 2], np.float32),
                dtype=np.float32,
            ),
            "proprio": spaces.Box(-1.0, 1.0, shape=(7,), dtype=np.float32),
            "target_view": target,
        }
    )


def to_numpy(td: TensorDictBase, image_format: ImageFormat) -> dict[str, np.ndarray]:
    """A batched EyeGym TensorDict's observations as (B, ...) numpy arrays in ``image_format``."""
    out = {}
    for k in OBSERVATION_KEYS:
        x = td[k].detach()
        if k in IMAGE_KEYS and image_format == "uint8_hwc":
            x = (x.clamp(0, 1) * 255 + 0.5).to(torch.uint8).movedim(-3, -1)
        out[k] = x.cpu().numpy() if x.dtype == torch.uint8 else x.cpu().numpy().astype(np.float32)
    return out


def _pyramid_shape(env) -> tuple[int, int]:
    p = env.base_env.config.pyramid
    return p.levels, p.resolution


class EyeGymEnv(gymnasium.Env):
    """One EyeGym (B = 1) as a gymnasium env; keyword arguments go to ``make_search_env``.

    Args:
        image_format: "uint8_hwc" (default) or "float_chw" (module docstring).
        render_mode: None or "rgb_array" (``render()`` gives the widest pyramid level,
            (R, R, 3) uint8).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}  # noqa: RUF012 (gymnasium's)

    def __init__(
        self,
        *,
        image_format: ImageFormat = "uint8_hwc",
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        kwargs.setdefault("batch_size", 1)
        if kwargs["batch_size"] != 1:
            raise ValueError(
                "EyeGymEnv is a single environment: batch_size must be 1 (use "
                "gymnasium.make_vec for a batch)"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: {render_mode!r} is not None or 'rgb_array'")
        self._env = make_search_env(**kwargs)
        self.image_format: ImageFormat = image_format
        self.render_mode = render_mode
        self.observation_space = observation_space(*_pyramid_shape(self._env), image_format)
        self.action_space = spaces.Discrete(self._env.base_env.config.dynamics.action_set.n)
        self._td: TensorDictBase | None = None

    def _obs(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in to_numpy(td, self.image_format).items()}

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
        return (
            self._obs(out),
            float(out["reward"][0, 0]),
            bool(out["terminated"][0, 0]),
            bool(out["truncated"][0, 0]),
            {},
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._td is None:
            return None
        return to_numpy(self._td, "uint8_hwc")["pyramid"][0, -1]

    def close(self) -> None:
        self._env.close()


class EyeGymVectorEnv(VectorEnv):
    """``num_envs`` environments as one batched EyeGym (module docstring); keyword arguments go
    to ``make_search_env``. Autoreset: ``SAME_STEP``."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}  # noqa: RUF012

    def __init__(self, num_envs: int, *, image_format: ImageFormat = "uint8_hwc", **kwargs: Any):
        kwargs.pop("batch_size", None)
        kwargs.pop("max_episode_steps", None)  # EyeGym's episode_steps sets the length
        self._env = make_search_env(batch_size=num_envs, **kwargs)
        self.num_envs = num_envs
        self.image_format: ImageFormat = image_format
        self.single_observation_space = observation_space(*_pyramid_shape(self._env), image_format)
        self.single_action_space = spaces.Discrete(self._env.base_env.config.dynamics.action_set.n)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._td: TensorDictBase | None = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if isinstance(seed, list):  # one seed seeds the batch's generator
            seed = seed[0]
        super().reset(seed=seed)
        if seed is not None:
            self._env.set_seed(seed)
        self._td = self._env.reset()
        return to_numpy(self._td, self.image_format), {}

    def step(self, actions):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td
        td["action"] = torch.as_tensor(
            np.asarray(actions), dtype=torch.long, device=self._env.device
        )
        stepped, root = self._env.step_and_maybe_reset(td)
        nxt = stepped["next"]
        terminated = nxt["terminated"][:, 0].cpu().numpy()
        truncated = nxt["truncated"][:, 0].cpu().numpy()
        infos: dict[str, Any] = {}
        done = terminated | truncated
        if done.any():
            final = to_numpy(nxt, self.image_format)
            infos["final_obs"] = np.full(self.num_envs, None, dtype=object)
            for i in np.nonzero(done)[0]:
                infos["final_obs"][i] = {k: v[i] for k, v in final.items()}
            infos["_final_obs"] = done
        self._td = root
        reward = nxt["reward"][:, 0].cpu().numpy().astype(np.float32)
        return to_numpy(root, self.image_format), reward, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self._env.close()


def register() -> None:
    """Register "eyerl/EyeGym-v0" with gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="eyerl.envs.gym:EyeGymEnv",
            vector_entry_point="eyerl.envs.gym:EyeGymVectorEnv",
        )

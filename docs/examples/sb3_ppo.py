"""Train stable-baselines3 PPO on EyeGym through gymnasium (scene search on a real panorama).

Usage:
    pip install stable-baselines3          # in eyerl's dev extra
    python docs/examples/sb3_ppo.py --total-timesteps 4096 --out runs/sb3_ppo

The eye sees a small foveal pyramid (2 levels of 64 px) and is paid by the truncated-distance
reward for looking at the target view. EyeGym's images are uint8 HWC, gymnasium's convention;
a small wrapper splits the pyramid into one image per level, so that stable-baselines3's
MultiInputPolicy gives each level (and the target view) its own CNN. sb3 vectorises with its own DummyVecEnv over single envs (a Python loop);
EyeGym's native batch (``gymnasium.make_vec``, see docs/gymnasium.md) serves libraries that
take gymnasium vector envs. Prints the mean episode return of the untrained and the trained
policy (``--eval-episodes`` each, deterministic actions) and saves the model to OUT/ppo.zip.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import torch
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import eyerl.envs  # noqa: F401 (registers eyerl/EyeGym-v0)
from eyerl.data import assets_dir
from eyerl.render import FovealPyramid


@dataclass(frozen=True)
class Config:
    total_timesteps: int = 4096
    """Environment steps to train for."""
    n_envs: int = 4
    """Environments sb3 steps side by side."""
    n_steps: int = 128
    """Steps per environment per PPO rollout."""
    episode_steps: int = 32
    """Eye steps per episode."""
    panorama: Path = assets_dir() / "jordan_pond_4096x2048.jpg"
    """The scene searched."""
    eval_episodes: int = 10
    """Episodes the policy is evaluated on before and after training."""
    seed: int = 0
    out: Path = Path("runs/sb3_ppo")
    """Where the trained model is saved (OUT/ppo.zip)."""


def env_kwargs(cfg: Config) -> dict:
    """Options of eyerl/EyeGym-v0: a small pyramid (2 levels of 64 px) on a 1024-px panorama."""
    return {
        "panoramas": [cfg.panorama],
        "task": "scene_search",
        "panorama_width": 1024,
        "pyramid": FovealPyramid(levels=2, resolution=64, fovea_px=480.0),
        "episode_steps": cfg.episode_steps,
    }


class PyramidLevels(gymnasium.ObservationWrapper):
    """Replaces "pyramid" (L, R, R, 3) with one (R, R, 3) uint8 image per level ("level0" is
    the fovea): sb3 treats 3-D uint8 boxes as images."""

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, gymnasium.spaces.Dict)
        levels, r = space["pyramid"].shape[:2]
        image = gymnasium.spaces.Box(0, 255, shape=(r, r, 3), dtype=np.uint8)
        others = {k: v for k, v in space.spaces.items() if k != "pyramid"}
        self.observation_space = gymnasium.spaces.Dict(
            {**others, **{f"level{i}": image for i in range(levels)}}
        )

    def observation(self, obs: dict) -> dict:
        out = {k: v for k, v in obs.items() if k != "pyramid"}
        out.update({f"level{i}": level for i, level in enumerate(obs["pyramid"])})
        return out


def make_env(cfg: Config) -> gymnasium.Env:
    return PyramidLevels(gymnasium.make("eyerl/EyeGym-v0", **env_kwargs(cfg)))


def make_model(cfg: Config, envs) -> PPO:
    """PPO with a MultiInputPolicy (a CNN per image, an MLP over the rest) on ``envs``."""
    return PPO(
        "MultiInputPolicy", envs, n_steps=cfg.n_steps, batch_size=64, n_epochs=4,
        learning_rate=3e-4, ent_coef=0.01, seed=cfg.seed, device="cpu", verbose=0,
    )  # fmt: skip


def main(cfg: Config) -> tuple[float, float]:
    """Train; returns the mean episode return before and after training."""
    torch.set_num_threads(1)
    envs = make_vec_env(lambda: make_env(cfg), n_envs=cfg.n_envs, seed=cfg.seed)
    model = make_model(cfg, envs)
    test_env = Monitor(make_env(cfg))
    n = cfg.eval_episodes
    before, _ = evaluate_policy(model, test_env, n_eval_episodes=n, deterministic=True)
    model.learn(total_timesteps=cfg.total_timesteps)
    after, _ = evaluate_policy(model, test_env, n_eval_episodes=n, deterministic=True)
    cfg.out.mkdir(parents=True, exist_ok=True)
    model.save(cfg.out / "ppo.zip")
    print(
        f"mean episode return: untrained {before:.3f}, after {model.num_timesteps} steps {after:.3f}"
    )
    envs.close()
    test_env.close()
    return float(np.asarray(before)), float(np.asarray(after))


if __name__ == "__main__":
    main(tyro.cli(Config))

"""PPO update speed: the eye's shared trunk run once per minibatch vs once per head.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/ppo_update.py               # cpu-demo scene search
    python benchmarks/ppo_update.py --repeats 5 --batch-size 8

Collects one batch of scene search with the cpu-demo FoRT (backbone features cached by the env,
as in training), then times ``PPOLearner.update`` on it with the plain learner (ClipPPOLoss's
actor and critic are whole operators, so each runs FoRT's trunk) and with
``PPOLearner.shared`` (one trunk pass per minibatch feeds both heads), alternating the two so
load drifts hit both alike. Prints a Markdown table (median seconds per update, frames/s) and
the speed-up.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import torch
import tyro
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data import assets_dir
from eyerl.envs import make_search_env
from eyerl.models import PRESETS, make_eye_operator
from eyerl.train import PPOConfig, PPOLearner
from eyerl.train.features import PyramidFeatures


@dataclass(frozen=True)
class Config:
    repeats: int = 3
    """Timed updates per learner (median reported)."""
    batch_size: int = 8
    episode_steps: int = 100
    epochs: int = 1
    minibatch_episodes: int = 4
    threads: int = 1


def main(cfg: Config) -> dict[str, float]:
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(0)
    fort = PRESETS["cpu-demo"].setup()
    env = make_search_env(
        [assets_dir() / "jordan_pond_4096x2048.jpg"], batch_size=cfg.batch_size,
        pyramid=fort.config.pyramid, episode_steps=cfg.episode_steps, panorama_width=1024,
    )  # fmt: skip
    bb = fort.backbone
    env.append_transform(PyramidFeatures(bb, bb.grid * bb.grid, bb.channels))
    eye = make_eye_operator(fort, precomputed_features=True)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = env.rollout(cfg.episode_steps, eye.get_policy_operator(), break_when_any_done=False)
    ppo = PPOConfig(epochs=cfg.epochs, minibatch_episodes=cfg.minibatch_episodes, lr=1e-5)
    learners = {
        "one trunk pass per head (plain)": PPOLearner(
            eye.get_policy_operator(), eye.get_value_operator(), ppo, 100
        ),
        "one trunk pass per minibatch (shared)": PPOLearner.shared(eye, ppo, 100),
    }
    times: dict[str, list[float]] = {name: [] for name in learners}
    for _ in range(cfg.repeats):
        for name, learner in learners.items():
            t0 = time.perf_counter()
            learner.update(batch.clone())
            times[name].append(time.perf_counter() - t0)
    frames = batch.numel()
    print(f"PPO update of {frames} frames, {cfg.epochs} epoch(s), {cfg.threads} thread(s)\n")
    print("| learner | s / update | frames / s |\n|---|---:|---:|")
    medians = {name: statistics.median(t) for name, t in times.items()}
    for name, s in medians.items():
        print(f"| {name} | {s:.2f} | {frames / s:.0f} |")
    plain, shared = medians.values()
    print(f"\nshared / plain speed: {plain / shared:.2f}x")
    return medians


if __name__ == "__main__":
    main(tyro.cli(Config))

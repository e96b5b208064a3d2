"""Scene search (the paper's appendix): PPO teaches the eye to find a target view.

Each episode shows the eye a random view of the same panorama (10-65 deg FOV) as its target;
the truncated-distance reward pays for bringing it into the centre of the eye's view. The same
loop trains object search (``--task object_search``; recipes/avp_pretrain.py holds its presets).

Usage:
    python recipes/scene_search.py --preset smoke --out runs/smoke
    python recipes/scene_search.py --preset cpu-demo --out runs/demo
    python recipes/scene_search.py --preset cpu-demo --out runs/demo --resume   # continue exactly

Writes RUN_DIR/checkpoints/ (rotated; models, optimiser, schedule, collector and RNG state),
RUN_DIR/log/ (CSV; TensorBoard or W&B with --logger), RUN_DIR/config.json and
RUN_DIR/rollout.mp4 (the trained eye's view next to the panorama with its gaze path).
Evaluate with recipes/evaluate.py; recipes/demo.py chains both (``make demo``).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch
from torchrl.collectors import Collector
from tqdm import tqdm

from eyerl.data import assets_dir
from eyerl.envs import make_search_env
from eyerl.errors import run_cli
from eyerl.eval.video import write_search_rollout
from eyerl.models import PRESETS as MODELS
from eyerl.models import make_eye_operator
from eyerl.train import GeneratorState, PPOConfig, PPOLearner, make_checkpoint
from eyerl.train.checkpoint import Progress, latest, resume_checkpoint, rotation, save_checkpoint
from eyerl.train.cli import preset_cli
from eyerl.train.features import PyramidFeatures
from eyerl.train.logging import LoggerKind, make_logger
from eyerl.train.preflight import (
    check_device,
    check_inputs,
    check_positive,
    check_weights,
    with_backbone_weights,
)
from eyerl.train.rundir import owns_run_dir, write_run_config

TRAIN = (
    "jordan_pond_4096x2048.jpg",
    "venice_sunset_1024x512.hdr",
    "pedestrian_overpass_1024x512.hdr",
)
HELD_OUT = ("earth_blue_marble_1024x512.jpg", "world_map_800x400.png")


@dataclass(frozen=True)
class SearchConfig:
    """A scene-search run. Presets below; any field can be overridden on the command line."""

    out: Path = Path("runs/scene_search")
    """Run directory."""
    task: Literal["scene_search", "object_search"] = "scene_search"
    """Scene search (target = a random view) or object search (AVP: named or pasted objects)."""
    reward: Literal["truncated_distance", "angle"] = "truncated_distance"
    """The paper's truncated distance, or the released code's clamp(1 - angle / 50 deg)."""
    model: Literal["tiny", "cpu-demo", "paper", "release", "no-fovea"] = "cpu-demo"
    """FoRT preset (its pyramid is the env's)."""
    panoramas: tuple[Path, ...] = tuple(assets_dir() / n for n in TRAIN)
    """Training panoramas (the defaults hold out earth_blue_marble and world_map)."""
    batch_size: int = 16
    episode_steps: int = 100
    iterations: int = 20
    panorama_width: int = 1024
    action_set: Literal["paper", "release"] = "paper"
    target_offset_deg: tuple[float, float] | None = None
    """None (paper): targets anywhere. (a, e): within +-a deg azimuth, +-e deg elevation of the gaze."""
    retarget_steps: int = 0
    """0 (paper): one target per episode; N: a new target every N steps (the evaluation's protocol)."""
    lattice: bool = True
    """Start gazes on the action lattice, so views repeat and cached features hit."""
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(epochs=4, minibatch_episodes=4, lr=3e-4)
    )
    checkpoint_every: int = 5
    resume: bool = False
    """Continue from the run directory's latest intact checkpoint."""
    overwrite: bool = False
    """Replace the run already in --out (without it, and without --resume, it is refused)."""
    backbone_weights: Path | None = None
    """Local checkpoint of a pretrained backbone (paper/release: DINO); default: its env var."""
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    """Torch CPU threads (0: torch's default). On a CPU shared with other jobs, 1 avoids OpenMP
    oversubscription, which slows this small model several-fold."""
    logger: LoggerKind = "csv"
    """CSV by default; "tensorboard" and "wandb" need the logging extra (pip install 'eyerl[logging]')."""
    video: bool = True
    """Write RUN_DIR/rollout.mp4 (the trained eye on a training panorama) at the end."""


_BASE = SearchConfig()
PRESETS: dict[str, SearchConfig] = {
    "smoke": dataclasses.replace(
        _BASE, model="tiny", batch_size=2, episode_steps=8, iterations=2, panorama_width=256,
        ppo=PPOConfig(epochs=1, minibatch_episodes=1), checkpoint_every=1,
    ),
    "cpu-demo": _BASE,
    "paper": dataclasses.replace(
        _BASE, model="paper", episode_steps=130, iterations=3000, panorama_width=2048,
        ppo=PPOConfig(entropy_coeff=0.01, lr=5e-4), device="cuda",
    ),
    "release": dataclasses.replace(
        _BASE, model="release", batch_size=10, action_set="release", iterations=2000,
        panorama_width=2048, ppo=PPOConfig(), device="cuda",
    ),
}  # fmt: skip


def make_env(cfg: SearchConfig, fort):
    env = make_search_env(
        list(cfg.panoramas), batch_size=cfg.batch_size, task=cfg.task, reward=cfg.reward, device=cfg.device,
        seed=cfg.seed, pyramid=fort.config.pyramid, episode_steps=cfg.episode_steps,
        panorama_width=cfg.panorama_width, action_set=cfg.action_set, continuous_start=not cfg.lattice,
        target_offset_deg=cfg.target_offset_deg, retarget_steps=cfg.retarget_steps,
    )  # fmt: skip
    bb = fort.backbone
    env.append_transform(PyramidFeatures(bb, bb.grid * bb.grid, bb.channels))
    return env


def check_config(cfg: SearchConfig) -> None:
    """Everything checked before the first write (the run directory is untouched on failure)."""
    check_positive(cfg, "iterations", "batch_size", "episode_steps", "checkpoint_every")
    check_inputs(cfg.panoramas, "--panoramas")
    check_device(cfg.device)
    check_weights(model_config(cfg))


def model_config(cfg: SearchConfig):
    model = dataclasses.replace(MODELS[cfg.model], n_actions=_n_actions(cfg))
    return with_backbone_weights(model, cfg.backbone_weights)


@owns_run_dir(check_config)
def main(cfg: SearchConfig) -> Path:
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)

    # The model, the env (sharing the model's frozen backbone for its feature cache), the learner.
    fort = model_config(cfg).setup().to(cfg.device)
    env = make_env(cfg, fort)
    eye = make_eye_operator(fort, precomputed_features=True)  # the env's feature cache feeds it
    actor = eye.get_policy_operator()
    learner = PPOLearner.shared(eye, cfg.ppo, total_iterations=cfg.iterations)  # one trunk pass
    frames = cfg.batch_size * cfg.episode_steps  # whole, aligned episodes per batch
    collector = Collector(
        env, actor, frames_per_batch=frames, total_frames=-1, reset_at_each_iter=True
    )

    # Checkpoints: everything needed to continue exactly.
    progress = Progress(iteration=0)
    ckpt = make_checkpoint(
        fort=fort,
        learner=learner,
        collector=collector,
        env_rng=GeneratorState(env.base_env.rng),
        progress=progress,
    )
    rotate = rotation(cfg.out)
    if cfg.resume:
        ckpt.load(resume_checkpoint(cfg.out))
    write_run_config(cfg.out, {"recipe": "scene_search", **_jsonable(cfg)})  # after the load
    logger = make_logger(cfg.logger, cfg.out / "log", exp_name=cfg.task)

    # The loop: collect whole episodes, update the eye, log, checkpoint.
    start = progress["iteration"]
    bar = tqdm(total=cfg.iterations, initial=start, desc=cfg.task.replace("_", " "), unit="it")
    batches = iter(collector)
    for it in range(start, cfg.iterations):
        t0 = time.perf_counter()
        batch = next(batches)
        reward = float(batch["next", "reward"].mean())
        metrics = learner.update(batch)
        del batch
        gc.collect()  # the batch's TensorDicts sit in reference cycles: free them now, not GBs later
        metrics["reward"] = reward
        metrics["frames_per_s"] = frames / (time.perf_counter() - t0)
        for key, value in metrics.items():
            logger.log_scalar(key, value, step=it)
        progress["iteration"] = it + 1
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == cfg.iterations:
            save_checkpoint(rotate, ckpt, it + 1)
        bar.set_postfix(reward=f"{metrics['reward']:.3f}", fps=f"{metrics['frames_per_s']:.0f}")
        bar.update()
    bar.close()
    if cfg.video:  # before shutdown, which closes the env
        write_search_rollout(env, actor, cfg.out / "rollout.mp4", steps=cfg.episode_steps)
    collector.shutdown()
    return latest(cfg.out)


def _n_actions(cfg: SearchConfig) -> int:
    from eyerl.envs import ACTION_SETS

    return ACTION_SETS[cfg.action_set].n


def _jsonable(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


if __name__ == "__main__":
    run_cli(lambda: main(preset_cli(PRESETS, default="cpu-demo")))

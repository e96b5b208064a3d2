"""Scene search (the paper's appendix): PPO teaches the eye to find a target view.

Each episode shows the eye a view of the panorama as its target; the truncated-distance reward
pays for bringing it into the centre of the eye's view. The same loop trains object search
(``--task object_search``; recipes/avp_pretrain.py holds its presets).

Two paths, one loop:

- ``--preset cpu-search`` (``make demo``): the eye on the gaze lattice reads a feature table
  (``eyerl.data.lattice``: the backbone's tokens of every lattice view, computed once and
  cached), so a step is a lookup; a memoryless "similarity" eye trains on flat minibatches of
  128 envs x 100 steps, on the evaluation's distribution (40-degree targets, a new one every
  20 steps one grid step of the evaluation from the gaze: 60 degrees along, 30 across, within
  +-45 degrees of elevation; the gaze carried on), over mosaics and video frames of real scenes;
- the render path (``cpu-demo``, ``paper``, ``release``): every step renders the pyramid; a
  content-keyed cache feeds the backbone (``--tables`` puts these presets on the lattice too).

Usage:
    python recipes/scene_search.py --preset smoke --out runs/smoke
    python recipes/scene_search.py --preset cpu-search --out runs/search
    python recipes/scene_search.py --preset cpu-search --out runs/search --resume   # continue exactly
    python recipes/scene_search.py --preset paper --tables --random-backbone --device cpu --out runs/p
    torchrun --standalone --nproc-per-node 2 recipes/scene_search.py --preset cpu-search --out runs/ddp

Writes RUN_DIR/checkpoints/ (rotated; models, optimiser, schedule, collector and RNG state),
RUN_DIR/log/ (CSV; TensorBoard or W&B with --logger), RUN_DIR/config.json, RUN_DIR/curve.json
(with ``--curve-every``: exact match on a validation scene set against frames seen) and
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
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from eyerl.data import assets_dir
from eyerl.data.scenes import SCENE_SETS, TRAIN_PANORAMAS, scene_files
from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.errors import run_cli
from eyerl.eval import SceneSearchProtocol, run_scene_search, summarize
from eyerl.eval.video import write_search_rollout
from eyerl.io import write_bytes
from eyerl.models import PRESETS as MODELS
from eyerl.models import make_eye_operator
from eyerl.rewards import GuideAction
from eyerl.train import GeneratorState, PPOConfig, PPOLearner, make_checkpoint
from eyerl.train.checkpoint import Progress, latest, resume_checkpoint, rotation, save_checkpoint
from eyerl.train.cli import preset_cli
from eyerl.train.distributed import (
    DistContext,
    RankLocal,
    assert_synchronised,
    broadcast_parameters,
    init_distributed,
    shutdown_distributed,
)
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
from eyerl.train.tables import quiet_torchrl, search_lattice, table_builder


@dataclass(frozen=True)
class SearchConfig:
    """A scene-search run. Presets below; any field can be overridden on the command line."""

    out: Path = Path("runs/scene_search")
    """Run directory."""
    task: Literal["scene_search", "object_search"] = "scene_search"
    """Scene search (target = a random view) or object search (AVP: named or pasted objects)."""
    reward: Literal["truncated_distance", "angle"] = "truncated_distance"
    """The paper's truncated distance, or the released code's clamp(1 - angle / 50 deg)."""
    match_bonus: float = 0.0
    """Added to the reward on the step that ends a target's turn with it in view (0: the paper's)."""
    start_away_deg: tuple[float, float] | None = None
    """Object search: start each episode looking away from the object, this many degrees of
    azimuth off (min, max) to either side (the protocol's 70-150; None: anywhere)."""
    guide_visible_deg: float | None = None
    """With --ppo.guide-coeff: guide only steps whose target lies within this angle (deg) of the
    gaze, i.e. in sight (None: every step)."""
    pasted_per_panorama: int = 4
    """Object search on panoramas without objects: sprite placements baked per panorama (each
    is one more texture, and on --tables one more feature table, to build and hold)."""
    paste_elevation_deg: tuple[float, float] | None = None
    """Object search: the (min, max) elevation band (deg) of pasted objects' centres (None:
    within +-45); e.g. where a task's objects lie."""
    paste_azimuth_deg: float = 180.0
    """Object search: pasted objects lie within +- this azimuth (deg) of straight ahead."""
    sprites: tuple[str, ...] = ("disc",)
    """Object search: the kinds of pasted object, one drawn per placement ("disc", "bucket":
    eyerl.data.objects.SPRITES)."""
    paste_seed: int | None = None
    """Seed of the pasted placements alone (None: the run's --seed): runs with other seeds
    then share the placements and their cached tables. Evaluation pastes with seeds 1000 on."""
    guide_sweep: bool = False
    """With --guide-visible-deg: where the target is out of sight, the guide teaches a sweep
    (the largest +azimuth move) instead of nothing (eyerl.rewards.GuideAction)."""
    model: str = "cpu-demo"
    """FoRT preset (eyerl.models.PRESETS; its pyramid is the env's)."""
    read_target: bool = True
    """Show the eye the target (its view's token). --no-read-target: a zero target token, as
    BC-RL's eye has, so object search on the task's one kind of object (the synthetic demos'
    disc) pretrains an eye for ``bcrl_train --init`` that finds it unprompted."""
    random_backbone: bool = False
    """Random backbone weights (no weights file: smoke tests and speed checks only)."""
    panoramas: tuple[Path, ...] = tuple(assets_dir() / n for n in TRAIN_PANORAMAS)
    """Training panoramas (the defaults hold out earth_blue_marble and world_map)."""
    scenes: str | None = None
    """A named scene set (eyerl.data.scenes.SCENE_SETS, e.g. "train": panoramas, mosaics and
    video frames) used instead of ``panoramas``."""
    batch_size: int = 16
    episode_steps: int = 100
    iterations: int = 20
    panorama_width: int = 1024
    action_set: Literal["paper", "release", "coarse"] = "paper"
    elevation_limits_deg: tuple[float, float] = (-60.0, 60.0)
    """The eye's (min, max) elevation (with ``tables``: multiples of the lattice step)."""
    target_fov_deg: tuple[float, float] = (10.0, 65.0)
    """Scene-search target FOV range (paper: 10 to 65; the evaluation uses 40)."""
    target_offset_deg: tuple[float, float] | None = None
    """None (paper): targets anywhere. (a, e): within +-a deg azimuth, +-e deg elevation of the gaze."""
    retarget_steps: int = 0
    """0 (paper): one target per episode; N: a new target every N steps (the evaluation's protocol)."""
    target_jumps_deg: tuple[tuple[float, float], ...] = ()
    """() : each new target drawn like the first. (az, el) jumps: each new target is
    the gaze moved by a jump drawn from these (the evaluation's grid steps: 60 along a row, 30 down)."""
    target_jumps_from_last: float = 0.0
    """With jumps: the probability that one starts from the last target, not the gaze (as in the
    evaluation, where an eye that missed a target is far from the next)."""
    target_elevation_limits_deg: tuple[float, float] | None = None
    """Scene-search targets' (min, max) elevation (None: the eye's limits)."""
    lattice: bool = True
    """Start gazes on the action lattice, so views repeat and cached features hit."""
    tables: bool = False
    """Lattice feature tables instead of rendering (needs ``lattice``; scene-search targets then
    have one FOV, ``target_fov_deg``'s)."""
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(epochs=4, minibatch_episodes=4, lr=3e-4)
    )
    checkpoint_every: int = 5
    curve_every: int = 0
    """Every N iterations, exact match on ``curve_scenes`` (policy, sampled) into curve.json."""
    curve_scenes: str = "val-mosaics"
    """Validation scenes for the curve: never the held-out evaluation sets."""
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
_SEARCH = dataclasses.replace(
    _BASE, model="cpu-search", scenes="train", batch_size=128, episode_steps=100, iterations=120,
    target_fov_deg=(40.0, 40.0), target_offset_deg=(75.0, 40.0), retarget_steps=20, tables=True,
    target_jumps_deg=((60.0, 0.0), (-60.0, 0.0)) * 2 + ((0.0, 30.0), (0.0, -30.0)),
    target_elevation_limits_deg=(-45.0, 45.0),
    match_bonus=1.0, checkpoint_every=10, curve_every=10, threads=1,
    ppo=PPOConfig(
        gamma=0.95, lmbda=0.9, epochs=4, minibatch_frames=512, lr=5e-4, entropy_coeff=0.005,
        guide_coeff=1.0,
    ),
)  # fmt: skip
PRESETS: dict[str, SearchConfig] = {
    "smoke": dataclasses.replace(
        _BASE, model="tiny", batch_size=2, episode_steps=8, iterations=2, panorama_width=256,
        ppo=PPOConfig(epochs=1, minibatch_episodes=1), checkpoint_every=1,
    ),
    "smoke-search": dataclasses.replace(
        _SEARCH, model="tiny-search", scenes="smoke", batch_size=4, episode_steps=8, iterations=2,
        panorama_width=256, retarget_steps=4, checkpoint_every=1, curve_every=1, curve_scenes="smoke",
        ppo=dataclasses.replace(_SEARCH.ppo, epochs=1, minibatch_frames=8),
    ),
    "cpu-search": _SEARCH,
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


def model_config(cfg: SearchConfig):
    model = dataclasses.replace(MODELS[cfg.model], n_actions=ACTION_SETS[cfg.action_set].n)
    if cfg.random_backbone:
        return dataclasses.replace(
            model, backbone=dataclasses.replace(model.backbone, pretrained=False)
        )
    return with_backbone_weights(model, cfg.backbone_weights)


def make_fort(cfg: SearchConfig):
    return model_config(cfg).setup()


def check_config(cfg: SearchConfig) -> None:
    """Everything checked before the first write (the run directory is untouched on failure)."""
    check_positive(
        cfg, "iterations", "batch_size", "episode_steps", "checkpoint_every", "pasted_per_panorama"
    )
    if cfg.scenes is None:
        check_inputs(cfg.panoramas, "--panoramas")
    elif cfg.scenes not in SCENE_SETS:
        raise ValueError(f"--scenes: {cfg.scenes!r} is not one of {sorted(SCENE_SETS)}")
    if cfg.model not in MODELS:
        raise ValueError(f"--model: {cfg.model!r} is not one of {sorted(MODELS)}")
    readout = MODELS[cfg.model].eye.readout
    if cfg.ppo.minibatch_frames and (readout is None or readout.mode != "head"):
        raise ValueError(f"--ppo.minibatch-frames: the {cfg.model!r} eye has a memory; use 0")
    if not cfg.read_target and readout is not None and readout.needs_target:
        raise ValueError(
            f"--no-read-target: the {cfg.model!r} eye compares the view with the target; "
            "pick a model whose eye does not (e.g. --model cpu-bcrl)"
        )
    if cfg.tables and not cfg.lattice:
        raise ValueError("--tables needs --lattice (gazes on the action lattice)")
    if cfg.guide_sweep and (cfg.guide_visible_deg is None or not cfg.ppo.guide_coeff):
        raise ValueError("--guide-sweep needs --guide-visible-deg and --ppo.guide-coeff > 0")
    check_device(cfg.device)
    if not cfg.random_backbone:
        check_weights(model_config(cfg))


def make_env(
    cfg: SearchConfig, fort, panoramas=None, *, batch_size=None, episode_steps=None, seed=None
):
    """The training env (or, with ``panoramas``, one over other scenes, e.g. for the curve);
    ``seed``: its random stream (default ``cfg.seed``; under DDP each rank's own)."""
    files = panoramas or (
        scene_files(cfg.scenes, cfg.panorama_width) if cfg.scenes else list(cfg.panoramas)
    )
    tables = None
    if cfg.tables:
        lattice = search_lattice(
            ACTION_SETS[cfg.action_set], cfg.target_fov_deg[0], cfg.elevation_limits_deg
        )
        tables = table_builder(fort, lattice)
    env = make_search_env(
        files, batch_size=batch_size or cfg.batch_size, task=cfg.task, reward=cfg.reward, device=cfg.device,
        seed=cfg.seed if seed is None else seed, pyramid=fort.config.pyramid, episode_steps=episode_steps or cfg.episode_steps,
        panorama_width=cfg.panorama_width, action_set=cfg.action_set, continuous_start=not cfg.lattice,
        target_offset_deg=cfg.target_offset_deg, retarget_steps=cfg.retarget_steps,
        target_jumps_deg=cfg.target_jumps_deg, target_jumps_from_last=cfg.target_jumps_from_last,
        target_elevation_limits_deg=cfg.target_elevation_limits_deg,
        target_fov_deg=cfg.target_fov_deg, match_bonus=cfg.match_bonus, tables=tables,
        elevation_limits_deg=cfg.elevation_limits_deg, start_away_deg=cfg.start_away_deg,
        pasted_per_panorama=cfg.pasted_per_panorama, paste_seed=cfg.paste_seed,
        paste_elevation_deg=cfg.paste_elevation_deg, paste_azimuth_deg=cfg.paste_azimuth_deg,
        sprites=cfg.sprites,
    )  # fmt: skip
    if tables is None:
        bb = fort.backbone
        env.append_transform(PyramidFeatures(bb, bb.grid * bb.grid, bb.channels))
    if cfg.ppo.guide_coeff:  # the teacher's move toward the target, for the guide loss
        deltas = ACTION_SETS[cfg.action_set].deltas()
        limits, visible = cfg.elevation_limits_deg, cfg.guide_visible_deg
        env.append_transform(GuideAction(deltas, limits, visible, sweep=cfg.guide_sweep))
    return env


def make_eye(cfg: SearchConfig, fort, env):
    """The eye's ActorValueOperator, reading whatever the env emits (table rows or features)."""
    tables = env.base_env.tables
    return make_eye_operator(
        fort, precomputed_features=tables is None, tables=tables, read_target=cfg.read_target
    )


@owns_run_dir(check_config)
def main(cfg: SearchConfig) -> Path:
    """Train ``cfg``'s run (under torchrun: data-parallel, one env batch per rank); returns
    its latest checkpoint."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    quiet_torchrl()
    ctx = init_distributed(cfg.device)
    try:
        return train(cfg, ctx)
    finally:
        shutdown_distributed(ctx)


def train(cfg: SearchConfig, ctx: DistContext) -> Path:
    # The model (the same initial weights on every rank), the env (its feature tables or cache
    # built with the model's frozen backbone; each rank its own stream), the learner.
    torch.manual_seed(cfg.seed)
    fort = make_fort(cfg).to(cfg.device)
    broadcast_parameters(fort, ctx)
    if ctx.rank > 0:  # each rank samples its own actions and minibatches (rank 0, and a
        torch.manual_seed(ctx.seed(cfg.seed))  # single process, go on from the model's init)
    env = make_env(cfg, fort, seed=ctx.seed(cfg.seed))
    eye = make_eye(cfg, fort, env)
    actor = eye.get_policy_operator()
    learner = PPOLearner.shared(  # one trunk pass per minibatch, gradients averaged over ranks
        eye, cfg.ppo, total_iterations=cfg.iterations, reduce_gradients=ctx.reduce_gradients
    )
    frames = cfg.batch_size * cfg.episode_steps  # whole, aligned episodes per batch (per rank)
    collector = Collector(
        env, actor, frames_per_batch=frames, total_frames=-1, reset_at_each_iter=True
    )
    curve = Curve(cfg, fort) if cfg.curve_every and ctx.is_main else None

    # Checkpoints: everything needed to continue exactly, on every rank: the shared state once,
    # each rank's RNGs and env stream (rank 0 writes them all).
    progress = Progress(iteration=0)
    ckpt = make_checkpoint(
        fort=fort,
        learner=learner,
        collector=collector,
        progress=progress,
        per_rank=RankLocal(ctx, env_rng=GeneratorState(env.base_env.rng)),
    )
    rotate = rotation(cfg.out)
    if cfg.resume:
        ckpt.load(resume_checkpoint(cfg.out))
    logger = None
    if ctx.is_main:  # only after the load: a failed --resume leaves the run as it was
        write_run_config(cfg.out, {"recipe": "scene_search", **_jsonable(cfg)})
        logger = make_logger(cfg.logger, cfg.out / "log", exp_name=cfg.task)

    # The loop: collect whole episodes, update the eye, log, checkpoint, measure the curve.
    start = progress["iteration"]
    bar = tqdm(
        total=cfg.iterations, initial=start, desc=cfg.task.replace("_", " "), unit="it",
        disable=not ctx.is_main,
    )  # fmt: skip
    batches = iter(collector)
    for it in range(start, cfg.iterations):
        t0 = time.perf_counter()
        batch = next(batches)
        reward = float(batch["next", "reward"].mean())
        metrics = learner.update(batch)
        del batch
        gc.collect()  # the batch's TensorDicts sit in reference cycles: free them now, not GBs later
        metrics["reward"] = reward
        metrics["frames_per_s"] = frames * ctx.world_size / (time.perf_counter() - t0)
        metrics = ctx.mean(metrics)
        if curve is not None and ((it + 1) % cfg.curve_every == 0 or it + 1 == cfg.iterations):
            metrics["val_exact_match"] = curve.measure(frames=(it + 1) * frames * ctx.world_size)
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=it)
        progress["iteration"] = it + 1
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == cfg.iterations:
            save_checkpoint(rotate, ckpt, it + 1, ctx)  # every rank: each hands over its streams
        bar.set_postfix(
            reward=f"{metrics['reward']:.3f}", fps=f"{metrics['frames_per_s']:.0f}",
            **({"val_match": f"{curve.last:.2f}"} if curve is not None and curve.points else {}),
        )  # fmt: skip
        bar.update()
    bar.close()
    if cfg.video and ctx.is_main:  # before shutdown, which closes the env
        write_search_rollout(env, actor, cfg.out / "rollout.mp4", steps=cfg.episode_steps)
    collector.shutdown()
    assert_synchronised(fort, ctx)
    return latest(cfg.out)


class Curve:
    """Exact match of the scene-search protocol on validation scenes, against frames seen,
    written to RUN_DIR/curve.json after every point (with the random walk's, measured once)."""

    def __init__(self, cfg: SearchConfig, fort):
        self.path = cfg.out / "curve.json"
        protocol = SceneSearchProtocol()
        files = scene_files(cfg.curve_scenes, cfg.panorama_width)
        steps = 24 * protocol.steps_per_target
        self.env = make_env(cfg, fort, files, batch_size=len(files), episode_steps=steps)
        self.cfg, self.fort, self.protocol = cfg, fort, protocol
        old = json.loads(self.path.read_text()) if cfg.resume and self.path.exists() else {}
        self.points: list[list[float]] = old.get("points", [])
        self.random_walk = old.get("random_walk")
        if self.random_walk is None:
            self.random_walk = self._exact(None)

    @property
    def last(self) -> float:
        return self.points[-1][1]

    def _exact(self, policy) -> float:
        gen = torch.Generator().manual_seed(0)
        rng = self.env.base_env.rng.get_state()
        self.env.base_env.rng.manual_seed(0)
        with set_exploration_type(ExplorationType.RANDOM):
            trace = run_scene_search(self.env, policy, self.protocol, generator=gen)
        self.env.base_env.rng.set_state(rng)
        return summarize(trace)["exact_match"]

    def measure(self, frames: int) -> float:
        policy = make_eye(self.cfg, self.fort, self.env).get_policy_operator()
        state = torch.random.get_rng_state()  # sampled actions must not shift training's stream
        value = self._exact(policy)
        torch.random.set_rng_state(state)
        # A resumed run measures again from its checkpoint on: drop the points it had made later.
        self.points = [p for p in self.points if p[0] < frames] + [[float(frames), value]]
        obj = {
            "points": self.points,
            "random_walk": self.random_walk,
            "x": "frames",
            "y": "exact_match",
        }
        write_bytes(self.path, json.dumps(obj, indent=2).encode())
        return value


def _jsonable(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


if __name__ == "__main__":
    run_cli(lambda: main(preset_cli(PRESETS, default="cpu-search")))

"""BC-RL: the eye learns where to look so that the hand can act (the paper's core loop).

Each iteration collects whole episodes of demo playback with the eye policy; the hand (behaviour
cloning) predicts action chunks from what the eye sees, and the eye is paid minus the distance
between the hand's and the demo's tool paths (eyerl.rewards.HandReward). Then PPO updates the
eye and an L1 loss updates the hand on the same rollouts, each with its own AdamW.

Usage:
    python recipes/bcrl_train.py --preset smoke --out runs/bcrl_smoke
    python recipes/bcrl_train.py --preset cpu-demo --out runs/bcrl          # + fixed-gaze baseline
    python recipes/bcrl_train.py --preset cpu-demo --out runs/bcrl --resume
    python recipes/bcrl_train.py --preset cpu-pick-place --out runs/pp     # two objects, shipped AVP eye
    python recipes/bcrl_train.py --preset paper --data DEMOS --init runs/avp --out runs/bcrl
    python recipes/bcrl_train.py --preset smoke --data lerobot:LEROBOT_DIR --out runs/bcrl_lr
    torchrun --nproc_per_node 2 recipes/bcrl_train.py --preset smoke --out runs/bcrl_ddp
    torchrun --nnodes 2 --nproc-per-node 8 --node-rank R --master-addr HOST --master-port PORT \
        recipes/bcrl_train.py --preset paper --data DEMOS --out RUN_DIR      # docs/scale.md

Without ``--data`` a synthetic reach dataset on ``--background`` is written to RUN_DIR/data/train
(deterministic in ``--synth.seed``), with held-out sets next to it (``heldout``: same scene, new
seed; ``unseen_background``: another panorama). ``--init`` starts from an AVP run (its target
token goes unused: BC-RL has no target view, so the token is zeros). Baselines (``--baselines``)
train after the policy, on the same data and budget, into RUN_DIR/<name>. Writes
RUN_DIR/checkpoints/, RUN_DIR/log/ (CSV), RUN_DIR/config.json and RUN_DIR/rollout.mp4 (the
trained eye on a training demo, the hand's and the demo's tool paths drawn). Evaluate with
``python recipes/evaluate.py bcrl --checkpoint RUN_DIR --data RUN_DIR/data/heldout --out DIR``.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy
from torchrl.record.loggers.csv import CSVLogger
from tqdm import tqdm

from eyerl.data import SynthConfig, assets_dir, write_synth_dataset
from eyerl.data.lerobot_demos import check_demos_meta, open_demos
from eyerl.envs import ACTION_SETS
from eyerl.errors import run_cli
from eyerl.eval.video import write_bcrl_rollout
from eyerl.models import PRESETS as MODELS
from eyerl.models.fort import FoRT
from eyerl.train import GeneratorState, PPOConfig, PPOLearner, make_checkpoint
from eyerl.train.bcrl import (
    BCConfig,
    EyeKind,
    HandLearner,
    PlaybackConfig,
    bcrl_eye,
    bcrl_hand,
    fixed_gaze_eye,
    make_bcrl_env,
    target_visibility,
)
from eyerl.train.checkpoint import Progress, latest, resume_checkpoint, rotation, save_checkpoint
from eyerl.train.cli import preset_cli
from eyerl.train.distributed import (
    DistContext,
    RankLocal,
    StatePart,
    assert_synchronised,
    broadcast_parameters,
    init_distributed,
    shutdown_distributed,
)
from eyerl.train.loading import HandSpec, load_fort, save_hand_spec
from eyerl.train.preflight import (
    check_device,
    check_inputs,
    check_positive,
    check_weights,
    with_backbone_weights,
)
from eyerl.train.pretrained import avp_eye, avp_pick_place_eye
from eyerl.train.rundir import owns_run_dir, write_run_config
from eyerl.train.tables import quiet_torchrl

Model = Literal["tiny", "cpu-bcrl", "cpu-bcrl-no-fovea", "cpu-demo", "paper", "release", "no-fovea"]
Baseline = Literal["fixed_gaze", "random_eye_bc", "exo", "no_fovea", "oracle"]
NO_FOVEA: dict[str, Model] = {"cpu-bcrl": "cpu-bcrl-no-fovea", "paper": "no-fovea"}
UNSEEN_BACKGROUND = "pedestrian_overpass_1024x512.hdr"


@dataclass(frozen=True)
class BCRLConfig:
    """A BC-RL run. Presets below; any field can be overridden on the command line."""

    out: Path = Path("runs/bcrl")
    """Run directory."""
    data: Path | None = None
    """Demo dataset; None synthesises one into RUN_DIR/data/train (see ``synth``). A LeRobot v3
    dataset is read in place as ``lerobot:PATH`` (with playback frames "distinct")."""
    background: Path = assets_dir() / "jordan_pond_4096x2048.jpg"
    """Panorama (or 360 video) the synthetic demos are played on."""
    synth: SynthConfig = SynthConfig(
        episodes=256, seconds=10.0, fps=15.0, width=512, chunk_length=15, crf=0,
        placement_bins=(12, 3),
    )  # fmt: skip
    """Synthetic demos (cpu-demo: lossless videos, so repeated frames hit the feature cache; 36
    target places, revisited by the held-out seeds as in a robot's own workspace). 256
    episodes, not 64: with 64 (about 200 target jumps over 36 places) the memoryless eye learnt
    where the training demos' target went next (it reads the arm's pose), settling after a
    jump in 0.23 s on training demos and 0.97 s on held-out ones (in view 0.88 vs 0.69, seed
    0); with 256, 0.37 s and 0.82 on the held-out demos. The frames are the same 36, so the
    tables, and a step's cost, do not change; writing them takes 1.5-3 min once."""
    eval_sets: bool = True
    """With synthetic data, also write RUN_DIR/data/heldout and RUN_DIR/data/unseen_background."""
    eye: EyeKind = "policy"
    """The eye: "policy" (PPO), or a scripted baseline eye (the hand alone is trained)."""
    model: Model = "cpu-bcrl"
    init: Path | None = None
    """An AVP run directory, checkpoint or eye file to start from (same model preset); cpu-demo:
    the shipped AVP eye (eyerl.train.pretrained.avp_eye(), docs/bcrl.md); --init None starts
    from scratch."""
    playback: PlaybackConfig = PlaybackConfig(
        speedup=1.0, frames="distinct", parameterization="absolute", features="lattice"
    )
    """Demo playback (cpu-demo: 15 fps demos at 1x, a 15 Hz env as the paper's 30 fps at 2x;
    absolute chunks: the hover pose depends on where the target is at every step, so with the
    hand's proprio dropout every step with the target in view teaches the hand to read it, not
    only the few steps after a jump, as with relative chunks, which are zero while it hovers;
    features from lattice tables of the demos' distinct frames: no render per step)."""
    batch_size: int = 16
    """Environments per process."""
    iterations: int = 120
    """Collect-and-update iterations (cpu-demo: 240, of which the first 120 are the eye warm-up)."""
    eye_warmup: int = 0
    """Iterations in which the eye's actor is frozen and its critic alone learns the hand reward
    (0: PPO from the start; cpu-demo: 120 of 240, see EYE_WARMUP). From an AVP eye the hand
    first learns to read the target the AVP eye keeps in view, and PPO's first advantages come
    from a critic of the hand reward: the AVP critic, fitted to the search reward, values
    in-view states highly, so its advantages there are negative under the hand reward, and
    without the warm-up PPO moved a searcher that kept the disc in view 0.9 of the time off it
    (0.3-0.5 within 10 iterations, one seed; docs/bcrl.md). From scratch (one seed, the earlier
    cpu-demo), 20 warm-up iterations without a critic update did worse than none."""
    action_set: Literal["paper", "release"] = "paper"
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(
            entropy_coeff=0.01, lr=5e-4, epochs=4, minibatch_frames=1040, gamma=0.9
        )
    )
    """The paper's entropy and lr (cpu-demo, from its AVP eye: entropy 0.001 and critic weight
    0.01, see EYE_WARMUP); 4 epochs of flat 1040-step minibatches (the eye is
    memoryless; few large minibatches cost far less per step than many small ones, and frames
    are cheap on the lattice, so fresh data replaces repeated passes: before the fast path, 10
    epochs of 2-episode minibatches); gamma 0.9, as looking at the target pays within about a
    second (the hand's next chunks), and a shorter horizon cuts the variance the demo's phase
    adds."""
    bc: BCConfig = BCConfig(epochs=2, minibatch_frames=260, replay_batches=2, lr=2e-3)
    """cpu-demo: flat minibatches of 260 steps a process (the hand is memoryless too), lr 2e-3,
    and the hand also trains on the last 2 batches: while the eye still wanders, the few steps
    with the target in view are too few for the hand to learn to read it from one batch, and a
    hand that never sees the target does worse when it appears, which teaches the eye to look
    away (before the fast path: the last 8 batches, when frames cost 6x more). The hand is
    limited by its optimiser steps, not by its frames: on the same rollouts of an oracle eye
    (docs/bcrl.md), one-batch minibatches (2080 steps) at lr 1e-3 left a hand no better than
    holding still, 8x more, smaller steps (260) cut its tool error 0.069 -> 0.044 m, and lr
    2e-3 to 0.038 m, for 1.2x the update time."""
    baselines: tuple[Baseline, ...] = ()
    """Baselines trained after the policy, each into RUN_DIR/<name>."""
    checkpoint_every: int = 5
    resume: bool = False
    """Continue from the run directory's latest intact checkpoint."""
    overwrite: bool = False
    """Replace the run already in --out (without it, and without --resume, it is refused)."""
    backbone_weights: Path | None = None
    """Local checkpoint of a pretrained backbone (paper/release: DINO); default: its env var."""
    seed: int = 0
    """cpu-demo's outcome hangs on it (and on any change to the run): with seed 0 the hand
    learns to read the target early and the eye learns to keep it in view (held-out 0.76);
    with seed 1, and in six variants of seed 0, the still-poor hand did no better, or worse,
    when the target came into view, and the eye learned to look at the horizon or above it,
    away from the table (in view 0.02-0.3 of the training rollouts)."""
    device: str = "cpu"
    threads: int = 1
    """Torch CPU threads per process (0: torch's default). One avoids OpenMP oversubscription,
    which slows small models several-fold on shared CPUs."""
    video: bool = True
    """Write RUN_DIR/rollout.mp4 at the end: the trained eye on a training demo, with the hand's
    predicted and the demonstrated tool paths drawn over its view (baselines write none)."""


#: cpu-demo's eye warm-up from the AVP eye, half its 240 iterations: PPO starts only once the
#: critic of the hand reward has been fitted (docs/bcrl.md: its loss was 0.040 after 40
#: iterations and reached its plateau, about 0.002, by iteration 80; with 40 of 240, PPO's first
#: updates had approximate KL 0.14-0.05 and seed 2's training rollouts fell from 0.9 in view to
#: 0.39 by iteration 78; with 120, the last 20 iterations of seeds 0-2 were 0.90-0.93 in view).
#: cpu-demo's PPO also keeps the AVP eye's behaviour unless the hand reward says otherwise: a
#: small entropy bonus (0.001; 0.01 spread the peaked AVP policy toward uniform) and a small
#: critic weight (0.01: the critic shares the eye's trunk, and at 0.5 its large early errors
#: reshaped the trunk the actor reads).
EYE_WARMUP = 120
_BASE = BCRLConfig()
_CPU_DEMO = dataclasses.replace(
    _BASE, baselines=("fixed_gaze",), init=avp_eye(), iterations=240, eye_warmup=EYE_WARMUP,
    ppo=dataclasses.replace(_BASE.ppo, entropy_coeff=0.001, critic_coeff=0.01),
)  # fmt: skip
#: cpu-demo before 2026-12-24 (120 iterations, 40 of them the warm-up): the setting of the
#: ablation's and the two-object task's measured results (docs/bcrl.md).
_CPU_DEMO_120 = dataclasses.replace(_CPU_DEMO, iterations=120, eye_warmup=40)
PRESETS: dict[str, BCRLConfig] = {
    "smoke": dataclasses.replace(
        _BASE, model="tiny", batch_size=2, iterations=2, checkpoint_every=1, eval_sets=False,
        synth=SynthConfig(episodes=2, seconds=3.0, fps=15.0, width=256, chunk_length=6, crf=0),
        playback=PlaybackConfig(
            episode_steps=8, paused_steps=2, speedup=1.0, frames="distinct", features="lattice"
        ),
        ppo=PPOConfig(entropy_coeff=0.01, lr=5e-4, epochs=1, minibatch_episodes=1),
        bc=BCConfig(epochs=1, minibatch_episodes=1), baselines=("fixed_gaze",),
    ),
    "cpu-demo": _CPU_DEMO,
    "cpu-demo-120": _CPU_DEMO_120,
    # The two-object task: reach the disc A, grasp it, carry it to the bucket B (both anywhere
    # in +-105 deg, often outside the first view); the target is A, then B from the grasp on.
    # 7 s demos hold the whole task (at most 6.5 s), so every 100-step clip holds the grasp.
    # Otherwise cpu-demo-120 (its measured setting), from the pick-and-place AVP eye.
    "cpu-pick-place": dataclasses.replace(
        _CPU_DEMO_120, init=avp_pick_place_eye(),
        synth=SynthConfig(
            task="pick_place", episodes=64, seconds=7.0, fps=15.0, width=512, chunk_length=15,
            crf=0, placement_bins=(8, 1),
        ),
    ),
    "paper": dataclasses.replace(
        _BASE, model="paper", iterations=3400, device="cuda", threads=0,
        playback=PlaybackConfig(frames="cache"),
        synth=SynthConfig(episodes=64, seconds=12.0, fps=30.0, width=1024, crf=0),
        ppo=PPOConfig(entropy_coeff=0.01, lr=5e-4), bc=BCConfig(epochs=10),
    ),
    "release": dataclasses.replace(
        _BASE, model="release", action_set="release", iterations=3400, device="cuda", threads=0,
        playback=PlaybackConfig(frames="cache", distance="chamfer"),
        synth=SynthConfig(episodes=64, seconds=12.0, fps=30.0, width=1024, crf=0),
        ppo=PPOConfig(entropy_coeff=0.01, lr=5e-4), bc=BCConfig(epochs=10),
    ),
}  # fmt: skip


def prepare_data(cfg: BCRLConfig, is_main: bool) -> Path:
    """The training dataset: ``cfg.data``, or synthetic sets in RUN_DIR/data (written once)."""
    if cfg.data is not None:
        return cfg.data
    root = cfg.out / "data"
    sets = {"train": (cfg.background, cfg.synth)}
    if cfg.eval_sets:
        held = dataclasses.replace(cfg.synth, seed=cfg.synth.seed + 1000, episodes=16)
        sets["heldout"] = (cfg.background, held)
        sets["unseen_background"] = (assets_dir() / UNSEEN_BACKGROUND, held)
    for name, (background, synth) in sets.items():
        if is_main and not (root / name).exists():
            write_synth_dataset(background, root / name, synth)
    return root / "train"


def build_fort(cfg: BCRLConfig):
    """The model (same initial weights on every rank), optionally from an AVP checkpoint."""
    torch.manual_seed(cfg.seed)
    fort = model_config(cfg).setup()
    if cfg.init is not None:
        avp, run = load_fort(cfg.init)
        if (run.get("model"), run.get("action_set")) != (cfg.model, cfg.action_set):
            raise ValueError(
                f"--init {cfg.init}: trained with model {run.get('model')!r} and action set "
                f"{run.get('action_set')!r}; this run needs {cfg.model!r}, {cfg.action_set!r}"
            )
        fort.load_state_dict(avp.state_dict())
    return fort.to(cfg.device).train()


def model_config(cfg: BCRLConfig):
    model = dataclasses.replace(MODELS[cfg.model], n_actions=ACTION_SETS[cfg.action_set].n)
    return with_backbone_weights(model, cfg.backbone_weights)


def check_config(cfg: BCRLConfig) -> None:
    """Everything checked before the first write, the baselines' settings included."""
    check_positive(cfg, "iterations", "batch_size", "checkpoint_every")
    check_positive(cfg.playback, "episode_steps")
    check_device(cfg.device)
    check_inputs([cfg.background], "--background")
    if cfg.init is not None:
        check_inputs([cfg.init], "--init")
    if cfg.data is not None:
        check_demos_meta(cfg.data)  # DatasetError (a ValueError) names the file
    for name in cfg.baselines:
        check_weights(model_config(baseline_config(cfg, name, cfg.data or cfg.out / "data")))
    check_weights(model_config(cfg))


@owns_run_dir(check_config)
def main(cfg: BCRLConfig) -> Path:
    """Train ``cfg``'s run, then its baselines; returns the run's latest checkpoint."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    quiet_torchrl()  # no "Initialized LazyTensorStorage" line per update under the progress bar
    ctx = init_distributed(cfg.device)
    try:
        path = train(cfg, ctx)
        data = prepare_data(cfg, is_main=False)
        for name in cfg.baselines:
            train(baseline_config(cfg, name, data), ctx)
    finally:
        shutdown_distributed(ctx)
    return path


@dataclass
class Parts:
    """A run's objects: the model, the env, the collecting eye, the learners, the collector."""

    fort: FoRT
    env: TransformedEnv
    policy: Any
    eye_learner: PPOLearner | None
    hand_learner: HandLearner
    collector: Collector
    frames: int


def build(cfg: BCRLConfig, ctx: DistContext, data: Path) -> Parts:
    """The model; the env (the frozen backbone's feature cache and the hand reward, which runs
    its own hand module on the trainer's weights); the eye; the two learners; the collector."""
    fort = build_fort(cfg)
    broadcast_parameters(fort, ctx)
    torch.manual_seed(ctx.seed(cfg.seed))  # each rank samples its own actions and episodes
    if not ctx.is_main:
        ctx.barrier()  # rank 0 builds the feature tables into the cache; the others load them
    env = make_bcrl_env(
        open_demos(data), fort, cfg.playback, batch_size=cfg.batch_size,
        action_set=cfg.action_set, seed=ctx.seed(cfg.seed), device=cfg.device,
    )  # fmt: skip
    if ctx.is_main:
        ctx.barrier()
    eye = bcrl_eye(fort, env)
    actor = eye.get_policy_operator()
    eye_learner, policy = None, actor
    if cfg.eye == "policy":  # one trunk pass per minibatch feeds the actor and critic heads
        eye_learner = PPOLearner.shared(
            eye, cfg.ppo, cfg.iterations, reduce_gradients=ctx.reduce_gradients
        )
    elif cfg.eye == "random":
        policy = RandomPolicy(env.action_spec)
    else:
        policy = fixed_gaze_eye(cfg.eye, ACTION_SETS[cfg.action_set])
    hand_learner = HandLearner(
        bcrl_hand(fort, env), fort.hand_parameters() + fort.shared_parameters(), cfg.bc,
        cfg.iterations, reduce_gradients=ctx.reduce_gradients,
    )  # fmt: skip
    frames = cfg.batch_size * cfg.playback.episode_steps  # whole, aligned episodes per batch
    collector = Collector(
        env, policy, frames_per_batch=frames, total_frames=-1, reset_at_each_iter=True
    )
    return Parts(fort, env, policy, eye_learner, hand_learner, collector, frames)


def train(cfg: BCRLConfig, ctx: DistContext) -> Path:
    cfg.out.mkdir(parents=True, exist_ok=True)
    data = prepare_data(cfg, ctx.is_main)
    ctx.barrier()
    parts = build(cfg, ctx, data)
    fort, collector, frames, iters = parts.fort, parts.collector, parts.frames, cfg.iterations
    eye_learner, hand_learner = parts.eye_learner, parts.hand_learner

    # Checkpoints: everything needed to continue exactly, on every rank: the shared state once,
    # each rank's RNGs, env stream and the hand's replayed batches per rank.
    progress = Progress(iteration=0)
    learners = {"eye_learner": eye_learner} if eye_learner is not None else {}
    per_rank = RankLocal(
        ctx, env_rng=GeneratorState(parts.env.base_env.rng),
        hand_replay=StatePart(hand_learner, ["replay"]),
    )  # fmt: skip
    ckpt = make_checkpoint(
        fort=fort, hand_learner=StatePart(hand_learner, ["replay"], exclude=True),
        collector=collector, progress=progress, per_rank=per_rank, **learners,
    )  # fmt: skip
    rotate = rotation(cfg.out)
    if cfg.resume and rotate.latest() is not None:  # a baseline may not have started yet
        ckpt.load(resume_checkpoint(cfg.out))
    if ctx.is_main:  # only after the load: a failed --resume leaves the run as it was
        write_run_config(cfg.out, {"recipe": "bcrl", **_jsonable(cfg)})
        demos = parts.env.base_env.demos  # what the hand's chunks mean, for deployment
        save_hand_spec(cfg.out, HandSpec(demos.codec, 1.0 / demos.dataset.meta.fps))
    logger = CSVLogger(exp_name="bcrl", log_dir=str(cfg.out / "log")) if ctx.is_main else None

    # The loop: collect, update the eye (PPO on the hand reward), update the hand (BC), log.
    start = progress["iteration"]
    bar = tqdm(
        total=iters, initial=start, desc=f"bcrl {cfg.eye}", unit="it", disable=not ctx.is_main
    )
    batches = iter(collector)
    for it in range(start, iters):
        t0 = time.perf_counter()
        batch = next(batches)
        metrics = rollout_metrics(batch, fort.config.pyramid)
        if eye_learner is not None:  # in the warm-up, the critic alone learns the hand reward
            metrics.update(eye_learner.update(batch, critic_only=it < cfg.eye_warmup))
        metrics.update(hand_learner.update(batch))
        del batch
        gc.collect()  # the batch's TensorDicts sit in reference cycles: free them now
        metrics["frames_per_s"] = frames * ctx.world_size / (time.perf_counter() - t0)
        metrics = ctx.mean(metrics)
        progress["iteration"] = it + 1
        if ctx.is_main:
            assert logger is not None
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=it)
        if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == iters:
            save_checkpoint(rotate, ckpt, it + 1, ctx)  # every rank: each hands over its streams
        bar.set_postfix(
            reward=f"{metrics['hand_reward']:.3f}", in_view=f"{metrics['target_in_view']:.2f}",
            bc=f"{metrics['bc_loss']:.3f}", fps=f"{metrics['frames_per_s']:.0f}",
        )  # fmt: skip
        bar.update()
    bar.close()
    if cfg.video and ctx.is_main:  # before shutdown, which closes the env
        write_bcrl_rollout(
            parts.env, parts.policy, bcrl_hand(fort, parts.env), cfg.out / "rollout.mp4",
            steps=cfg.playback.episode_steps,
        )  # fmt: skip
    collector.shutdown()
    assert_synchronised(fort, ctx)
    return latest(cfg.out)


def rollout_metrics(batch, pyramid) -> dict[str, float]:
    """Hand reward and target visibility over the batch's non-paused steps."""
    nxt = batch["next"]
    live = ~nxt["paused"].squeeze(-1)
    view, fovea = target_visibility(nxt, pyramid)
    n = live.sum().clamp_min(1)
    return {
        "hand_reward": float(nxt["reward"].squeeze(-1)[live].sum() / n),
        "target_in_view": float(view[live].sum() / n),
        "target_in_fovea": float(fovea[live].sum() / n),
    }


def baseline_config(cfg: BCRLConfig, name: Baseline, data: Path) -> BCRLConfig:
    """The run of baseline ``name`` beside ``cfg``'s: same data, model and budget."""
    base = dataclasses.replace(
        cfg, out=cfg.out / name, data=data, baselines=(), eval_sets=False, video=False
    )
    if name == "no_fovea":
        if cfg.model not in NO_FOVEA:
            raise ValueError(f"no_fovea: no non-foveal variant of model {cfg.model!r}")
        return dataclasses.replace(base, model=NO_FOVEA[cfg.model], init=None)
    eye: EyeKind = {
        "fixed_gaze": "fixed_gaze",
        "random_eye_bc": "random",
        "exo": "exo",
        "oracle": "oracle",
    }[name]  # type: ignore[assignment]
    return dataclasses.replace(base, eye=eye)


def _jsonable(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


if __name__ == "__main__":
    run_cli(lambda: main(preset_cli(PRESETS, default="cpu-demo")))

"""BC-RL parts: the demo-mode env with the hand reward, the hand's behaviour-cloning learner, and
the scripted eyes of the baselines.

One BC-RL iteration (recipes/bcrl_train.py) collects whole episodes with the eye, updates the eye
with PPO on the hand reward (:class:`eyerl.train.PPOLearner`) and the hand with an L1 loss
between its chunks and the demonstrated ones on the same rollouts (:class:`HandLearner`).

The env (:func:`make_bcrl_env`): EyeGym in demo mode, "target_view" removed (BC-RL has no target
image: the policy's target token is zeros), the hand reward, and the episode return. Backbone
features come from lattice tables of the distinct frames (``PlaybackConfig(features="lattice")``:
observations carry "view_index", no render per step, :mod:`eyerl.data.lattice`) or from a
content-keyed cache of rendered crops (``"cache"``: :class:`eyerl.train.features.PyramidFeatures`).
Build the eye and the hand for an env with :func:`bcrl_eye` and :func:`bcrl_hand`: they read
whichever the env provides.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn
from torchrl.envs import ExcludeTransform, RewardSum, TransformedEnv
from torchrl.modules import ActorValueOperator

from eyerl.data.demos import DemoDataset
from eyerl.data.distinct_frames import DistinctFrames
from eyerl.data.lattice import GazeLattice, TableBuilder, backbone_key
from eyerl.data.stats import Parameterization
from eyerl.envs import ACTION_SETS, EyeActionSet, make_demo_env
from eyerl.models.fort import FoRT
from eyerl.models.policy import FoRTTrunk, make_eye_operator, make_hand_module
from eyerl.render import FovealPyramid, direction_to_angles, in_view, wrap_angle
from eyerl.rewards.hand import HandFn, HandReward, PathDistance
from eyerl.train.features import PyramidFeatures
from eyerl.train.ppo import episode_minibatches, frame_minibatches, gradient_step

EyeKind = Literal["policy", "fixed_gaze", "random", "exo", "oracle"]
Frames = Literal["memory", "cache", "stream", "distinct"]
Features = Literal["cache", "lattice"]

#: Where the scripted eyes hold their gaze, (azimuth, elevation) in degrees: neutral for
#: fixed gaze, the workspace in front of the robot (the table, 40 degrees down: on the 10-degree
#: action lattice) for the exo view.
HELD_GAZE_DEG: dict[str, tuple[float, float]] = {"fixed_gaze": (0.0, 0.0), "exo": (0.0, -40.0)}


@dataclass(frozen=True)
class PlaybackConfig:
    """How the BC-RL env plays the demos (paper: 130-step episodes, 30 paused, video at 2x).

    Args:
        episode_steps, paused_steps: episode length and its paused prefix.
        speedup: demo frames per env step.
        frame_width: working width of the video frames (None: the videos' own).
        frames: "memory", "cache" (memory-mapped atlases), "stream", or "distinct" (in memory,
            one atlas per distinct frame: for videos whose frames repeat, e.g. synthetic demos
            on a still panorama, :class:`eyerl.data.distinct_frames.DistinctFrames`).
        lattice: start gazes on the action lattice, so views repeat and cached features hit.
        features: where the backbone's features come from: "lattice" (tables of every distinct
            frame x lattice gaze x level, built once and cached on disk; needs ``frames``
            "distinct" and ``lattice``) or "cache" (render every step, features cached by crop
            content).
        distance: the hand reward's path distance, "frechet" (paper) or "chamfer" (released).
        parameterization: the hand's chunks, "absolute" or "relative" joints (None: the
            dataset's).
    """

    episode_steps: int = 130
    paused_steps: int = 30
    speedup: float = 2.0
    frame_width: int | None = None
    frames: Frames = "cache"
    lattice: bool = True
    features: Features = "cache"
    distance: PathDistance = "frechet"
    parameterization: Parameterization | None = None

    def __post_init__(self) -> None:
        if self.features not in ("cache", "lattice"):
            raise ValueError(
                f"PlaybackConfig: features must be 'cache' or 'lattice', got {self.features!r}"
            )
        if self.features == "lattice" and (self.frames != "distinct" or not self.lattice):
            raise ValueError(
                'PlaybackConfig: features "lattice" needs frames "distinct" and lattice True, '
                f"got frames {self.frames!r}, lattice {self.lattice}"
            )


def make_bcrl_env(
    dataset: str | Path | DemoDataset,
    fort: FoRT,
    playback: PlaybackConfig,
    *,
    hand: HandFn | None = None,
    batch_size: int,
    action_set: EyeActionSet | str = "paper",
    seed: int = 0,
    device: torch.device | str = "cpu",
    drop_pixels: bool = True,
    feature_cache: int = 200_000,
) -> TransformedEnv:
    """The demo-mode EyeGym of BC-RL for ``fort`` (its pyramid and chunk length), paying the eye
    with ``hand``'s reward (default: ``bcrl_hand(fort, env)``). ``hand`` is run, never owned, by
    the env."""
    pb = playback
    actions = ACTION_SETS[action_set] if isinstance(action_set, str) else action_set
    frames, kind = None, pb.frames
    if pb.frames == "distinct":
        dataset = dataset if isinstance(dataset, DemoDataset) else DemoDataset.open(dataset)
        size = (pb.frame_width, pb.frame_width // 2) if pb.frame_width else None
        frames, kind = DistinctFrames(dataset, size, device), "memory"
    bb = fort.backbone
    tables = None
    if pb.features == "lattice":
        steps = actions.steps_deg
        tables = TableBuilder(
            fort.config.pyramid, bb, backbone_key(bb), GazeLattice(step_deg=min(steps))
        )
    env = make_demo_env(
        dataset, batch_size=batch_size, device=device, seed=seed, pyramid=fort.config.pyramid,
        episode_steps=pb.episode_steps, paused_steps=pb.paused_steps, speedup=pb.speedup,
        chunk_length=fort.config.chunk, frame_width=pb.frame_width, frames_kind=kind,
        action_set=actions, continuous_start=not pb.lattice, frames=frames,
        parameterization=pb.parameterization, tables=tables,
    )  # fmt: skip
    demos = env.base_env.demos
    assert demos is not None
    if tables is None:
        env.append_transform(ExcludeTransform("target_view"))
        env.append_transform(
            PyramidFeatures(
                bb,
                bb.grid * bb.grid,
                bb.channels,
                max_entries=feature_cache,
                drop_pixels=drop_pixels,
            )
        )
    if hand is None:
        hand = bcrl_hand(fort, env)
    env.append_transform(HandReward(hand, demos.codec, distance=pb.distance))
    env.append_transform(RewardSum())
    return env


def bcrl_eye(fort: FoRT, env: TransformedEnv) -> ActorValueOperator:
    """The eye (actor and critic) that reads ``env``'s features, with a zero target token."""
    tables = env.base_env.tables
    return make_eye_operator(
        fort, precomputed_features=tables is None, tables=tables, read_target=False
    )


def bcrl_hand(fort: FoRT, env: TransformedEnv) -> FoRTTrunk:
    """The hand ("hand_chunk") that reads ``env``'s features."""
    return make_hand_module(fort, tables=env.base_env.tables)


def hand_reward_of(env: TransformedEnv) -> HandReward:
    """The :class:`HandReward` among ``env``'s transforms."""
    for t in env.transform:
        if isinstance(t, HandReward):
            return t
    raise ValueError("hand_reward_of: the env has no HandReward transform")


def bc_mask(td: TensorDictBase) -> Tensor:
    """(..., K) bool: the chunk rows behaviour cloning learns from (valid, not paused)."""
    valid = td["demo_chunk_valid"]
    return valid & ~td["paused"].expand(valid.shape)


def bc_l1(pred: Tensor, target: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Masked mean absolute error over rows and joints, and the number of rows counted."""
    n = mask.sum()
    err = (pred - target).abs().mean(-1)
    return (err * mask).sum() / n.clamp_min(1), n


@dataclass(frozen=True)
class BCConfig:
    """The hand's behaviour cloning (paper: AdamW, beta2 0.95, lr 1e-3, cosine to 1/10).

    Args:
        lr, final_lr_ratio, betas, weight_decay: AdamW and its cosine schedule.
        epochs: passes over each collected batch.
        minibatch_episodes: whole episodes per minibatch.
        minibatch_frames: 0 (default): minibatches of whole episodes. N > 0: flat minibatches of
            N single steps (only for a memoryless hand, e.g. a window-1 "head" readout: its
            steps are independent, and a few large minibatches cost far less than many small).
        max_grad_norm: gradient-norm clip.
        replay_batches: also train on the last this many collected batches (0, the paper: on
            the current rollouts only). Each update then passes ``epochs`` times over the
            current batch and the kept ones together, so steps the eye took with the target in
            view keep teaching the hand after the eye's behaviour moves on.
    """

    lr: float = 1e-3
    final_lr_ratio: float = 0.1
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 0.0
    epochs: int = 4
    minibatch_episodes: int = 4
    minibatch_frames: int = 0
    max_grad_norm: float = 1.0
    replay_batches: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.minibatch_episodes < 1 or not 0 < self.final_lr_ratio <= 1:
            raise ValueError(
                f"BCConfig: need epochs, minibatch_episodes >= 1, final_lr_ratio in (0, 1]: {self}"
            )
        if self.replay_batches < 0 or self.minibatch_frames < 0:
            raise ValueError(
                f"BCConfig: replay_batches and minibatch_frames must be >= 0, got {self}"
            )


#: Bulky image inputs kept in float16 in the hand's replay (and so in checkpoints): half the
#: memory and disk, and resume stays exact because what is saved is what is replayed.
_COMPACT_KEYS = ("pyramid_features", "pyramid")


def _compact(td: TensorDictBase) -> TensorDictBase:
    out = td.clone()
    for key in _COMPACT_KEYS:
        if key in out.keys() and out[key].dtype == torch.float32:
            out[key] = out[key].half()
    return out


def _expand(td: TensorDictBase, like: TensorDictBase) -> TensorDictBase:
    for key in _COMPACT_KEYS:
        if key in td.keys() and td[key].dtype != like[key].dtype:
            td[key] = td[key].to(like[key].dtype)
    return td


class HandLearner:
    """L1 behaviour cloning of the hand's chunks on collected [B, T] batches.

    Args:
        hand: writes "hand_chunk" (B, T, K, 7) from a [B, T] tensordict (sequence mode).
        params: what the optimiser trains (the hand's stream and head, and the shared tokenisers).
        config: :class:`BCConfig`.
        total_iterations: length of the cosine schedule, in ``update`` calls.
        reduce_gradients: as in :class:`eyerl.train.PPOLearner` (multi-process training).
    """

    def __init__(
        self,
        hand: Callable[[TensorDictBase], TensorDictBase],
        params: Sequence[nn.Parameter],
        config: BCConfig,
        total_iterations: int,
        reduce_gradients: Callable[[Sequence[nn.Parameter]], None] | None = None,
    ):
        self.hand, self.config = hand, config
        if config.minibatch_frames and not getattr(hand, "memoryless", True):
            raise ValueError(
                "HandLearner: flat minibatches (BCConfig.minibatch_frames) need a memoryless "
                'hand (a "head" readout); this one runs attention blocks over its steps'
            )
        self._params = [p for p in params if p.requires_grad]
        self.optimizer = torch.optim.AdamW(
            self._params,
            lr=config.lr,
            betas=config.betas,
            weight_decay=config.weight_decay,
            foreach=True,  # one fused update of every tensor: also on CPU, where it is not the default
        )
        self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
            self.optimizer,
            T_max=max(1, total_iterations),
            eta_min=config.lr * config.final_lr_ratio,
        )
        self._reduce = reduce_gradients
        #: The last ``config.replay_batches`` batches' BC inputs ([B, T] each, detached).
        self.replay: list[TensorDictBase] = []

    def loss(self, td: TensorDictBase) -> tuple[Tensor, Tensor]:
        pred = self.hand(td.copy())["hand_chunk"]
        return bc_l1(pred, td["demo_chunk"], bc_mask(td))

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """``epochs`` passes of minibatches of whole episodes (of ``batch`` and the kept
        batches); mean loss and grad norm."""
        cfg = self.config
        if batch.ndim != 2:
            raise ValueError(f"HandLearner.update: expected [B, T], got {tuple(batch.batch_size)}")
        # The keys every batch has (the eye's learner may add some to later batches).
        keys = [k for k in batch.keys() if k != "next" and all(k in r.keys() for r in self.replay)]
        current = batch.select(*keys).detach()
        data = torch.cat([current, *(_expand(r.select(*keys), current) for r in self.replay)])
        if cfg.replay_batches > 0:
            self.replay = [_compact(current), *self.replay][: cfg.replay_batches]
        if cfg.minibatch_frames:
            buffer = frame_minibatches(data, cfg.minibatch_frames)
        else:
            buffer = episode_minibatches(data, cfg.minibatch_episodes)
        total, norm, steps = 0.0, 0.0, 0
        for _ in range(cfg.epochs):
            for minibatch in buffer:
                loss, _ = self.loss(minibatch)
                norm += gradient_step(
                    self.optimizer, loss, self._params, cfg.max_grad_norm, self._reduce
                )
                total += float(loss.detach())
                steps += 1
        self.scheduler.step()
        return {
            "bc_loss": total / max(steps, 1),
            "bc_grad_norm": norm / max(steps, 1),
            "bc_lr": self.optimizer.param_groups[0]["lr"],
        }

    def state_dict(self) -> dict:
        return {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "replay": [td.to_dict() for td in self.replay],
        }

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.replay = [
            TensorDict.from_dict(d, auto_batch_size=True, batch_dims=2)
            for d in state.get("replay", [])
        ]


class GazeHold(TensorDictModuleBase):
    """A scripted eye that moves to a fixed gaze and stays there (fixed-gaze and exo baselines).

    Each step it takes the action whose next gaze lies closest to the held one ("stay" once
    there), so from any start it arrives within the paused prefix of an episode.

    Args:
        action_set: the env's eye actions.
        azimuth_deg, elevation_deg: the held gaze.
    """

    def __init__(self, action_set: EyeActionSet, azimuth_deg: float, elevation_deg: float):
        super().__init__()
        self.in_keys, self.out_keys = ["gaze_angles"], ["action"]
        self.register_buffer("deltas", action_set.deltas(dtype=torch.float64), persistent=False)
        self.held = (math.radians(azimuth_deg), math.radians(elevation_deg))

    def goal(self, tensordict: TensorDictBase) -> tuple[Tensor | float, Tensor | float]:
        """Where to look, (azimuth, elevation) in radians (scalars or one per env)."""
        return self.held

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        gaze = tensordict["gaze_angles"].double()
        az, el = (torch.as_tensor(a, dtype=gaze.dtype).unsqueeze(-1) for a in self.goal(tensordict))
        nxt = gaze.unsqueeze(-2) + self.deltas.to(gaze.device)  # (..., n, 2)
        d_az = wrap_angle(nxt[..., 0] - az) * torch.cos(nxt[..., 1])
        d_el = nxt[..., 1] - el
        cost = d_az**2 + d_el**2
        action = cost.argmin(-1)  # ties go to the lowest index: "stay" (0) first
        tensordict["action"] = action
        return tensordict


class TargetTracker(GazeHold):
    """The oracle eye: it reads the demo's target direction (privileged: no learned eye has it)
    and steps its gaze toward it, so it bounds what looking can give the hand ("oracle")."""

    def __init__(self, action_set: EyeActionSet):
        super().__init__(action_set, 0.0, 0.0)
        self.in_keys = ["gaze_angles", "target_direction"]

    def goal(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        return direction_to_angles(tensordict["target_direction"].double())


def fixed_gaze_eye(kind: str, action_set: EyeActionSet) -> GazeHold:
    """The scripted eye of a baseline: "fixed_gaze" (neutral), "exo" (the workspace) or
    "oracle" (tracks the target)."""
    if kind == "oracle":
        return TargetTracker(action_set)
    az, el = HELD_GAZE_DEG[kind]
    return GazeHold(action_set, az, el)


def target_visibility(td: TensorDictBase, pyramid: FovealPyramid) -> tuple[Tensor, Tensor]:
    """Per step, whether the target ("target_direction") lies inside the eye's full view (the
    widest pyramid level) and inside the fovea (the smallest), for any leading dims."""
    gaze = td["gaze_angles"].reshape(-1, 2)
    target = td["target_direction"].reshape(-1, 3)
    shape = td["gaze_angles"].shape[:-1]
    crops = pyramid.crop_sizes
    az, el = gaze[:, 0], gaze[:, 1]
    view = in_view(target, az, el, pyramid.camera, crops[-1]).reshape(shape)
    fovea = in_view(target, az, el, pyramid.camera, crops[0]).reshape(shape)
    return view, fovea

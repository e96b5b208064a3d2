"""The viewer's model: one EyeGym (B = 1) and one eye policy, stepped one decision at a time.

A :class:`GazeSession` knows nothing of the browser. It holds the env, the FoRT policy (a
checkpoint's or an untrained preset's) and the policy's decision for the current observation,
and turns each step into a :class:`Snapshot` of plain numpy arrays for the viewer to draw.

The policy runs once per observation, right after the env produces it, so the snapshot shows
the view and the policy's distribution, value and hand prediction for that same view; the
action is chosen from that distribution when the next step is taken (argmax or sampled, as the
caller asks), unless the caller overrides it (manual control).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor

from eyerl.data import DemoDataset, PanoramaError, default_panorama, list_panoramas, load_panorama
from eyerl.data.frame_cache import FrameSourceKind
from eyerl.envs import ACTION_SETS, make_demo_env, make_search_env
from eyerl.kinematics import UR5e
from eyerl.models import PRESETS as MODELS
from eyerl.models import make_eye_operator
from eyerl.models.fort import FoRT, StepState
from eyerl.models.policy import FoRTTrunk
from eyerl.render import EquirectTextures, sampler_for
from eyerl.train.features import PyramidFeatures
from eyerl.train.loading import load_fort

from .geometry import scaled_camera, transform_points


@dataclass(frozen=True)
class SessionConfig:
    """What the viewer shows and how the env runs.

    Args:
        panorama: an equirect image or a folder of them (search mode); default: the panoramas
            shipped with eyerl, starting with Jordan Pond.
        data: a demo dataset folder; switches to demo mode (the video plays, the arm moves).
        model: FoRT preset of the untrained policy used without a checkpoint.
        action_set: eye action set of the untrained policy ("paper": 9, "release": 25).
        episode_steps: steps before the env resets (demo mode: at most what the longest demo
            allows at ``speedup``).
        paused_steps: demo mode: initial steps with the video held.
        speedup: demo mode: demo frames per env step.
        frames: demo mode: where video frames come from (eyerl.data.make_frame_source).
        panorama_width: working width of search panoramas (height = width / 2).
        view_width: width of the eye-view preview rendered through the eye's camera, pixels.
        target_fov_deg: FOV of the target view when a target is picked by hand.
        trail_length: gazes kept in the trail.
        seed: seeds the env and the action sampling.
    """

    panorama: Path | None = None
    data: Path | None = None
    model: Literal["cpu-demo", "tiny", "paper", "release", "no-fovea"] = "cpu-demo"
    action_set: Literal["paper", "release"] = "paper"
    episode_steps: int = 200
    paused_steps: int = 30
    speedup: float = 2.0
    frames: FrameSourceKind = "cache"
    panorama_width: int = 1024
    view_width: int = 320
    target_fov_deg: float = 30.0
    trail_length: int = 40
    seed: int = 0

    def __post_init__(self) -> None:
        if self.episode_steps < 2 or not 0 <= self.paused_steps < self.episode_steps:
            raise ValueError(
                f"SessionConfig: need episode_steps >= 2 and 0 <= paused_steps < episode_steps, got {self}"
            )
        if self.view_width < 8 or self.trail_length < 1:
            raise ValueError(f"SessionConfig: view_width >= 8 and trail_length >= 1, got {self}")

    @property
    def mode(self) -> Literal["search", "demos"]:
        return "search" if self.data is None else "demos"


@dataclass(frozen=True)
class ArmPose:
    """The UR5e in the world (eye) frame, metres: its stick figure and the current chunk's tool
    paths, demonstrated and (when the policy has a hand) predicted."""

    links: np.ndarray  # (7, 3) DH frame origins, base to tool0
    demo_path: np.ndarray  # (K, 3), the valid steps of the demonstrated chunk
    predicted_path: np.ndarray | None  # (K, 3)


@dataclass(frozen=True)
class Snapshot:
    """Everything the viewer draws for one step. Angles in radians, images uint8 (h, w, 3)."""

    step: int  # env steps since the episode began
    gaze: tuple[float, float]  # (azimuth, elevation)
    view: np.ndarray  # the eye camera's view (preview resolution)
    crops: tuple[np.ndarray, ...]  # the foveal pyramid, fovea first
    trail: np.ndarray  # (n, 2) recent gazes, oldest first
    probs: np.ndarray  # (n_actions,) the policy's distribution for this observation
    value: float  # the policy's value estimate
    last_action: int | None  # the action that led here (None right after a reset)
    reward: float
    target_direction: np.ndarray | None  # (3,) unit vector
    target_radius: float
    target_view: np.ndarray | None
    arm: ArmPose | None
    sphere_key: tuple[int, ...]  # changes when the panorama on the sphere changes


def to_uint8(image: Tensor) -> np.ndarray:
    """(3, h, w) float in [0, 1] -> (h, w, 3) uint8."""
    return (image.detach().float().clamp(0, 1) * 255 + 0.5).byte().permute(1, 2, 0).cpu().numpy()


def equirect_image(textures: EquirectTextures, index: int) -> np.ndarray:
    """The full-resolution panorama ``index`` of prepared textures, (H, W, 3) uint8."""
    lay = textures.layout
    top, m = lay.levels[0], lay.margin
    plane = textures.atlas[:, index, top.y0 + m : top.y0 + m + top.height]
    plane = plane[:, :, top.x0 + m : top.x0 + m + top.width]
    if plane.dtype == torch.uint8:
        return plane.permute(1, 2, 0).cpu().numpy()
    return to_uint8(plane)


class GazeSession:
    """An EyeGym (B = 1) with a FoRT eye policy, stepped by the viewer; see the module docstring."""

    def __init__(self, config: SessionConfig):
        self.config = cfg = config
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.dataset: DemoDataset | None = None
        self.panoramas: list[Path] = []
        if cfg.data is not None:
            self.dataset = DemoDataset.open(cfg.data)
        else:
            self.panoramas = _panorama_files(cfg.panorama)
        self.source = 0  # panorama index (search) or demo episode (demos); see select_source
        self._episode: int | None = None
        self.arm = UR5e() if self.dataset is not None else None
        self.checkpoint: Path | None = None
        self.env: Any = None
        self._install(*self._untrained())

    # -- policy and env ---------------------------------------------------------------------

    def _untrained(self) -> tuple[FoRT, str]:
        cfg = self.config
        n = ACTION_SETS[cfg.action_set].n
        return dataclasses.replace(MODELS[cfg.model], n_actions=n).setup().eval(), cfg.action_set

    def load_policy(self, checkpoint: Path | None) -> None:
        """Switch to a checkpoint's policy (a run directory or checkpoint; None: the untrained
        preset) and restart the episode. Raises (and keeps the current policy) if it can't load."""
        if checkpoint is None:
            fort, action_set = self._untrained()
        else:
            fort, run = load_fort(checkpoint)
            action_set = str(run.get("action_set", "paper"))
        self._install(fort, action_set)
        self.checkpoint = checkpoint

    def _install(self, fort: FoRT, action_set: str) -> None:
        env = self._make_env(fort, action_set)
        if self.env is not None:
            self.env.close()
        self.env, self.fort = env, fort
        self.action_set_name, self.action_set = action_set, ACTION_SETS[action_set]
        # Backbone features cached by crop content: on the action lattice of a still panorama
        # the eye keeps revisiting the same views, and the backbone is most of a CPU step.
        bb = fort.backbone
        self.features = PyramidFeatures(bb, bb.grid**2, bb.channels, max_entries=_cache_entries(bb))
        fort.feature_fn = self.features.features
        self.policy = make_eye_operator(fort, with_hand=self.dataset is not None)
        self._trunk: FoRTTrunk = self.policy.module[0]
        self._memory_before: StepState | None = None
        camera = fort.config.pyramid.camera
        self.view_camera = scaled_camera(camera, self.config.view_width)
        self.view_sampler = sampler_for(self.view_camera)
        self.reset()

    def _make_env(self, fort: FoRT, action_set: str):
        cfg = self.config
        common: dict[str, Any] = dict(
            batch_size=1, seed=cfg.seed, pyramid=fort.config.pyramid, action_set=action_set,
            continuous_start=False,
        )  # fmt: skip
        if self.dataset is None:
            return make_search_env(
                [self.panoramas[self.source]], episode_steps=cfg.episode_steps,
                panorama_width=cfg.panorama_width, **common,
            )  # fmt: skip
        longest = max(self.dataset.frame_counts)
        steps = min(cfg.episode_steps, cfg.paused_steps + math.floor((longest - 1) / cfg.speedup))
        return make_demo_env(
            self.dataset, episode_steps=steps, paused_steps=min(cfg.paused_steps, steps - 1),
            speedup=cfg.speedup, frames_kind=cfg.frames, chunk_length=fort.config.chunk, **common,
        )  # fmt: skip

    @property
    def base(self):
        """The EyeGym under the env's transforms."""
        return self.env.base_env

    @property
    def mode(self) -> Literal["search", "demos"]:
        return self.config.mode

    @property
    def sources(self) -> list[str]:
        """Names of what can be shown: panorama files (search) or playable demo episodes."""
        if self.dataset is None:
            return [p.name for p in self.panoramas]
        names = [e.name for e in self.dataset.meta.episodes]
        return [names[i] for i in self._playable()]

    def _playable(self) -> list[int]:
        counts = self.base.demos.start_counts
        return [i for i in range(len(counts)) if int(counts[i]) > 0]

    @property
    def source_name(self) -> str:
        """The panorama file or demo episode shown now."""
        if self.dataset is None:
            return self.panoramas[self.source].name
        return self.dataset.meta.episodes[int(self.base.demos.episode[0])].name

    @property
    def policy_name(self) -> str:
        if self.checkpoint is None:
            return f"untrained {self.config.model!r} preset (randomly initialised)"
        return str(self.checkpoint)

    # -- episode control --------------------------------------------------------------------

    def reset(self) -> None:
        """Start a new episode (a new start gaze and target; demo mode: the chosen episode)."""
        self.td = self.env.reset()
        if self._episode is not None:
            self.base.demos.episode[0], self.base.demos.start[0] = self._episode, 0
            self.td = self.base.refresh(self.td)
        self.t, self.reward = 0, 0.0
        self.last_action: int | None = None
        self.trail: deque[tuple[float, float]] = deque(maxlen=self.config.trail_length)
        self.trail.append(self._gaze())
        self._decide()

    def select_source(self, index: int) -> None:
        """Show panorama ``index`` (search; rebuilds the env) or demo episode ``index`` of
        :attr:`sources` (demos, played from its start)."""
        n = len(self.sources)
        if not 0 <= index < n:
            raise IndexError(f"select_source: index {index} outside [0, {n})")
        if self.dataset is None:
            self.source = index
            self._install(self.fort, self.action_set_name)
        else:
            self.source = index
            self._episode = self._playable()[index]
            self.reset()

    def set_target(self, azimuth: float, elevation: float) -> None:
        """Search mode: make the view at (azimuth, elevation) rad the target."""
        if self.dataset is not None:
            raise ValueError("demo mode: the target comes from the demonstration")
        angles = torch.tensor([[azimuth, elevation]], dtype=torch.float64)
        zero = torch.zeros(1, dtype=torch.long)
        self.base.set_targets(zero, zero, angles, self.config.target_fov_deg)
        self.td = self.base.refresh(self.td)
        self._decide(again=True)

    # -- stepping ---------------------------------------------------------------------------

    def _decide(self, *, again: bool = False) -> None:
        """Run the policy on the current observation. ``again``: the same step, changed (a new
        target), so the step-mode memory is first rewound to before its first run."""
        if again:
            self._trunk.state = _copy_memory(self._memory_before)
        else:
            self._memory_before = _copy_memory(self._trunk.state)
        with torch.no_grad():
            out = self.policy(self.td.clone(False))
        self.probs = torch.softmax(out["logits"][0].float(), -1).cpu()
        self.value = float(out["state_value"][0, 0])
        self.hand_chunk = out.get("hand_chunk", None)

    def choose(self, deterministic: bool) -> int:
        """The policy's action for the current observation: argmax, or sampled."""
        if deterministic:
            return int(self.probs.argmax())
        return int(torch.multinomial(self.probs, 1, generator=self.generator))

    def step(self, action: int | None = None, *, deterministic: bool = False) -> Snapshot:
        """Take ``action`` (default: the policy's choice) and return the new snapshot; the
        episode restarts after its last step."""
        if action is None:
            action = self.choose(deterministic)
        if not 0 <= action < self.action_set.n:
            raise ValueError(f"step: action {action} outside [0, {self.action_set.n})")
        td = self.td.clone(False)
        td["action"] = torch.tensor([action])
        nxt = self.env.step(td)["next"]
        if bool(nxt["done"].any()):
            self.reset()
        else:
            self.td, self.t = nxt, self.t + 1
            self.last_action, self.reward = action, float(nxt.get("reward", torch.zeros(1)).sum())
            self.trail.append(self._gaze())
            self._decide()
        return self.snapshot()

    def timed_steps(self, n: int, *, deterministic: bool = False) -> float:
        """Take n policy steps; returns steps per second (policy + env + eye-view render)."""
        t0 = time.perf_counter()
        for _ in range(n):
            self.step(deterministic=deterministic)
        return n / (time.perf_counter() - t0)

    # -- what to draw -----------------------------------------------------------------------

    def _gaze(self) -> tuple[float, float]:
        az, el = self.base.gaze_angles()[0].tolist()
        return float(az), float(el)

    def _frame(self) -> Tensor:
        return self.base.demos.frame_at(torch.tensor([self.t]))

    def _textures(self) -> tuple[EquirectTextures, Tensor]:
        if self.dataset is None:
            return self.base.textures, torch.zeros(1, dtype=torch.long)
        return self.base.demos.textures(self._frame())

    def sphere_image(self, width: int = 2048) -> np.ndarray:
        """The panorama (search; from its file, at most ``width`` wide) or the current video
        frame (demos), (H, W, 3) uint8."""
        if self.dataset is None:
            image = load_panorama(self.panoramas[self.source]).permute(1, 2, 0).numpy()
            if image.shape[1] > width:
                image = cv2.resize(image, (width, width // 2), interpolation=cv2.INTER_AREA)
            return image
        textures, index = self._textures()
        return equirect_image(textures, int(index[0]))

    def snapshot(self) -> Snapshot:
        td, (az, el) = self.td, self._gaze()
        textures, index = self._textures()
        view = self.view_sampler(
            textures, torch.tensor([az], dtype=torch.float64),
            torch.tensor([el], dtype=torch.float64), index,
        )[0, 0]  # fmt: skip
        pyramid = td["pyramid"][0]
        target = td["target_direction"][0].double().cpu().numpy()
        has_target = bool(np.linalg.norm(target) > 0.5)
        if self.dataset is None:
            key: tuple[int, ...] = (0, self.source)
            target_view = to_uint8(td["target_view"][0])
        else:
            key, target_view = (1, int(self.base.demos.episode[0]), int(self._frame()[0])), None
        return Snapshot(
            step=self.t,
            gaze=(az, el),
            view=to_uint8(view),
            crops=tuple(to_uint8(c) for c in pyramid),
            trail=np.asarray(self.trail, dtype=np.float64).reshape(-1, 2),
            probs=self.probs.numpy().copy(),
            value=self.value,
            last_action=self.last_action,
            reward=self.reward,
            target_direction=target if has_target else None,
            target_radius=float(td["target_radius"][0, 0]),
            target_view=target_view,
            arm=self._arm_pose(td),
            sphere_key=key,
        )

    def _arm_pose(self, td: TensorDictBase) -> ArmPose | None:
        if self.arm is None or self.dataset is None:
            return None
        T = self.dataset.T_eye_urbase
        demos = self.base.demos
        q = td["demo_joints"][:1].float()  # (1, 7)
        links = transform_points(T, self.arm.link_positions(q[:, :6])[0].double().numpy())
        demo = demos.decode_chunk(td["demo_chunk"][:1].float(), q)[0]
        valid = td["demo_chunk_valid"][0].cpu().numpy()
        demo_path = transform_points(T, self.arm.tool_position(demo[:, :6]).double().numpy())
        predicted = None
        if self.hand_chunk is not None:
            pred = demos.decode_chunk(self.hand_chunk[:1].float(), q)[0]
            predicted = transform_points(T, self.arm.tool_position(pred[:, :6]).double().numpy())
        return ArmPose(links, demo_path[valid], predicted)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


def _cache_entries(backbone, budget_bytes: int = 256 << 20) -> int:
    """Feature-cache entries (crops) that fit ``budget_bytes`` for this backbone."""
    return max(16, budget_bytes // (4 * backbone.grid**2 * backbone.channels))


def _copy_memory(state: StepState | None) -> StepState | None:
    """A copy of FoRT's step-mode memory that later steps don't change (they replace its
    tensors rather than write into them)."""
    if state is None:
        return None
    return dataclasses.replace(
        state,
        history={k: list(v) for k, v in state.history.items()},
        valid=dict(state.valid),
    )


def _panorama_files(panorama: Path | None) -> list[Path]:
    """The panoramas to offer: a folder's, or a file's folder's with that file first."""
    if panorama is None:
        panorama = default_panorama()
    p = Path(panorama)
    if p.is_dir():
        return list_panoramas(p)
    if not p.is_file():
        raise PanoramaError(f"{p}: no such panorama file or folder")
    try:
        others = [f for f in list_panoramas(p.parent) if f.resolve() != p.resolve()]
    except PanoramaError:
        others = []
    return [p, *others]


__all__ = ["ArmPose", "GazeSession", "SessionConfig", "Snapshot", "equirect_image", "to_uint8"]

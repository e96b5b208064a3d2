"""EyeGym's demo mode: B environments each play a clip of a demo dataset.

An episode starts at a random demo time (uniform over every (episode, frame) from which the
episode cannot run past the demo's end), holds the video for ``paused_steps`` steps (the eye
may search; "paused" is set and the hand is not supervised), then advances ``speedup`` demo
frames per step (paper: 2x on 30 fps data, a 15 Hz env). At env step s the env shows frame

    f(s) = start + floor(max(0, s - paused_steps) * speedup)

and carries the demonstration at that frame (keys added to EyeGym's in this mode):

- "proprio" (B, 7): the demonstrated state (6 joints, gripper), normalised by the dataset's
  statistics (:class:`eyerl.data.stats.ChunkCodec`);
- "demo_joints" (B, 7) float32: the same state unnormalised (rad; gripper 0..1), which
  relative chunks are offsets from;
- "demo_chunk" (B, K, 7): the normalised chunk of the K next frames f+1 .. f+K, absolute or
  relative per the dataset (or the config);
- "demo_chunk_valid" (B, K) bool: False for rows past the demo's last frame (they repeat the
  last row). The BC loss mask is ``demo_chunk_valid & ~paused``;
- "target_direction", "target_radius": from the dataset's per-frame annotations (zeros when
  it has none). "target_view" is zeros: demos carry no target image.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from jaxtyping import Float, Int
from torch import Tensor

from eyerl.data.demos import DemoDataset
from eyerl.data.frame_cache import FrameSourceKind, make_frame_source
from eyerl.data.frames import FrameSource
from eyerl.data.stats import Parameterization
from eyerl.data.video import DatasetError
from eyerl.render import EquirectTextures, gaze_direction


@dataclass(frozen=True)
class DemoModeConfig:
    """How EyeGym plays demos.

    Args:
        speedup: demo frames the video advances per env step (paper: 2.0).
        chunk_length: K; None takes the dataset's.
        parameterization: "absolute" or "relative" chunks; None takes the dataset's.
        frames: where frames come from: "memory" (decoded up front; small data), "cache" (the
            memory-mapped atlas cache, built on first use) or "stream" (decode on the fly).
        frame_width: working width of the frames (height = width / 2); None: the videos' own.
        cache_dir: where the frame cache lives; None: the user cache dir (``EYERL_CACHE``).
    """

    speedup: float = 2.0
    chunk_length: int | None = None
    parameterization: Parameterization | None = None
    frames: FrameSourceKind = "cache"
    frame_width: int | None = None
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        if not self.speedup > 0:
            raise ValueError(f"DemoModeConfig: speedup must be > 0, got {self.speedup}")
        if self.chunk_length is not None and self.chunk_length < 1:
            raise ValueError(f"DemoModeConfig: chunk_length must be >= 1, got {self.chunk_length}")
        if self.frame_width is not None and (self.frame_width < 16 or self.frame_width % 2):
            raise ValueError(
                f"DemoModeConfig: frame_width must be even and >= 16, got {self.frame_width}"
            )


class DemoPlayback:
    """Per-env playback state and the demonstration at each env's current frame.

    Args:
        dataset: the demos (a folder or an opened :class:`DemoDataset`).
        config: :class:`DemoModeConfig`.
        episode_steps, paused_steps: EyeGym's episode length and paused prefix.
        batch_size: B.
        device: where observations live.
        frames: a prepared frame source (else one is made per ``config.frames``).
    """

    def __init__(
        self,
        dataset: DemoDataset | str | Path,
        config: DemoModeConfig,
        *,
        episode_steps: int,
        paused_steps: int,
        batch_size: int,
        device: torch.device,
        frames: FrameSource | None = None,
    ):
        self.dataset = dataset if isinstance(dataset, DemoDataset) else DemoDataset.open(dataset)
        self.config, self.paused_steps, self.device = config, paused_steps, device
        self.codec = self.dataset.codec(config.parameterization, config.chunk_length)
        self.K = self.codec.stats.chunk_length
        counts = torch.tensor(self.dataset.frame_counts, dtype=torch.long)
        self.counts = counts
        self.offsets = torch.cumsum(counts, 0) - counts
        self.states = torch.cat([torch.from_numpy(t.states) for t in self.dataset.episodes])
        tg = [t.targets for t in self.dataset.episodes]
        self.targets = (
            torch.cat([torch.from_numpy(t) for t in tg]) if all(t is not None for t in tg) else None
        )
        # Frames the video advances over a whole episode (observations of steps 0..episode_steps).
        self.advance = math.floor((episode_steps - paused_steps) * config.speedup)
        starts = (counts - self.advance).clamp_min(0)  # valid start frames per episode
        short = [self.dataset.meta.episodes[i].name for i in range(len(counts)) if starts[i] == 0]
        if len(short) == len(counts):
            raise DatasetError(
                f"{self.dataset.root}: every episode is shorter than an env episode needs "
                f"({self.advance + 1} frames); lower episode_steps or speedup"
            )
        if short:
            warnings.warn(
                f"demo mode: skipping episodes too short for {self.advance + 1} frames: {short}",
                stacklevel=2,
            )
        self.start_counts = starts
        if frames is None:
            w = config.frame_width
            size = (w, w // 2) if w else None
            frames = make_frame_source(
                self.dataset,
                config.frames,
                slots=batch_size,
                size=size,
                cache_dir=config.cache_dir,
                device=device,
                stride=max(1, round(config.speedup)),
            )
        if frames.frame_counts != self.dataset.frame_counts:
            raise DatasetError(
                f"demo mode: the frame source's frame counts do not match {self.dataset.root}"
            )
        self.frames = frames
        self.episode = torch.zeros(batch_size, dtype=torch.long)
        self.start = torch.zeros(batch_size, dtype=torch.long)

    def draw_starts(self, n: int, rng: torch.Generator) -> tuple[Tensor, Tensor]:
        """(episode (n,), start frame (n,)), uniform over every valid start of every episode."""
        flat = torch.randint(int(self.start_counts.sum()), (n,), generator=rng)
        ends = torch.cumsum(self.start_counts, 0)
        episode = torch.searchsorted(ends, flat, right=True)
        return episode, flat - (ends[episode] - self.start_counts[episode])

    def reset_rows(self, rows: Tensor, rng: torch.Generator) -> None:
        self.episode[rows], self.start[rows] = self.draw_starts(len(rows), rng)

    def frame_at(self, step: Int[Tensor, " B"]) -> Int[Tensor, " B"]:
        """Demo frame each env shows at its env step."""
        moving = (step - self.paused_steps).clamp_min(0).double()
        return self.start + torch.floor(moving * self.config.speedup).long()

    def textures(self, frame: Int[Tensor, " B"]) -> tuple[EquirectTextures, Int[Tensor, " B"]]:
        return self.frames.textures(self.episode, frame)

    def observe(self, frame: Int[Tensor, " B"]) -> dict[str, Tensor]:
        """The demonstration keys for each env's current frame (module docstring)."""
        dev = self.device
        g = self.offsets[self.episode] + frame  # global row
        last = self.offsets[self.episode] + self.counts[self.episode] - 1
        rows = g[:, None] + 1 + torch.arange(self.K)  # (B, K)
        valid = rows <= last[:, None]
        state = self.states[g]
        chunk = self.states[torch.minimum(rows, last[:, None])]
        out = {
            "proprio": self.codec.normalize_state(state).float().to(dev),
            "demo_joints": state.float().to(dev),
            "demo_chunk": self.codec.encode(chunk, state).float().to(dev),
            "demo_chunk_valid": valid.to(dev),
        }
        if self.targets is not None:
            t = self.targets[g]
            out["target_direction"] = gaze_direction(t[:, 0], t[:, 1]).float().to(dev)
            out["target_radius"] = t[:, 2:3].float().to(dev)
        else:
            out["target_direction"] = torch.zeros(len(g), 3, device=dev)
            out["target_radius"] = torch.zeros(len(g), 1, device=dev)
        return out

    def decode_chunk(
        self, actions: Float[Tensor, "B K 7"], demo_joints: Float[Tensor, "B 7"]
    ) -> Float[Tensor, "B K 7"]:
        """Normalised chunk actions (a policy's or "demo_chunk") -> joint states (rad)."""
        return self.codec.decode(actions, demo_joints)

    def close(self) -> None:
        self.frames.close()

"""Frame sources: the equirect frames B demo-playing environments show, ready for the sampler.

Every source answers one call, ``textures(episode, frame) -> (EquirectTextures, index)``:
render env b's view with ``sampler(textures, azimuth, elevation, index)`` (``index[b]`` picks
its texture). Frames are prepared as uint8 mip atlases (:func:`eyerl.render.texture.build_atlas`,
about 5x the frame's own bytes), since building one costs 3 ms (256x128) to 70 ms (1280x640).

- :class:`AtlasFrames` holds the atlases of every frame of every episode: in memory
  (:meth:`AtlasFrames.from_videos`, for tests and small data) or memory-mapped from a cache
  file built once per working resolution (:func:`open_frame_cache`, the training path). A step
  then costs no decoding at all.
- :class:`StreamingFrames` decodes on the fly: one sequential reader per environment
  (:class:`eyerl.data.video.VideoReader`, or torchcodec on CUDA when it is installed) and a
  thread pool that decodes and prepares each environment's next frames while the env steps.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal

import numpy as np
import torch
from jaxtyping import Int, UInt8
from torch import Tensor

from eyerl.data.video import DatasetError, VideoReader, resize_frame
from eyerl.render.texture import AtlasLayout, EquirectTextures, build_atlas

Decoder = Literal["auto", "pyav", "torchcodec"]


def frame_atlas(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB frame -> its (3, atlas_h, atlas_w) uint8 mip atlas."""
    return build_atlas(torch.from_numpy(rgb).permute(2, 0, 1), keep_uint8=True)[1]


class FrameSource(abc.ABC):
    """Delivers the frames (episode[b], frame[b]) of B environments as sampler textures.

    Attributes:
        frame_counts: frames of each episode.
        size: (width, height) of the working resolution.
    """

    frame_counts: list[int]
    size: tuple[int, int]

    @property
    def layout(self) -> AtlasLayout:
        return AtlasLayout.for_size(*self.size)

    def check(self, episode: Tensor, frame: Tensor) -> None:
        counts = torch.as_tensor(self.frame_counts)
        if episode.ndim != 1 or frame.shape != episode.shape:
            raise ValueError(
                f"frame source: episode and frame must be (B,), got {episode.shape}, {frame.shape}"
            )
        if bool((episode < 0).any() or (episode >= len(counts)).any()):
            raise IndexError(f"frame source: episode out of range: {episode.tolist()}")
        if bool((frame < 0).any() or (frame >= counts[episode]).any()):
            raise IndexError(f"frame source: frame out of range: {frame.tolist()}")

    @abc.abstractmethod
    def textures(
        self, episode: Int[Tensor, " B"], frame: Int[Tensor, " B"]
    ) -> tuple[EquirectTextures, Int[Tensor, " B"]]:
        """Textures holding every env's frame, and the (B,) texture index of each."""

    def close(self) -> None:  # noqa: B027 (optional hook)
        """Release readers and threads."""


class AtlasFrames(FrameSource):
    """All frames' atlases in one (C, N, atlas_h, atlas_w) uint8 tensor, N = total frames:
    in memory or a memory-mapped cache file (the same code; the OS pages a cache in)."""

    def __init__(self, atlas: Tensor, frame_counts: Sequence[int], size: tuple[int, int]):
        self.size = (int(size[0]), int(size[1]))
        self.frame_counts = [int(n) for n in frame_counts]
        lay = self.layout
        if tuple(atlas.shape) != (3, sum(self.frame_counts), lay.atlas_height, lay.atlas_width):
            raise DatasetError(
                f"frame atlas: expected shape {(3, sum(self.frame_counts), lay.atlas_height, lay.atlas_width)},"
                f" got {tuple(atlas.shape)}"
            )
        self._textures = EquirectTextures(lay, atlas)
        self._offsets = torch.tensor(
            [0, *np.cumsum(self.frame_counts)[:-1].tolist()], dtype=torch.long
        )

    @classmethod
    def from_videos(
        cls,
        videos: Sequence[UInt8[Tensor, "T 3 H W"]],
        *,
        device: torch.device | str = "cpu",
    ) -> AtlasFrames:
        """In-memory source from per-episode uint8 frame tensors (T, 3, H, W) of one size."""
        if not videos:
            raise ValueError("AtlasFrames.from_videos: no episodes")
        _, _, h, w = videos[0].shape
        if any(v.shape[1:] != (3, h, w) or v.dtype != torch.uint8 for v in videos):
            raise ValueError(
                "AtlasFrames.from_videos: every episode must be (T, 3, H, W) uint8 of one size"
            )
        lay = AtlasLayout.for_size(w, h)
        n = sum(len(v) for v in videos)
        atlas = torch.empty(3, n, lay.atlas_height, lay.atlas_width, dtype=torch.uint8)
        i = 0
        for v in videos:
            for f in v:
                atlas[:, i] = torch.from_numpy(build_atlas(f, keep_uint8=True)[1])
                i += 1
        return cls(atlas.to(device), [len(v) for v in videos], (w, h))

    def to(self, device: torch.device | str) -> AtlasFrames:
        return AtlasFrames(self._textures.atlas.to(device), self.frame_counts, self.size)

    @property
    def atlas(self) -> Tensor:
        return self._textures.atlas

    def textures(
        self, episode: Int[Tensor, " B"], frame: Int[Tensor, " B"]
    ) -> tuple[EquirectTextures, Int[Tensor, " B"]]:
        episode, frame = episode.cpu().long(), frame.cpu().long()
        self.check(episode, frame)
        return self._textures, self._offsets[episode] + frame


class _TorchCodecReader:
    """Random frame access through torchcodec (used only when installed and asked for / on CUDA)."""

    def __init__(self, path: str, size: tuple[int, int] | None, device: str):
        from torchcodec.decoders import VideoDecoder  # optional dependency

        self._decoder = VideoDecoder(str(path), device=device, dimension_order="NHWC")
        self.size = size

    def read(self, index: int) -> np.ndarray:
        rgb = self._decoder.get_frames_at([index]).data[0].cpu().numpy()
        return resize_frame(rgb, self.size)

    def close(self) -> None:
        pass


def _torchcodec_available() -> bool:
    try:
        import torchcodec.decoders  # noqa: F401
    except Exception:  # ImportError, or a missing FFmpeg library raised as OSError/RuntimeError
        return False
    return True


class StreamingFrames(FrameSource):
    """Decode on demand: one sequential reader per environment slot, with prefetch.

    After each request the source guesses every slot's next frames (the same stride again,
    or ``stride`` right after a reset or while paused) and decodes and prepares them in a thread pool while the env renders and steps; a slot that
    asks for something else (a reset) is served synchronously, all slots in parallel.

    Args:
        videos: one video file per episode.
        frame_counts: frames of each episode.
        size: (width, height) working resolution frames are resized to.
        slots: B, the number of environments; env b always uses slot b.
        prefetch: frames prepared ahead per slot.
        stride: the frames a slot usually advances per request (demo mode: the speed-up), used
            until a slot has shown two frames of a clip; None waits for those two.
        workers: decoding threads (default: the CPU count).
        decoder: "pyav", "torchcodec" (needs the package), or "auto" (torchcodec only on CUDA).
        device: where the textures live.
    """

    def __init__(
        self,
        videos: Sequence[os.PathLike | str],
        frame_counts: Sequence[int],
        size: tuple[int, int],
        slots: int,
        *,
        prefetch: int = 2,
        stride: int | None = None,
        workers: int | None = None,
        decoder: Decoder = "auto",
        device: torch.device | str = "cpu",
    ):
        if len(videos) != len(frame_counts):
            raise ValueError("StreamingFrames: one frame count per video")
        self.videos = [os.fspath(v) for v in videos]
        self.frame_counts = [int(n) for n in frame_counts]
        self.size = (int(size[0]), int(size[1]))
        self.prefetch = max(0, prefetch)
        self.stride = stride
        self.device = torch.device(device)
        if decoder == "auto":
            decoder = (
                "torchcodec" if self.device.type == "cuda" and _torchcodec_available() else "pyav"
            )
        elif decoder == "torchcodec" and not _torchcodec_available():
            raise DatasetError(
                "StreamingFrames: decoder 'torchcodec' asked for but torchcodec is not installed"
            )
        self.decoder = decoder
        lay = self.layout
        atlas = torch.zeros(
            3, slots, lay.atlas_height, lay.atlas_width, dtype=torch.uint8, device=self.device
        )
        self._textures = EquirectTextures(lay, atlas)
        self._pool = ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1)
        self._readers: list[tuple[int, VideoReader | _TorchCodecReader] | None] = [None] * slots
        self._shown: list[tuple[int, int] | None] = [None] * slots
        self._ready: list[dict[tuple[int, int], np.ndarray]] = [{} for _ in range(slots)]
        self._pending: list[Future | None] = [None] * slots
        self.prefetched = 0  # frames served from the prefetch
        self.decoded_on_demand = 0  # frames a request had to wait for (resets, seeks)

    def _reader(self, slot: int, episode: int) -> VideoReader | _TorchCodecReader:
        held = self._readers[slot]
        if held is not None and held[0] == episode:
            return held[1]
        if held is not None:
            held[1].close()
        reader: VideoReader | _TorchCodecReader
        if self.decoder == "torchcodec":
            reader = _TorchCodecReader(self.videos[episode], self.size, str(self.device))
        else:
            reader = VideoReader(self.videos[episode], size=self.size, threads=1)
        self._readers[slot] = (episode, reader)
        return reader

    def _load(
        self, slot: int, episode: int, frames: list[int]
    ) -> dict[tuple[int, int], np.ndarray]:
        reader = self._reader(slot, episode)
        return {(episode, f): frame_atlas(reader.read(f)) for f in frames}

    def _collect(self, slot: int) -> None:
        fut = self._pending[slot]
        if fut is not None:
            self._pending[slot] = None
            self._ready[slot].update(fut.result())

    def textures(
        self, episode: Int[Tensor, " B"], frame: Int[Tensor, " B"]
    ) -> tuple[EquirectTextures, Int[Tensor, " B"]]:
        episode, frame = episode.cpu().long(), frame.cpu().long()
        self.check(episode, frame)
        wanted = list(zip(episode.tolist(), frame.tolist(), strict=True))
        if len(wanted) != len(self._shown):
            raise ValueError(
                f"StreamingFrames: built for {len(self._shown)} slots, asked for {len(wanted)}"
            )
        misses: dict[int, Future] = {}
        for b, key in enumerate(wanted):
            if key == self._shown[b]:
                continue
            if key not in self._ready[b]:
                self._collect(b)
            if key not in self._ready[b]:
                misses[b] = self._pool.submit(self._load, b, key[0], [key[1]])
        for b, fut in misses.items():
            self._ready[b].update(fut.result())
        self.decoded_on_demand += len(misses)
        self.prefetched += sum(1 for b, key in enumerate(wanted) if key != self._shown[b]) - len(
            misses
        )
        for b, key in enumerate(wanted):
            previous = self._shown[b]
            if key != previous:
                self._textures.atlas[:, b].copy_(torch.from_numpy(self._ready[b][key]))
                self._shown[b] = key
            self._ready[b] = {
                k: v for k, v in self._ready[b].items() if k[0] == key[0] and k[1] > key[1]
            }
            moved = previous is not None and previous[0] == key[0] and key[1] > previous[1]
            stride = key[1] - previous[1] if moved else (self.stride or 0)  # type: ignore[index]
            if stride > 0 and self._pending[b] is None and self.prefetch:
                ahead = [key[1] + stride * i for i in range(1, self.prefetch + 1)]
                ahead = [
                    f
                    for f in ahead
                    if f < self.frame_counts[key[0]] and (key[0], f) not in self._ready[b]
                ]
                if ahead:
                    self._pending[b] = self._pool.submit(self._load, b, key[0], ahead)
        return self._textures, torch.arange(len(wanted))

    def close(self) -> None:
        for b in range(len(self._pending)):
            fut = self._pending[b]
            if fut is not None:
                fut.cancel()
        self._pool.shutdown(wait=True)
        for held in self._readers:
            if held is not None:
                held[1].close()
        self._readers = [None] * len(self._readers)

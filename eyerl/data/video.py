"""Equirectangular video I/O with PyAV: probing, exact frame counts, sequential reads, encoding.

Frames are (H, W, 3) uint8 RGB numpy arrays. Frame ``i`` is the i-th frame in presentation
order; a reader finds it from the frame's timestamp (``round((pts - start) * fps)``), so the
videos are assumed to have a constant frame rate, as 360 cameras and our writers produce.
Every failure is a :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

#: Seek instead of decoding forward when the wanted frame is more than this many frames ahead.
SEEK_AHEAD_FRAMES = 90


class DatasetError(ValueError):
    """A dataset, video or log that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class VideoInfo:
    """What a video's header says: size (px), frame rate (Hz), codec, and the frame count the
    container declares (0 when it declares none, as WebM does)."""

    width: int
    height: int
    fps: float
    codec: str
    declared_frames: int


def _open(path: Path) -> av.container.InputContainer:
    if not path.is_file():
        raise DatasetError(f"{path}: no such video file")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError, UnicodeDecodeError) as err:
        raise DatasetError(
            f"{path}: cannot be opened as a video (truncated or corrupt?): {err}"
        ) from None
    if not container.streams.video:
        container.close()
        raise DatasetError(f"{path}: holds no video stream")
    return container


def probe_video(path: str | Path) -> VideoInfo:
    """Read a video's header (cheap: decodes nothing)."""
    path = Path(path)
    with _open(path) as container:
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate
        if not rate or float(rate) <= 0:
            raise DatasetError(f"{path}: the video declares no frame rate")
        return VideoInfo(
            int(stream.width),
            int(stream.height),
            float(rate),
            stream.codec_context.name,
            int(stream.frames or 0),
        )


def count_frames(path: str | Path, *, decode: bool = False) -> int:
    """Frames in a video: packets demuxed (reads the file, decodes nothing), or with ``decode``
    every frame decoded, which also proves the stream decodes (a corrupt one raises)."""
    path = Path(path)
    with _open(path) as container:
        stream = container.streams.video[0]
        try:
            if decode:
                stream.thread_type = "AUTO"
                return sum(1 for _ in container.decode(stream))
            return sum(1 for p in container.demux(stream) if p.size > 0)
        except av.error.FFmpegError as err:
            raise DatasetError(f"{path}: the video stream is corrupt: {err}") from None


def resize_frame(frame: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """(H, W, 3) uint8 -> (height, width, 3) for ``size = (width, height)`` (area filter when
    shrinking, bilinear when growing); ``None`` or the frame's own size returns it unchanged."""
    if size is None or (frame.shape[1], frame.shape[0]) == tuple(size):
        return frame
    shrink = size[0] < frame.shape[1]
    return cv2.resize(frame, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


class VideoReader:
    """Sequential random access to one video: ``read(i)`` decodes forward from the last frame
    read, and seeks (to the keyframe before ``i``) only to go back or jump far ahead.

    Args:
        path: the video file.
        size: optional (width, height) every frame is resized to.
        threads: decoder threads (0: FFmpeg's choice).
    """

    def __init__(self, path: str | Path, *, size: tuple[int, int] | None = None, threads: int = 0):
        self.path = Path(path)
        self.size = size
        self._container = _open(self.path)
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        if threads:
            self._stream.codec_context.thread_count = threads
        rate = self._stream.average_rate or self._stream.guessed_rate
        self.fps = float(rate) if rate else 0.0
        if self.fps <= 0:
            raise DatasetError(f"{self.path}: the video declares no frame rate")
        tb = self._stream.time_base
        self._time_base = Fraction(tb) if tb is not None else Fraction(1, 1)
        start = self._stream.start_time
        self._start = int(start) if start is not None else 0
        self._frames: Iterator[av.VideoFrame] | None = None
        self._next = 0  # index of the frame the iterator yields next

    def _index(self, frame: av.VideoFrame) -> int:
        if frame.pts is None:
            return self._next
        return round(float((frame.pts - self._start) * self._time_base) * self.fps)

    def _restart(self, index: int) -> None:
        if index > 0:
            target = self._start + math.floor(index / self.fps / self._time_base)
            self._container.seek(target, stream=self._stream, backward=True, any_frame=False)
        else:
            self._container.seek(self._start, stream=self._stream, backward=True)
        self._frames = self._container.decode(self._stream)
        self._next = -1  # unknown until the first frame's timestamp

    def _decode_to(self, index: int) -> tuple[np.ndarray | None, bool]:
        """Decode forward to frame ``index``: (the frame or None, whether the stream passed it)."""
        assert self._frames is not None
        for frame in self._frames:
            i = self._index(frame)
            self._next = i + 1
            if i == index:
                return resize_frame(frame.to_ndarray(format="rgb24"), self.size), False
            if i > index:
                return None, True
        self._frames = None  # exhausted
        return None, False

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB (resized to ``size``)."""
        if index < 0:
            raise IndexError(f"{self.path}: frame {index} < 0")
        if self._frames is None or index < self._next or index - self._next > SEEK_AHEAD_FRAMES:
            self._restart(index)
        try:
            frame, passed = self._decode_to(index)
            if passed:  # the seek landed past it (odd keyframe timestamps): decode from the start
                self._restart(0)
                frame, passed = self._decode_to(index)
        except av.error.FFmpegError as err:
            raise DatasetError(f"{self.path}: decoding frame {index} failed: {err}") from None
        if frame is None:
            raise DatasetError(f"{self.path}: has no frame {index} (it ends at frame {self._next})")
        return frame

    def close(self) -> None:
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_frames(path: str | Path, *, size: tuple[int, int] | None = None) -> Iterator[np.ndarray]:
    """Every frame of a video in order, as (H, W, 3) uint8 RGB (resized to ``size``)."""
    path = Path(path)
    with _open(path) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for frame in container.decode(stream):
                yield resize_frame(frame.to_ndarray(format="rgb24"), size)
        except av.error.FFmpegError as err:
            raise DatasetError(f"{path}: the video stream is corrupt: {err}") from None


class VideoWriter:
    """Encode RGB frames to an H.264 MP4 (yuv420p, constant frame rate).

    Args:
        path: output file (``.mp4``).
        fps: frame rate (Hz).
        width, height: frame size in pixels (even numbers, as yuv420p needs).
        crf: x264 quality (0 lossless ... 51; 18 is visually lossless).
    """

    def __init__(self, path: str | Path, fps: float, width: int, height: int, *, crf: int = 18):
        if width % 2 or height % 2:
            raise ValueError(f"VideoWriter: width and height must be even, got {width}x{height}")
        self.path = Path(path)
        self.width, self.height = width, height
        self._container = av.open(str(self.path), "w")
        rate = Fraction(fps).limit_denominator(1001)
        self._stream = self._container.add_stream("libx264", rate=rate)
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(crf), "preset": "veryfast"}
        # A keyframe every second: envs start clips at random frames, and a seek decodes from
        # the keyframe before it.
        self._stream.codec_context.gop_size = max(1, round(fps))
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one (height, width, 3) uint8 RGB frame."""
        if rgb.shape != (self.height, self.width, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"{self.path}: frames must be ({self.height}, {self.width}, 3) uint8, got "
                f"{rgb.shape} {rgb.dtype}"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def default_video() -> Path:
    """The Bled Lake 360 timelapse shipped with eyerl (1280x640 VP9, 254 frames, CC BY 3.0)."""
    return (
        Path(__file__).resolve().parent.parent / "assets" / "videos" / "bled_lake_360_1280x640.webm"
    )

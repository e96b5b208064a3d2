"""Synchronising a joint log with a 360 video by the wrist "wiggle".

At the start of a raw capture the operator oscillates one wrist joint (``WiggleSync.joint``,
0-based; default 4, wrist 2, "joint 5"). That motion shows twice: as the joint's speed in the
log, and as image motion in the video. Both are turned into a motion-magnitude signal on the
video's frame grid:

- log: ``|dq/dt|`` of the wiggle joint, resampled at the video's frame rate, over the wiggle
  (the first stretch of the log's first ``search_s`` seconds where the joint moves faster than
  ``threshold`` of its peak speed, gaps under ``gap_s`` bridged), padded by ``pad_s``;
- video: the mean absolute difference of consecutive grey frames (downscaled to
  ``motion_width``), which measures the motion between frames i-1 and i, i.e. at time
  (i - 1/2) / fps.

The template (log) slides along the video signal; the lag of the largest normalised cross-
correlation, refined to a fraction of a frame by a parabola through the peak, gives the offset
``log_time = video_time + offset``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from eyerl.data.video import DatasetError, iter_frames, probe_video


@dataclass(frozen=True)
class WiggleSync:
    """Settings of the wiggle synchronisation (module docstring); times in seconds.

    Args:
        joint: 0-based index of the wiggled joint (4: wrist 2).
        search_s: the wiggle starts within this long of the log's start; the video is searched
            over this long plus the wiggle's length.
        threshold: share of the peak joint speed that counts as moving.
        gap_s: pauses shorter than this belong to the wiggle.
        pad_s: still time kept on both sides of the wiggle in the template.
        motion_width: width (px) frames are shrunk to for the motion signal.
    """

    joint: int = 4
    search_s: float = 20.0
    threshold: float = 0.2
    gap_s: float = 0.5
    pad_s: float = 0.5
    motion_width: int = 128

    def __post_init__(self) -> None:
        if not 0 <= self.joint < 6 or self.search_s <= 0 or not 0 < self.threshold < 1:
            raise ValueError(
                f"WiggleSync: need 0 <= joint < 6, search_s > 0, 0 < threshold < 1: {self}"
            )


def video_motion(path: Path, seconds: float, width: int) -> np.ndarray:
    """(M,) motion per frame over the first ``seconds``: m[i] = mean |grey_i - grey_{i-1}|, m[0] = 0."""
    info = probe_video(path)
    n = int(np.ceil(seconds * info.fps)) + 1
    size = (width, max(2, width // 2))
    out, prev = [], None
    for i, rgb in enumerate(iter_frames(path, size=size)):
        if i >= n:
            break
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        out.append(0.0 if prev is None else float(np.abs(grey - prev).mean()))
        prev = grey
    return np.asarray(out)


def wiggle_template(
    t: np.ndarray, q: np.ndarray, fps: float, cfg: WiggleSync
) -> tuple[float, np.ndarray]:
    """(start time s, joint speed |dq/dt| on a 1/fps grid from it) around the log's wiggle."""
    grid = np.arange(t[0], t[-1], 1 / fps)
    speed = np.abs(np.gradient(np.interp(grid, t, q[:, cfg.joint]))) * fps
    head = speed[: int(cfg.search_s * fps)]
    if len(head) < 3 or head.max() <= 1e-6:
        raise DatasetError(
            f"no wiggle: joint {cfg.joint} does not move in the log's first {cfg.search_s} s"
        )
    moving = np.nonzero(head > cfg.threshold * head.max())[0]
    start = end = int(moving[0])
    for i in moving[1:]:
        if (i - end) / fps > cfg.gap_s:
            break
        end = int(i)
    pad = round(cfg.pad_s * fps)
    a, b = max(0, start - pad), min(len(speed), end + pad + 1)
    return float(grid[a]), speed[a:b]


def best_lag(template: np.ndarray, signal: np.ndarray, *, min_score: float = 0.5) -> float:
    """Lag (fractional samples) where ``template`` best matches ``signal`` (normalised cross-
    correlation); a DatasetError when no lag scores ``min_score``."""
    k = len(template)
    if len(signal) < k + 1:
        raise DatasetError(
            f"the video signal ({len(signal)} frames) is shorter than the wiggle ({k})"
        )
    tz = template - template.mean()
    tz /= np.linalg.norm(tz) + 1e-12
    windows = np.lib.stride_tricks.sliding_window_view(signal, k)
    wz = windows - windows.mean(axis=1, keepdims=True)
    ncc = (wz @ tz) / (np.linalg.norm(wz, axis=1) + 1e-12)
    i = int(np.argmax(ncc))
    if ncc[i] < min_score:
        raise DatasetError(
            f"no motion in the video matches the wiggle (best correlation {ncc[i]:.2f} < {min_score})"
        )
    if 0 < i < len(ncc) - 1:  # parabola through the peak and its neighbours
        y0, y1, y2 = ncc[i - 1], ncc[i], ncc[i + 1]
        denom = y0 - 2 * y1 + y2
        if abs(denom) > 1e-12:
            return i + 0.5 * (y0 - y2) / denom
    return float(i)


def find_offset(video: Path, t: np.ndarray, q: np.ndarray, cfg: WiggleSync | None = None) -> float:
    """Offset (s) with ``log_time = video_time + offset`` for a log (t (N,) s, q (N, 6) rad)."""
    cfg = cfg or WiggleSync()
    fps = probe_video(video).fps
    try:
        start, template = wiggle_template(t, q, fps, cfg)
    except DatasetError as err:
        raise DatasetError(f"{video}: cannot sync: {err}") from None
    motion = video_motion(video, cfg.search_s + len(template) / fps, cfg.motion_width)
    if len(motion) > 1:
        motion[0] = motion[1]
    # The template's still padding may start before the video: pad the video's front alike.
    pad = round(cfg.pad_s * fps)
    padded = np.concatenate((np.full(pad, motion[0] if len(motion) else 0.0), motion))
    try:
        lag = best_lag(template, padded) - pad
    except DatasetError as err:
        raise DatasetError(f"{video}: cannot sync: {err}") from None
    # Template sample 0 is the speed at log time `start`; motion sample `lag` is at video time
    # (lag - 1/2) / fps.
    return start - (lag - 0.5) / fps

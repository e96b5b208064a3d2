"""Builders of tiny inputs for the dataset tests (256x128 videos, a few seconds)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from eyerl.data import VideoWriter

W, H = 256, 128
#: Frames per episode of the LeRobot tests' source dataset, and its video feature.
N = 90
KEY = "observation.images.equirect"


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (dB) of two uint8 images or stacks."""
    mse = ((a.astype(np.float64) - b.astype(np.float64)) ** 2).mean()
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


def textured_frames(n: int, seed: int = 0) -> np.ndarray:
    """(n, H, W, 3) uint8 frames with texture and a moving bar, so every frame differs."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 0)
    out = np.repeat(base[None], n, axis=0)
    for i in range(n):
        x = (7 * i) % (W - 12)
        out[i, 20:100, x : x + 12] = (240, 40, 40)
    return out


def write_video(path: Path, frames: np.ndarray, fps: float = 30.0) -> Path:
    with VideoWriter(path, fps, frames.shape[2], frames.shape[1]) as w:
        for f in frames:
            w.write(f)
    return path


def demo_joints(n: int, seed: int = 0) -> np.ndarray:
    """(n, 6) smooth joint angles (rad) well inside the UR5e's limits."""
    t = np.linspace(0, 1, n)[:, None]
    rng = np.random.default_rng(seed)
    home = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    return home + 0.4 * np.sin(2 * np.pi * (t * rng.uniform(0.5, 1.5, 6) + rng.uniform(0, 1, 6)))


# Raw capture: a wiggle of joint 4 (wrist 2) at log seconds 0.6..2.6, then joint 0 sweeps; the
# "arm" in the video is a red disc whose position follows both joints.
LOG_T0 = 1000.0


def raw_log(t: np.ndarray) -> np.ndarray:
    q = np.tile(np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]), (len(t), 1))
    rel = t - LOG_T0
    w = (rel > 0.6) & (rel < 2.6)
    q[w, 4] += 0.35 * np.sin(2 * np.pi * 1.5 * (rel[w] - 0.6))
    q[:, 0] = np.where(rel > 4.0, 0.8 * np.sin(0.5 * (rel - 4.0)), 0.0)
    return q


def make_raw_capture(folder: Path, offset: float, *, seconds: float = 7.0, fps: float = 30.0):
    """A capture whose video starts at log time LOG_T0 + offset; returns (video, log)."""
    folder.mkdir(parents=True, exist_ok=True)
    tl = LOG_T0 + np.arange(0, seconds + 2, 1 / 125.0)  # a 125 Hz joint log
    ql = raw_log(tl)
    bg = textured_frames(1, seed=3)[0]
    bg[:] = cv2.GaussianBlur(bg, (9, 9), 0)
    video = folder / "capture.mp4"
    with VideoWriter(video, fps, W, H) as w:
        for i in range(int(seconds * fps)):
            tj = LOG_T0 + offset + i / fps
            q = np.array([np.interp(tj, tl, ql[:, j]) for j in range(6)])
            img = bg.copy()
            x = round(128 + 60 * (q[4] + 1.57) + 50 * q[0])
            cv2.circle(img, (x, 90), 8, (230, 30, 30), -1)
            w.write(img)
    log = folder / "joints.csv"
    header = "timestamp,q0,q1,q2,q3,q4,q5,gripper"
    data = np.column_stack([tl, ql, np.full(len(tl), 0.25)])
    np.savetxt(log, data, delimiter=",", header=header, comments="", fmt="%.9f")
    return video, log

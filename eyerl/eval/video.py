"""Rollout videos: what the eye sees next to where it looks, as an MP4.

Each frame shows, left, the eye's widest pyramid level with the inner levels' crops outlined
and the target view inset in its corner; right, the env's panorama with the gaze path so far
(yellow), the current gaze (cyan) and the target (red circle of its angular radius). One frame
per env state: the reset and each of the ``steps`` steps.

Usage (e.g. at the end of a search recipe, before the collector shuts the env down)::

    write_search_rollout(env, actor, run_dir / "rollout.mp4", steps=100)
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data.video import VideoWriter
from eyerl.io import atomic_path

Policy = Callable[[TensorDictBase], TensorDictBase]

_YELLOW, _CYAN, _RED, _WHITE = (255, 220, 0), (0, 230, 255), (230, 30, 30), (255, 255, 255)


def _to_uint8(image: Tensor) -> np.ndarray:
    """(3, H, W) float in [0, 1] (HDR values clipped) -> (H, W, 3) uint8."""
    return (image.detach().float().clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()


def _pixels(angles: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 2) (azimuth, elevation) rad -> (N, 2) equirect pixel coordinates (docs/conventions.md)."""
    u = width * (0.5 - angles[:, 0] / (2 * math.pi)) - 0.5
    v = height * (0.5 - angles[:, 1] / math.pi) - 0.5
    return np.stack((u, v), -1)


def eye_panel(
    pyramid: Tensor, crop_sizes: tuple[float, ...], target_view: Tensor | None, size: int
) -> np.ndarray:
    """(size, size, 3) uint8: the widest level of ``pyramid`` (L, 3, R, R), inner crops outlined,
    ``target_view`` (3, R, R) inset top-left."""
    panel = cv2.resize(_to_uint8(pyramid[-1]), (size, size), interpolation=cv2.INTER_LINEAR)
    for side in crop_sizes[:-1]:
        half = size * side / crop_sizes[-1] / 2
        lo, hi = round(size / 2 - half), round(size / 2 + half) - 1
        cv2.rectangle(panel, (lo, lo), (hi, hi), _WHITE, 1, cv2.LINE_AA)
    if target_view is not None:
        inset = max(8, size // 4)
        panel[2 : 2 + inset, 2 : 2 + inset] = cv2.resize(
            _to_uint8(target_view), (inset, inset), interpolation=cv2.INTER_AREA
        )
        cv2.rectangle(panel, (1, 1), (inset + 2, inset + 2), _RED, 1)
    return panel


def panorama_panel(
    panorama: np.ndarray, path: np.ndarray, target: np.ndarray | None, target_radius: float
) -> np.ndarray:
    """The panorama (H, W, 3) uint8 with the gaze ``path`` (T, 2) rad drawn, not across the
    seam, and the ``target`` (2,) rad as a circle of ``target_radius`` rad."""
    out = panorama.copy()
    h, w = out.shape[:2]
    px = _pixels(path, w, h)
    for a, b in itertools.pairwise(px):
        if abs(a[0] - b[0]) < w / 2:  # a jump across the +-180 deg seam is not drawn
            cv2.line(
                out,
                tuple(np.round(a).astype(int)),
                tuple(np.round(b).astype(int)),
                _YELLOW,
                max(1, h // 128),
                cv2.LINE_AA,
            )
    if target is not None:
        t = np.round(_pixels(target[None], w, h)[0]).astype(int)
        cv2.circle(out, tuple(t), max(3, round(target_radius / math.pi * h)), _RED, 2, cv2.LINE_AA)
    cv2.circle(out, tuple(np.round(px[-1]).astype(int)), 4, _CYAN, -1, cv2.LINE_AA)
    return out


def write_search_rollout(
    env,
    policy: Policy | None,
    path: str | Path,
    *,
    steps: int | None = None,
    env_index: int = 0,
    height: int = 256,
    fps: float = 8.0,
    deterministic: bool = False,
    generator: torch.Generator | None = None,
) -> Path:
    """Roll ``policy`` out on a search EyeGym (a ``TransformedEnv``) and write env
    ``env_index``'s episode as an H.264 MP4 at ``path``, atomically.

    Args:
        env: the search env (any transforms the policy needs, e.g. cached pyramid features).
        policy: a tensordict policy writing "action"; None runs a random walk (``generator``).
        steps: env steps to record (default: the env's episode length); steps + 1 frames.
        env_index: which env of the batch to show.
        height: frame height in pixels (even); frames are 3 x height wide.
        fps: frame rate of the video.
        deterministic: take the policy's most likely action instead of sampling.

    Returns the path. The env is reset first and left wherever the rollout ended.
    """
    base = env.base_env
    if getattr(base, "demos", None) is not None:
        raise ValueError("write_search_rollout: the env plays demos; it needs a search env")
    if height < 8 or height % 2:
        raise ValueError(f"write_search_rollout: height must be even and >= 8, got {height}")
    steps = base.config.episode_steps if steps is None else steps
    crop_sizes = base.config.pyramid.crop_sizes
    n = env.action_spec.n
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    path = Path(path)
    with atomic_path(path, suffix=".mp4") as tmp, set_exploration_type(exploration):
        td = env.reset()
        texture = int(base.texture_index()[env_index])
        pano = cv2.resize(
            _to_uint8(base.textures.image(texture)),
            (2 * height, height),
            interpolation=cv2.INTER_AREA,
        )
        gazes = [base.gaze_angles()[env_index].numpy()]
        with VideoWriter(tmp, fps, 3 * height, height) as video:
            for t in range(steps + 1):
                if t:
                    if policy is None:
                        td["action"] = torch.randint(n, td.batch_size, generator=generator)
                    else:
                        with torch.no_grad():
                            td = policy(td)
                    td = env.step(td)["next"]
                    gazes.append(base.gaze_angles()[env_index].numpy())
                pyramid = _eye_pyramid(base, td, env_index)
                video.write(
                    _frame(td, env_index, pyramid, pano, np.stack(gazes), crop_sizes, height, t)
                )
    return path


def _eye_pyramid(base, td: TensorDictBase, b: int) -> Tensor:
    """(L, 3, R, R) env ``b``'s view: the observation's, or rendered again where a transform
    replaced it (e.g. by cached backbone features)."""
    if "pyramid" in td.keys():
        return td["pyramid"][b]
    gaze = base.gaze_angles()[b : b + 1]
    index = base.texture_index()[b : b + 1]
    return base.sampler(base.textures, gaze[:, 0], gaze[:, 1], index)[0]


def _frame(
    td: TensorDictBase,
    b: int,
    pyramid: Tensor,
    pano: np.ndarray,
    gazes: np.ndarray,
    crop_sizes: tuple[float, ...],
    height: int,
    step: int,
) -> np.ndarray:
    """One (height, 3 height, 3) uint8 frame for env ``b`` of observation ``td``."""
    target_view = td.get("target_view", None)
    eye = eye_panel(pyramid, crop_sizes, None if target_view is None else target_view[b], height)
    target = None
    radius = 0.0
    if "target_direction" in td.keys():
        x, y, z = td["target_direction"][b].double().tolist()
        target = np.array([math.atan2(y, x), math.atan2(z, math.hypot(x, y))])
        radius = float(td["target_radius"][b])
    frame = np.concatenate((eye, panorama_panel(pano, gazes, target, radius)), axis=1)
    text = f"step {step}"
    if "reward" in td.keys():
        text += f"  reward {float(td['reward'][b]):.2f}"
    org, font = (height + 6, height - 8), cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(
        frame, text, org, font, 0.45, (0, 0, 0), 3, cv2.LINE_AA
    )  # outline: legible on white
    cv2.putText(frame, text, org, font, 0.45, _WHITE, 1, cv2.LINE_AA)
    return frame


__all__ = ["eye_panel", "panorama_panel", "write_search_rollout"]

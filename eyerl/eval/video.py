"""Rollout videos: what the eye sees next to where it looks, as an MP4.

Each frame shows, left, the eye's widest pyramid level with the inner levels' crops outlined;
right, the env's panorama with the gaze path so far (yellow), the current gaze (cyan) and the
target (red circle of its angular radius). One frame per env state: the reset and each of the
``steps`` steps.

- Search (:func:`write_search_rollout`): the target view is inset in the eye panel's corner.
- BC-RL (:func:`write_bcrl_rollout`): the eye panel shows the demonstrated tool path (green)
  and the hand's predicted one (magenta) over the chunk's valid rows, projected into the view
  (:func:`eye_panel_pixels`), the tool's current position (white) and the target (red); the
  caption gives the step, "paused" in the paused prefix, and the hand's tool error (cm).

Usage (e.g. at the end of a recipe, before the collector shuts the env down)::

    write_search_rollout(env, actor, run_dir / "rollout.mp4", steps=100)
    write_bcrl_rollout(env, actor, make_hand_module(fort), run_dir / "rollout.mp4")
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch
from jaxtyping import Bool, Float
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type

from eyerl.data.video import VideoWriter
from eyerl.io import atomic_path
from eyerl.render import FovealPyramid, direction_to_angles, in_view, to_camera
from eyerl.rewards.hand import ChunkPaths, eval_mode
from eyerl.train.bcrl import hand_reward_of

Policy = Callable[[TensorDictBase], TensorDictBase]

_YELLOW, _CYAN, _RED, _WHITE = (255, 220, 0), (0, 230, 255), (230, 30, 30), (255, 255, 255)
_GREEN, _MAGENTA = (40, 220, 60), (255, 0, 255)


def _to_uint8(image: Tensor) -> np.ndarray:
    """(3, H, W) uint8, or float in [0, 1] (HDR values clipped) -> (H, W, 3) uint8."""
    if image.dtype == torch.uint8:  # e.g. demo frames kept as uint8 texels
        return image.permute(1, 2, 0).cpu().numpy()
    return (image.detach().float().clamp(0, 1) * 255).round().byte().permute(1, 2, 0).cpu().numpy()


def _angles(direction: Tensor) -> np.ndarray:
    """(2,) (azimuth, elevation) rad of a world direction (3,)."""
    return np.array([float(a) for a in direction_to_angles(direction.double().cpu())])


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
        target = _angles(td["target_direction"][b])
        radius = float(td["target_radius"][b])
    frame = np.concatenate((eye, panorama_panel(pano, gazes, target, radius)), axis=1)
    text = f"step {step}"
    if "reward" in td.keys():
        text += f"  reward {float(td['reward'][b]):.2f}"
    _caption(frame, text, height)
    return frame


def _caption(frame: np.ndarray, text: str, height: int) -> None:
    """One line of white text, outlined in black (legible on white), at the panorama's foot."""
    org, font = (height + 6, height - 8), cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(frame, text, org, font, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(frame, text, org, font, 0.45, _WHITE, 1, cv2.LINE_AA)


# -- BC-RL: the hand's predicted and the demonstrated tool paths over the eye's view ---------


def eye_panel_pixels(
    points: Float[Tensor, "N 3"],
    azimuth: float,
    elevation: float,
    pyramid: FovealPyramid,
    size: int,
) -> tuple[Float[np.ndarray, "N 2"], Bool[np.ndarray, " N"]]:
    """Where world-frame points land in an :func:`eye_panel` of side ``size``.

    Args:
        points: (N, 3) points in the world (eye) frame, m, the eye at the origin (or directions).
        azimuth, elevation: the gaze, rad.
        pyramid: the eye's pyramid; the panel shows its widest level.
        size: the panel's side, px.

    Returns OpenCV pixel coordinates (N, 2) in the panel (x right, y down) and a mask (N,) of
    the points that can be drawn: in front of the eye and within the lens model's range. Points
    outside the panel stay valid (drawing clips them).
    """
    p = torch.as_tensor(points, dtype=torch.float64).reshape(-1, 3)
    gaze = torch.tensor([azimuth, elevation], dtype=torch.float64).expand(len(p), 2)
    d = to_camera(p, gaze[:, 0], gaze[:, 1])
    cam = pyramid.camera
    u, v, ok = cam.project(d)
    scale = size / pyramid.crop_sizes[-1]  # the widest crop, centred on the image, is the panel
    x = (u - (cam.width / 2 - 0.5)) * scale + (size / 2 - 0.5)
    y = (v - (cam.height / 2 - 0.5)) * scale + (size / 2 - 0.5)
    px = torch.stack((x, y), -1)
    ok = ok & (d[:, 2] > 1e-9) & px.isfinite().all(-1)
    return px.numpy(), ok.numpy()


def _draw_path(panel: np.ndarray, px: np.ndarray, ok: np.ndarray, colour: tuple) -> None:
    """A polyline with a dot per point; a point that cannot be drawn breaks the line."""
    size = panel.shape[0]
    fixed = np.round(np.clip(px, -8 * size, 9 * size) * 16).astype(np.int32)  # 4 bits subpixel
    runs = np.split(np.arange(len(px)), np.flatnonzero(~ok))
    for run in runs:
        run = run[ok[run]]
        if len(run) > 1:
            cv2.polylines(panel, [fixed[run]], False, colour, max(1, size // 128), cv2.LINE_AA, 4)
    for point in fixed[ok]:
        cv2.circle(
            panel, tuple(point.tolist()), 16 * max(2, size // 96), colour, -1, cv2.LINE_AA, 4
        )


def _mark_target(
    panel: np.ndarray, direction: Tensor, radius: float, gaze: Tensor, pyramid: FovealPyramid
) -> None:
    """The target (a world direction of angular ``radius`` rad) as a red ring where it is in
    view (:func:`eyerl.render.in_view` of the widest level, as the BC-RL metrics count it)."""
    t = direction.double().cpu()
    if t.norm() < 0.5:  # demos without target annotations carry zeros
        return
    t = t / t.norm()
    az, el = gaze.double().reshape(2, 1)
    if not bool(in_view(t[None], az, el, pyramid.camera, pyramid.crop_sizes[-1])[0]):
        return
    side = torch.linalg.cross(t, t.new_tensor([0.0, 0.0, 1.0]))
    side = side / side.norm() if side.norm() > 1e-6 else t.new_tensor([0.0, 1.0, 0.0])
    rim = math.cos(radius) * t + math.sin(radius) * side  # a point on the target's edge
    px, ok = eye_panel_pixels(torch.stack((t, rim)), float(az), float(el), pyramid, panel.shape[0])
    r = max(3, round(float(np.linalg.norm(px[1] - px[0])))) if ok[1] else 3
    cv2.circle(panel, tuple(np.round(px[0]).astype(int).tolist()), r, _RED, 2, cv2.LINE_AA)


def write_bcrl_rollout(
    env,
    eye_policy: Policy,
    hand: Policy,
    path: str | Path,
    *,
    steps: int | None = None,
    env_index: int = 0,
    height: int = 256,
    fps: float = 8.0,
    deterministic: bool = False,
) -> Path:
    """Roll ``eye_policy`` out on a BC-RL env (:func:`eyerl.train.bcrl.make_bcrl_env`) and write
    env ``env_index``'s episode with the tool paths drawn (module docstring) as an H.264 MP4 at
    ``path``, atomically.

    Args:
        env: the BC-RL env (pixels dropped or not: a dropped view is rendered again).
        eye_policy: a tensordict policy writing "action" (the eye, or a scripted one).
        hand: a hand module writing "hand_chunk" (B, K, 7) from one step's observation, e.g.
            a fresh ``make_hand_module(fort)``: its step memory follows this episode. Eye and
            hand run in eval mode (no proprio dropout), as the hand reward runs the hand.
        steps: env steps to record (default and at most: the env's episode length); steps + 1
            frames.
        env_index: which env of the batch to show.
        height: frame height in pixels (even); frames are 3 x height wide.
        fps: frame rate of the video.
        deterministic: take the eye's most likely action instead of sampling.

    Returns the path. The env is reset first and left wherever the rollout ended.
    """
    base = env.base_env
    demos = base.demos
    if demos is None:
        raise ValueError("write_bcrl_rollout: the env searches panoramas; it needs a BC-RL env")
    if height < 8 or height % 2:
        raise ValueError(f"write_bcrl_rollout: height must be even and >= 8, got {height}")
    episode = base.config.episode_steps
    steps = episode if steps is None else steps
    if not 0 <= steps <= episode:
        raise ValueError(f"write_bcrl_rollout: steps must lie in [0, {episode}], got {steps}")
    paths = hand_reward_of(env).paths  # normalised chunks -> tool0 paths in the UR base frame
    T = torch.as_tensor(demos.dataset.T_eye_urbase, dtype=torch.float64)  # UR base -> eye frame
    pyramid = base.config.pyramid
    b = env_index
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    path = Path(path)
    with (
        atomic_path(path, suffix=".mp4") as tmp,
        set_exploration_type(exploration),
        torch.no_grad(),
        eval_mode(eye_policy, hand),
        VideoWriter(tmp, fps, 3 * height, height) as video,
    ):
        td = env.reset()
        gazes = []
        for t in range(steps + 1):
            if t:
                td = env.step(eye_policy(td))["next"]
            gaze = base.gaze_angles()[b]
            gazes.append(gaze.numpy())
            # Every env is at step t (no auto-reset here): the frame each one shows now.
            textures, index = demos.textures(demos.frame_at(torch.full(base.batch_size, t)))
            if "pyramid" in td.keys():
                view = td["pyramid"][b]
            else:  # dropped once its features were computed: render this env's view again
                view = base.sampler(textures, gaze[:1], gaze[1:], index[b : b + 1])[0]
            pano = cv2.resize(
                _to_uint8(textures.image(int(index[b]))),
                (2 * height, height),
                interpolation=cv2.INTER_AREA,
            )
            chunk = hand(td.copy())["hand_chunk"][b]
            tools = _tool_points(td, b, chunk, paths, T)
            frame = _bcrl_frame(td, b, view, pano, np.stack(gazes), tools, pyramid, height, t)
            video.write(frame)
    return path


def _tool_points(
    td: TensorDictBase, b: int, chunk: Tensor, paths: ChunkPaths, T: Tensor
) -> dict[str, Tensor]:
    """Env ``b``'s tool positions in the eye frame (m): "demo" and "pred" (n, 3) over the chunk's
    n valid rows, "now" (1, 3) the tool's current position."""
    joints = td["demo_joints"][b].cpu()
    both = torch.stack((chunk.to(joints.dtype).cpu(), td["demo_chunk"][b].cpu()))
    pred, demo = paths(both, joints.expand(2, *joints.shape)).unbind(0)
    arm = paths.arm
    now = arm.tool_position(joints[None, :6].to(arm.device, arm.dtype)).cpu()
    valid = td["demo_chunk_valid"][b].cpu()
    R, p = T[:3, :3], T[:3, 3]
    return {
        k: x.double() @ R.T + p
        for k, x in (("demo", demo[valid]), ("pred", pred[valid]), ("now", now))
    }


def _bcrl_frame(
    td: TensorDictBase,
    b: int,
    view: Tensor,
    pano: np.ndarray,
    gazes: np.ndarray,
    tools: dict[str, Tensor],
    pyramid: FovealPyramid,
    height: int,
    step: int,
) -> np.ndarray:
    """One (height, 3 height, 3) uint8 frame of a BC-RL rollout for env ``b``."""
    eye = eye_panel(view, pyramid.crop_sizes, None, height)
    az, el = gazes[-1]
    for key, colour in (("now", _WHITE), ("demo", _GREEN), ("pred", _MAGENTA)):
        _draw_path(eye, *eye_panel_pixels(tools[key], az, el, pyramid, height), colour)
    direction, radius = td["target_direction"][b], float(td["target_radius"][b])
    _mark_target(eye, direction, radius, torch.from_numpy(gazes[-1]), pyramid)
    target = _angles(direction)
    has_target = float(direction.norm()) > 0.5  # demos without annotations carry zeros
    right = panorama_panel(pano, gazes, target if has_target else None, radius)
    frame = np.concatenate((eye, right), axis=1)
    text = f"step {step}"
    if bool(td["paused"][b]):
        text += "  paused"
    if len(tools["demo"]):
        error = (tools["pred"] - tools["demo"]).norm(dim=-1).mean()
        text += f"  tool error {100 * float(error):.1f} cm"
    _caption(frame, text, height)
    font, left = cv2.FONT_HERSHEY_SIMPLEX, frame.shape[1] - 6
    for word, colour in (("hand", _MAGENTA), ("demo", _GREEN)):  # the legend, right-aligned
        left -= cv2.getTextSize(word, font, 0.45, 1)[0][0]
        cv2.putText(frame, word, (left, height - 8), font, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(frame, word, (left, height - 8), font, 0.45, colour, 1, cv2.LINE_AA)
        left -= 8
    return frame


__all__ = [
    "eye_panel",
    "eye_panel_pixels",
    "panorama_panel",
    "write_bcrl_rollout",
    "write_search_rollout",
]

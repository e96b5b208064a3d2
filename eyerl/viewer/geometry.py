"""Scene geometry for the viewer, in numpy: the panorama sphere, gaze poses, trails, clicks.

Everything is in the world frame of docs/conventions.md (the eye's base frame: x forward, y
left, z up; the eye sits at the origin). Angles are radians; quaternions are wxyz (viser's).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from jaxtyping import Float, Int
from viser.transforms import SO3

from eyerl.render import R_world_camera
from eyerl.render.cameras import Camera, FisheyeCamera, PinholeCamera


def directions(azimuth: np.ndarray, elevation: np.ndarray) -> Float[np.ndarray, "*B 3"]:
    """Unit world directions d = (cos el cos az, cos el sin az, sin el) of gaze angles (rad)."""
    ce = np.cos(elevation)
    return np.stack((ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)), -1)


def angles(d: Float[np.ndarray, "*B 3"]) -> tuple[np.ndarray, np.ndarray]:
    """(azimuth, elevation) in radians of (not necessarily unit) world directions."""
    return np.arctan2(d[..., 1], d[..., 0]), np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))


def panorama_sphere(
    radius: float, n_azimuth: int = 96, n_elevation: int = 48
) -> tuple[Float[np.ndarray, "V 3"], Int[np.ndarray, "F 3"], Float[np.ndarray, "V 2"]]:
    """A latitude-longitude sphere textured by an equirect panorama: vertices, faces, UVs.

    Texture coordinate u runs with the image's columns (u = 0 at azimuth +pi, the image's left
    edge) and v upwards (v = 1 at the top row, as trimesh expects), so the panorama reads the
    right way round from inside: its centre column ahead (+x), its right side to the right.
    The seam column is duplicated so UVs never wrap. Faces wind towards the centre.
    """
    u = np.arange(n_azimuth + 1) / n_azimuth
    t = np.arange(n_elevation + 1) / n_elevation  # 0 at the top row
    az = math.pi - 2 * math.pi * u
    el = math.pi / 2 - math.pi * t
    EL, AZ = np.meshgrid(el, az, indexing="ij")
    vertices = radius * directions(AZ, EL).reshape(-1, 3)
    U, T = np.meshgrid(u, t)
    uv = np.stack((U.ravel(), 1.0 - T.ravel()), -1)
    idx = np.arange(vertices.shape[0]).reshape(n_elevation + 1, n_azimuth + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate(
        (np.stack((a, c, b), -1).reshape(-1, 3), np.stack((b, c, d), -1).reshape(-1, 3))
    )
    return vertices, faces, uv


def camera_wxyz(azimuth: float, elevation: float) -> Float[np.ndarray, " 4"]:
    """Orientation ``R_world_camera`` (OpenCV camera axes, as viser's frustums use) of a gaze."""
    az, el = (torch.tensor(float(x), dtype=torch.float64) for x in (azimuth, elevation))
    return SO3.from_matrix(R_world_camera(az, el).numpy()).wxyz


def scaled_camera(camera: Camera, width: int) -> Camera:
    """The same camera with an image ``width`` pixels wide (same FOV and aspect), for previews."""
    s = width / camera.width
    height = max(1, round(camera.height * s))
    if isinstance(camera, PinholeCamera):
        return PinholeCamera(camera.fov_deg, (width, height))
    fx, fy, cx, cy = camera.K
    # OpenCV pixel centres sit at integers: scale the edge coordinates (c + 0.5).
    K = (fx * s, fy * s, (cx + 0.5) * s - 0.5, (cy + 0.5) * s - 0.5)
    return FisheyeCamera(width, height, K, camera.D)


def vertical_fov(camera: Camera) -> float:
    """Vertical field of view (rad) between the top and bottom image edges at the centre column."""
    u = torch.tensor([camera.width / 2 - 0.5] * 2, dtype=torch.float64)
    v = torch.tensor([-0.5, camera.height - 0.5], dtype=torch.float64)
    d, _ = camera.pixel_rays(u, v)
    cos = float((d[0] * d[1]).sum().clamp(-1, 1))
    return math.acos(cos)


def great_circles(
    start: Float[np.ndarray, "N 3"], end: Float[np.ndarray, "N 3"], n: int
) -> Float[np.ndarray, "N n 3"]:
    """For each pair, n unit directions evenly spaced along the shorter great-circle arc."""
    a = start / np.linalg.norm(start, axis=-1, keepdims=True)
    b = end / np.linalg.norm(end, axis=-1, keepdims=True)
    omega = np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0))[:, None, None]  # (N, 1, 1)
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    small = omega < 1e-9
    sin = np.where(small, 1.0, np.sin(omega))
    wa = np.where(small, 1.0 - t, np.sin((1 - t) * omega) / sin)
    wb = np.where(small, t, np.sin(t * omega) / sin)
    arcs = wa * a[:, None] + wb * b[:, None]
    return arcs / np.linalg.norm(arcs, axis=-1, keepdims=True)


def trail_segments(
    gaze_angles: Float[np.ndarray, "T 2"],
    radius: float,
    *,
    new: tuple[int, int, int] = (255, 220, 0),
    old: tuple[int, int, int] = (60, 40, 90),
    subdivide: int = 4,
) -> tuple[Float[np.ndarray, "N 2 3"], Float[np.ndarray, "N 2 3"]]:
    """Line segments along the gaze trail (oldest first) on a sphere of ``radius``, with colours
    fading from ``old`` to ``new``; each step is drawn as ``subdivide`` arcs of its great circle.

    Returns (points (N, 2, 3), colours (N, 2, 3) uint8); N is 0 for fewer than two gazes.
    """
    n = len(gaze_angles)
    if n < 2:
        return np.zeros((0, 2, 3)), np.zeros((0, 2, 3), np.uint8)
    d = directions(gaze_angles[:, 0], gaze_angles[:, 1])
    arcs = great_circles(d[:-1], d[1:], subdivide + 1) * radius  # (n-1, s+1, 3)
    points = np.stack((arcs[:, :-1], arcs[:, 1:]), 2).reshape(-1, 2, 3)
    age = (np.arange(n - 1)[:, None] + np.linspace(0.0, 1.0, subdivide + 1)) / (n - 1)
    w = np.stack((age[:, :-1], age[:, 1:]), 2).reshape(-1, 2, 1)  # 0 oldest .. 1 newest
    colours = (np.asarray(old) * (1 - w) + np.asarray(new) * w).round().astype(np.uint8)
    return points, colours


def circle_segments(
    direction: Float[np.ndarray, " 3"], angular_radius: float, radius: float, n: int = 48
) -> Float[np.ndarray, "n 2 3"]:
    """A circle of ``angular_radius`` (rad) around ``direction`` on a sphere of ``radius``."""
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    phi = np.linspace(0.0, 2 * math.pi, n + 1)[:, None]
    ring = radius * (
        math.cos(angular_radius) * d
        + math.sin(angular_radius) * (np.cos(phi) * e1 + np.sin(phi) * e2)
    )
    return np.stack((ring[:-1], ring[1:]), 1)


def polyline_segments(points: Float[np.ndarray, "n 3"]) -> Float[np.ndarray, "n-1 2 3"]:
    """Consecutive points as line segments."""
    return np.stack((points[:-1], points[1:]), 1)


def click_on_sphere(
    origin: Float[np.ndarray, " 3"], direction: Float[np.ndarray, " 3"], radius: float
) -> tuple[float, float] | None:
    """Gaze angles (azimuth, elevation) of where a ray from ``origin`` first leaves (or, from
    outside, first meets) the sphere of ``radius`` around the eye; None if it misses."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    b = float(o @ d)
    c = float(o @ o) - radius * radius
    disc = b * b - c
    if disc < 0:
        return None
    root = math.sqrt(disc)
    ts = [t for t in (-b - root, -b + root) if t > 0]
    if not ts:
        return None
    az, el = angles(o + min(ts) * d)
    return float(az), float(el)


def transform_points(
    T: Float[np.ndarray, "4 4"], points: Float[np.ndarray, "*B 3"]
) -> Float[np.ndarray, "*B 3"]:
    """``T @ p`` for points p (homogeneous transform T_a_b applied to b-frame points)."""
    T = np.asarray(T, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


__all__ = [
    "angles",
    "camera_wxyz",
    "circle_segments",
    "click_on_sphere",
    "directions",
    "great_circles",
    "panorama_sphere",
    "polyline_segments",
    "scaled_camera",
    "trail_segments",
    "transform_points",
    "vertical_fov",
]

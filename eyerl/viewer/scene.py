"""The viewer's 3D scene: the panorama sphere, the eye's frustum, the gaze trail, the target
and (demo mode) the arm, in the world frame of docs/conventions.md (the eye at the origin)."""

from __future__ import annotations

import io
import time
from collections.abc import Callable

import cv2
import numpy as np
import trimesh
import viser
from PIL import Image

from eyerl.render.cameras import Camera

from . import geometry as geo
from .session import Snapshot

GAZE_COLOUR = (255, 200, 40)
TARGET_COLOUR = (255, 60, 60)
DEMO_COLOUR, PREDICTED_COLOUR = (60, 200, 90), (240, 120, 40)


def panorama_mesh(image: np.ndarray, radius: float) -> trimesh.Trimesh:
    """A sphere around the eye showing an (H, W, 3) uint8 panorama from inside. The texture is
    emissive (self-lit), so the scene's lights don't shade it; it travels as JPEG."""
    ok, jpeg = cv2.imencode(
        ".jpg", np.ascontiguousarray(image[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 88]
    )
    if not ok:
        raise ValueError("panorama_mesh: JPEG encoding failed")
    texture = Image.open(io.BytesIO(jpeg.tobytes()))  # a JPEG image: the GLB keeps it as JPEG
    vertices, faces, uv = geo.panorama_sphere(radius)
    material = trimesh.visual.material.PBRMaterial(
        baseColorFactor=[0, 0, 0, 255], emissiveFactor=[1.0, 1.0, 1.0], emissiveTexture=texture,
        metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True,
    )  # fmt: skip
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return trimesh.Trimesh(vertices, faces, visual=visual, process=False)


class GazeScene:
    """Draws :class:`~eyerl.viewer.session.Snapshot` s into a viser scene.

    Args:
        server: the viser server.
        camera: the eye-view camera (the frustum's shape).
        radius: radius of the panorama sphere (world units, metres).
        refresh_s: least time between two uploads of a changing panorama (a playing video).
    """

    def __init__(
        self, server: viser.ViserServer, camera: Camera, *, radius: float, refresh_s: float
    ):
        self.server, self.radius, self.refresh_s = server, radius, refresh_s
        self.sphere_key: tuple[int, ...] | None = None
        self._sphere_sent = 0.0
        scene = server.scene
        scene.set_up_direction("+z")
        scene.world_axes.visible = False
        cam = server.initial_camera  # behind and above the eye, looking ahead and down
        cam.position, cam.look_at, cam.up = (-6.0, -2.0, 3.0), (2.0, 0.5, 0.0), (0.0, 0.0, 1.0)
        scene.add_frame("/eye", axes_length=0.4, axes_radius=0.015)
        self.frustum: viser.CameraFrustumHandle | None = None
        self.set_camera(camera)

    def set_camera(self, camera: Camera) -> None:
        """(Re)build the eye's frustum for ``camera`` (OpenCV axes, as viser's frustums)."""
        if self.frustum is not None:
            self.frustum.remove()
        self.frustum = self.server.scene.add_camera_frustum(
            "/eye/frustum", fov=geo.vertical_fov(camera), aspect=camera.width / camera.height,
            scale=1.5, thickness=3.0, thickness_units="screen", color=GAZE_COLOUR,
            image=np.zeros((camera.height, camera.width, 3), np.uint8),
        )  # fmt: skip

    def sphere_is_stale(self, snap: Snapshot) -> bool:
        return snap.sphere_key != self.sphere_key

    def update_sphere(self, snap: Snapshot, image: Callable[[], np.ndarray]) -> None:
        """Upload the panorama ``image()`` if the snapshot shows another one than the sphere;
        later frames of the same video at most every ``refresh_s``."""
        if not self.sphere_is_stale(snap):
            return
        key = self.sphere_key
        same_video = key is not None and snap.sphere_key[:2] == key[:2]
        if same_video and time.perf_counter() - self._sphere_sent < self.refresh_s:
            return
        self.server.scene.add_mesh_trimesh(
            "/panorama", panorama_mesh(image(), self.radius), cast_shadow=False,
            receive_shadow=False,
        )  # fmt: skip
        self.sphere_key, self._sphere_sent = snap.sphere_key, time.perf_counter()

    def draw(self, snap: Snapshot, *, show_arm: bool) -> None:
        """The eye's pose and view, its gaze ray, trail and target, and the arm."""
        scene, r = self.server.scene, self.radius
        assert self.frustum is not None
        self.frustum.wxyz = geo.camera_wxyz(*snap.gaze)
        self.frustum.image = snap.view
        gaze = geo.directions(np.array(snap.gaze[0]), np.array(snap.gaze[1]))
        self._lines("/gaze", np.stack((0.0 * gaze, 0.97 * r * gaze))[None], GAZE_COLOUR, 2.0)
        points, colours = geo.trail_segments(snap.trail, 0.96 * r)
        self._lines("/trail", points, colours, 5.0)
        ring = None
        if snap.target_direction is not None:
            ring = geo.circle_segments(
                snap.target_direction, max(snap.target_radius, 0.02), 0.95 * r
            )
        self._lines("/target", ring, TARGET_COLOUR, 4.0)
        arm = snap.arm if show_arm else None
        if arm is None:
            scene.remove_by_name("/arm")
            return
        scene.add_frame("/arm", show_axes=False)
        self._lines("/arm/links", geo.polyline_segments(arm.links), (200, 200, 210), 6.0)
        scene.add_point_cloud(
            "/arm/joints", arm.links, (70, 70, 90), point_size=0.05, point_shape="circle"
        )
        self._lines("/arm/demo_path", geo.polyline_segments(arm.demo_path), DEMO_COLOUR, 3.0)
        predicted = arm.predicted_path
        segments = None if predicted is None else geo.polyline_segments(predicted)
        self._lines("/arm/predicted_path", segments, PREDICTED_COLOUR, 3.0)

    def _lines(self, name: str, segments: np.ndarray | None, colours, px: float) -> None:
        """Line segments of ``px`` screen pixels, or no node when there are none."""
        if segments is None or len(segments) == 0:
            self.server.scene.remove_by_name(name)
            return
        self.server.scene.add_line_segments(
            name, segments, colours, thickness=px, thickness_units="screen"
        )

    def click_to_gaze(self, event: viser.SceneClickEvent) -> tuple[float, float] | None:
        """(azimuth, elevation) rad of the sphere point under a click, None if it missed."""
        origin, direction = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        return geo.click_on_sphere(origin, direction, self.radius)


__all__ = ["GazeScene", "panorama_mesh"]

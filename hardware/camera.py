"""The eye camera: a capture thread that always offers the newest frame, a fake that renders
from a panorama at the gimbal's angles, and fisheye calibration from checkerboard images.

Frames are (H, W, 3) uint8 RGB with a timestamp in seconds (``time.monotonic``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch

from eyerl.render import EquirectTextures, FisheyeCamera, as_numpy_image, render


class FrameSource(Protocol):
    """What the real-robot env reads: the newest frame and when it was taken."""

    def read(self, timeout: float = 1.0) -> tuple[np.ndarray, float]: ...

    def close(self) -> None: ...


class CameraError(RuntimeError):
    """The camera cannot be opened or stopped delivering frames."""


class CameraStream:
    """OpenCV capture in a background thread; :meth:`read` returns the newest frame.

    Args:
        source: a device index or a video file / URL OpenCV can open.
        width, height, fps: requested capture settings (None keeps the device's).
    """

    def __init__(
        self,
        source: int | str = 0,
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
    ):
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise CameraError(f"camera {source!r}: cannot be opened")
        for prop, value in (
            (cv2.CAP_PROP_FRAME_WIDTH, width),
            (cv2.CAP_PROP_FRAME_HEIGHT, height),
            (cv2.CAP_PROP_FPS, fps),
        ):
            if value is not None:
                self._cap.set(prop, value)
        self._source = source
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._stamp = 0.0
        self._count = 0
        self._error: Exception | None = None
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="eyerl-camera", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._running:
            ok, bgr = self._cap.read()
            stamp = time.monotonic()
            with self._cond:
                if not ok:
                    self._error = CameraError(
                        f"camera {self._source!r}: no frame (device lost or end of file)"
                    )
                    self._running = False
                else:
                    self._frame, self._stamp = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp
                    self._count += 1
                self._cond.notify_all()

    def read(self, timeout: float = 1.0) -> tuple[np.ndarray, float]:
        """The newest frame and its timestamp; waits up to ``timeout`` s for the first one."""
        with self._cond:
            if not self._cond.wait_for(
                lambda: self._frame is not None or self._error is not None, timeout
            ):
                raise CameraError(f"camera {self._source!r}: no frame within {timeout} s")
            if self._frame is None:
                assert self._error is not None
                raise self._error
            return self._frame, self._stamp

    @property
    def frames_captured(self) -> int:
        return self._count

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self._cap.release()

    def __enter__(self) -> CameraStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeCamera:
    """Renders what the eye camera would see from a panorama at the current gaze.

    Args:
        panorama: (3, H, W) uint8 equirect image.
        camera: the camera model (the frames are its size).
        gaze: a callable returning the current (azimuth, elevation) in radians, e.g.
            ``gimbal.read_angles``.
        render_scale: render through the same lens at this fraction of the camera's size and
            resize up (bilinear). Full-size fisheye maps cost ~0.2 s for each new elevation on
            a CPU; 0.25 keeps a fake robot near 30 Hz with 1/4 of the detail.
    """

    def __init__(
        self,
        panorama: torch.Tensor,
        camera: FisheyeCamera,
        gaze: Callable[[], tuple[float, float]],
        *,
        render_scale: float = 1.0,
    ):
        if not 0 < render_scale <= 1:
            raise ValueError(f"FakeCamera: render_scale must be in (0, 1], got {render_scale}")
        self.textures = EquirectTextures.from_images(panorama)
        self.camera = camera
        self.render_camera = camera if render_scale == 1 else camera.scaled(render_scale)
        self.gaze = gaze
        self.frames = 0

    def read(self, timeout: float = 1.0) -> tuple[np.ndarray, float]:
        az, el = self.gaze()
        image = as_numpy_image(render(self.textures, [az], [el], self.render_camera)[0])
        if self.render_camera is not self.camera:
            size = (self.camera.width, self.camera.height)
            image = cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
        self.frames += 1
        return image, time.monotonic()

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class Checkerboard:
    """A calibration board: inner-corner counts and square size in metres."""

    columns: int = 9
    rows: int = 6
    square_m: float = 0.025

    def object_points(self) -> np.ndarray:
        """(N, 1, 3) float64 corner positions on the board plane (z = 0), row-major."""
        grid = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2) * self.square_m
        return np.concatenate((grid, np.zeros((len(grid), 1))), 1).reshape(-1, 1, 3)


def calibrate_fisheye(
    images: Sequence[np.ndarray | str | Path], board: Checkerboard = Checkerboard()
) -> tuple[FisheyeCamera, float]:
    """Calibrate a fisheye camera from checkerboard images with ``cv2.fisheye.calibrate``.

    Returns the camera (the model the renderer uses) and the RMS reprojection error in pixels.
    Images where the board is not found are skipped; fewer than 3 usable ones is an error.
    """
    obj_pts, img_pts, size = [], [], None
    for item in images:
        img = cv2.imread(str(item), cv2.IMREAD_GRAYSCALE) if isinstance(item, (str, Path)) else item
        if img is None:
            raise CameraError(f"{item}: cannot be read as an image")
        gray = np.ascontiguousarray(
            img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), dtype=np.uint8
        )
        if size is not None and gray.shape[::-1] != size:
            raise CameraError(f"calibration images differ in size: {gray.shape[::-1]} vs {size}")
        size = gray.shape[::-1]
        found, corners = cv2.findChessboardCorners(
            gray,
            (board.columns, board.rows),
            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE,
        )
        if not found:
            continue
        corners = cv2.cornerSubPix(
            gray,
            corners,
            (5, 5),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4),
        )
        obj_pts.append(board.object_points())
        img_pts.append(corners.reshape(-1, 1, 2).astype(np.float64))
    if len(obj_pts) < 3 or size is None:
        raise CameraError(
            f"calibration needs at least 3 images showing the {board.columns}x{board.rows} board; found {len(obj_pts)}"
        )
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9)
    rms, K, D, _, _ = cv2.fisheye.calibrate(
        obj_pts, img_pts, size, np.eye(3), np.zeros((4, 1)), flags=flags, criteria=criteria
    )
    return FisheyeCamera.from_opencv(K, D, size), float(rms)

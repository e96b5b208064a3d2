"""Camera: newest-frame capture, the panorama-rendering fake, and fisheye calibration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from eyerl.hardware.camera import (
    CameraError,
    CameraStream,
    Checkerboard,
    FakeCamera,
    calibrate_fisheye,
)
from eyerl.render import FisheyeCamera


def test_stream_from_a_video_file(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for i in range(20):
        writer.write(np.full((48, 64, 3), i * 10, np.uint8))
    writer.release()
    with CameraStream(str(path)) as cam:
        frame, stamp = cam.read(timeout=5.0)
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and stamp > 0
    with pytest.raises(CameraError, match="cannot be opened"):
        CameraStream(str(tmp_path / "missing.avi"))


def test_fake_camera_renders_at_the_gimbal_angles(jordan_pond_small):
    cam = FisheyeCamera(96, 60, (53.0, 53.0, 47.5, 29.5), (-0.06, 0.0, 0.0, 0.0))
    gaze = [0.0, 0.0]
    fake = FakeCamera(jordan_pond_small, cam, lambda: (gaze[0], gaze[1]))
    a, _ = fake.read()
    gaze[0] = 1.0
    b, _ = fake.read()
    assert a.shape == (60, 96, 3) and a.dtype == np.uint8
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 5  # turning the eye changes the view


def test_fake_camera_at_a_lower_render_scale_sees_the_same_scene(jordan_pond_small):
    # Rendering through the scaled lens and resizing up gives the full-size frame, blurred.
    cam = FisheyeCamera(192, 120, (106.0, 106.0, 95.5, 59.5), (-0.06, 0.0, 0.0, 0.0))
    full = FakeCamera(jordan_pond_small, cam, lambda: (0.4, 0.2)).read()[0].astype(float)
    fast = FakeCamera(jordan_pond_small, cam, lambda: (0.4, 0.2), render_scale=0.5)
    half = fast.read()[0].astype(float)
    turned = FakeCamera(jordan_pond_small, cam, lambda: (0.6, 0.2), render_scale=0.5)
    assert half.shape == full.shape == (120, 192, 3)
    # Much closer to the full render than a view 11 degrees away is.
    assert np.abs(half - full).mean() < 0.4 * np.abs(turned.read()[0] - full).mean()
    with pytest.raises(ValueError, match="render_scale"):
        FakeCamera(jordan_pond_small, cam, lambda: (0.0, 0.0), render_scale=0.0)


def test_a_scaled_fisheye_keeps_every_ray_on_the_same_relative_pixel():
    cam = FisheyeCamera(1920, 1200, (1059.0, 1059.0, 959.5, 599.5), (-0.06, 0.01, 0.0, 0.0))
    small = cam.scaled(0.25)
    assert (small.width, small.height) == (480, 300)
    d = torch.tensor([[0.3, -0.2, 1.0], [-0.5, 0.4, 0.8]], dtype=torch.float64)
    u, v, _ = cam.project(d)
    us, vs, _ = small.project(d)
    torch.testing.assert_close((us + 0.5) * 4 - 0.5, u)
    torch.testing.assert_close((vs + 0.5) * 4 - 0.5, v)


def _board_image(
    cam: FisheyeCamera, board: Checkerboard, R: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Render a checkerboard at pose (R, t) in the camera frame through the fisheye, 2x2 supersampled."""
    ss = 2
    v, u = np.mgrid[0 : cam.height * ss, 0 : cam.width * ss].astype(np.float64)
    d, valid = cam.pixel_rays(
        torch.from_numpy((u + 0.5) / ss - 0.5), torch.from_numpy((v + 0.5) / ss - 0.5)
    )
    d = d.numpy()
    n = R[:, 2]
    s = (n @ t) / np.clip(d @ n, 1e-9, None)
    p = d * s[..., None] - t
    local = p @ R  # board coordinates
    sq = board.square_m
    x, y = local[..., 0] / sq + 1, local[..., 1] / sq + 1  # corners at integer coordinates
    inside = (
        (x >= 0)
        & (x <= board.columns + 1)
        & (y >= 0)
        & (y <= board.rows + 1)
        & (s > 0)
        & valid.numpy()
    )
    white = (np.floor(x) + np.floor(y)) % 2 == 0
    img = np.where(inside, np.where(white, 230.0, 25.0), 128.0)
    return cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA).astype(np.uint8)


def test_fisheye_calibration_recovers_a_known_camera():
    truth = FisheyeCamera(480, 360, (195.0, 196.5, 241.0, 178.0), (-0.03, 0.01, -0.004, 0.0005))
    board = Checkerboard(columns=8, rows=6, square_m=0.03)
    rng = np.random.default_rng(0)
    images = []
    for _ in range(10):
        rx, ry, rz = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3)
        R = cv2.Rodrigues(np.array([rx, ry, rz]))[0]
        centre = np.array([board.columns * board.square_m / 2, board.rows * board.square_m / 2, 0])
        offset = np.array(
            [rng.uniform(-0.2, 0.2), rng.uniform(-0.12, 0.12), rng.uniform(0.22, 0.35)]
        )
        t = offset - R @ centre  # board origin in the camera frame
        images.append(_board_image(truth, board, R, t))
    cam, rms = calibrate_fisheye(images, board)
    assert rms < 0.5
    assert cam.K[0] == pytest.approx(truth.K[0], rel=0.02) and cam.K[1] == pytest.approx(
        truth.K[1], rel=0.02
    )
    assert cam.K[2] == pytest.approx(truth.K[2], abs=3.0) and cam.K[3] == pytest.approx(
        truth.K[3], abs=3.0
    )
    # The recovered model maps rays like the true one, within the region the boards covered.
    v, u = np.mgrid[90:280:30, 120:370:30].astype(np.float64)
    d, _ = truth.pixel_rays(torch.from_numpy(u), torch.from_numpy(v))
    pu, pv, _ = cam.project(d)
    assert float(np.hypot(pu.numpy() - u, pv.numpy() - v).max()) < 1.0
    assert math.isfinite(rms)


def test_calibration_needs_boards():
    with pytest.raises(CameraError, match="at least 3 images"):
        calibrate_fisheye([np.full((100, 100), 128, np.uint8)] * 3)

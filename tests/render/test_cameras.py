"""Camera models: pinhole geometry, and fisheye rays against OpenCV's own projection."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from eyerl.render import FisheyeCamera, PinholeCamera, eye_camera


def test_pinhole_focal_length_and_edges():
    cam = PinholeCamera(90, (200, 100))
    assert cam.focal_px == pytest.approx(100.0)
    rays = cam.rays()
    assert rays.directions.shape == (100, 200, 3) and bool(rays.valid.all())
    # The FOV spans the pixel edges: the left edge of pixel 0 is at -45 deg.
    u, v, _ = cam.project(torch.tensor([[-1.0, 0.0, 1.0]], dtype=torch.float64))
    assert float(u[0]) == pytest.approx(-0.5) and float(v[0]) == pytest.approx(49.5)
    torch.testing.assert_close(
        rays.directions.norm(dim=-1), torch.ones(100, 200, dtype=torch.float64)
    )


def test_pinhole_project_inverts_rays():
    cam = PinholeCamera(70, (64, 48))
    u, v, front = cam.project(cam.rays().directions)
    assert bool(front.all())
    gv, gu = torch.meshgrid(torch.arange(48.0), torch.arange(64.0), indexing="ij")
    torch.testing.assert_close(u, gu.double())
    torch.testing.assert_close(v, gv.double())


def _reprojection_error(cam: FisheyeCamera, step: int) -> float:
    v, u = np.mgrid[0 : cam.height : step, 0 : cam.width : step].astype(np.float64)
    d, valid = cam.pixel_rays(torch.from_numpy(u), torch.from_numpy(v))
    # OpenCV's fisheye model projects through x/z, so it only represents rays in front (theta < 90).
    valid &= d[..., 2] > 1e-6
    pts = d[valid].numpy().reshape(-1, 1, 3)
    proj, _ = cv2.fisheye.projectPoints(
        pts, np.zeros(3), np.zeros(3), cam.K_matrix, np.array(cam.D)
    )
    target = np.stack((u[valid.numpy()], v[valid.numpy()]), -1)
    return float(np.abs(proj.reshape(-1, 2) - target).max())


@pytest.mark.parametrize(
    "cam",
    [
        eye_camera(),
        FisheyeCamera(640, 480, (300.0, 305.0, 321.3, 238.7), (-0.02, 0.004, -0.001, 0.0002)),
        FisheyeCamera(
            320, 320, (100.0, 100.0, 159.5, 159.5), (0.0, 0.0, 0.0, 0.0)
        ),  # > 180 deg circle
    ],
)
def test_fisheye_rays_match_cv2_projectPoints(cam):
    err = _reprojection_error(cam, step=7)
    assert err < 0.01, f"max reprojection error {err:.4f} px"


def test_fisheye_from_opencv_calibration_output():
    K = np.array([[1000.0, 0, 955.1], [0, 1001.0, 603.2], [0, 0, 1]])
    D = np.array([[-0.05], [0.01], [-0.002], [0.0003]])  # cv2.fisheye.calibrate returns (4, 1)
    cam = FisheyeCamera.from_opencv(K, D, (1920, 1200))
    np.testing.assert_allclose(cam.K_matrix, K)
    assert cam.D == pytest.approx(tuple(D.ravel()))
    assert _reprojection_error(cam, step=41) < 0.01
    with pytest.raises(ValueError, match="K 3x3"):
        FisheyeCamera.from_opencv(K[:2], D, (1920, 1200))


def test_eye_camera_preset_like_the_real_eye():
    cam = eye_camera()
    assert (cam.width, cam.height) == (1920, 1200)
    assert cam.K[0] == pytest.approx(1059.0)
    edges = torch.tensor([-0.5, 1919.5], dtype=torch.float64)
    d, valid = cam.pixel_rays(edges, torch.full((2,), 599.5, dtype=torch.float64))
    fov = math.degrees(
        math.atan2(float(d[1, 0]), float(d[1, 2])) - math.atan2(float(d[0, 0]), float(d[0, 2]))
    )
    assert fov == pytest.approx(110.0, abs=0.01) and bool(valid.all())
    assert cam.rays() is cam.rays()  # computed once


def test_fisheye_marks_rays_beyond_the_model_invalid():
    # A strong negative k1 makes theta_d(theta) turn back: pixels beyond its peak see nothing.
    cam = FisheyeCamera(400, 400, (60.0, 60.0, 199.5, 199.5), (-0.3, 0.0, 0.0, 0.0))
    rays = cam.rays()
    assert bool(rays.valid[200, 200]) and not bool(rays.valid[0, 0])
    assert cam.max_theta < math.pi


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: PinholeCamera(0, 10), "fov_deg"),
        (lambda: PinholeCamera(190, 10), "fov_deg"),
        (lambda: PinholeCamera(60, (0, 10)), "size"),
        (lambda: FisheyeCamera(10, 10, (-1.0, 1.0, 5.0, 5.0)), "focal"),
        (lambda: FisheyeCamera(10, 10, (1.0, 1.0, 5.0, 5.0), (math.nan, 0.0, 0.0, 0.0)), "finite"),
    ],
)
def test_bad_camera_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()

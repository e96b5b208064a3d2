"""Each convention of docs/conventions.md, pinned against math and against real data."""

from __future__ import annotations

import math

import cv2
import numpy as np
import py360convert
import pytest
import torch

from eyerl.render import (
    PinholeCamera,
    R_world_camera,
    angles_to_equirect,
    direction_to_angles,
    equirect_to_angles,
    gaze_direction,
    render,
)
from tests.conftest import TEST_DATA

deg = math.radians


def test_gaze_direction_formula_and_round_trip():
    az = torch.tensor([0.0, 0.5, -2.0, 3.0], dtype=torch.float64)
    el = torch.tensor([0.0, 0.3, -1.2, 1.5], dtype=torch.float64)
    d = gaze_direction(az, el)
    expected = torch.stack((el.cos() * az.cos(), el.cos() * az.sin(), el.sin()), -1)
    torch.testing.assert_close(d, expected)
    a2, e2 = direction_to_angles(d)
    torch.testing.assert_close(a2, az)
    torch.testing.assert_close(e2, el)
    # Positive azimuth turns left (+y), positive elevation looks up (+z).
    assert gaze_direction(torch.tensor(deg(90)), torch.tensor(0.0))[1] > 0.99
    assert gaze_direction(torch.tensor(0.0), torch.tensor(deg(90)))[2] > 0.99


def test_camera_axes_in_world():
    az, el = torch.tensor([0.7], dtype=torch.float64), torch.tensor([-0.4], dtype=torch.float64)
    R = R_world_camera(az, el)[0]
    torch.testing.assert_close(R[:, 2], gaze_direction(az, el)[0])  # z forward = gaze
    assert abs(float(R[2, 0])) < 1e-12  # x (right) stays horizontal: no roll
    # x right = the gaze turned 90 deg to the right; y down completes a right-handed frame.
    torch.testing.assert_close(
        R[:, 0], gaze_direction(az - math.pi / 2, torch.zeros(1, dtype=torch.float64))[0]
    )
    torch.testing.assert_close(R[:, 1], torch.linalg.cross(R[:, 2], R[:, 0]))
    assert float(R[2, 1]) < 0  # image y points down when level


def test_equirect_pixel_mapping():
    w, h = 800, 400
    # Centre column straight ahead, the image's right side to the right (negative azimuth).
    az, el = equirect_to_angles(
        torch.tensor([w / 2 - 0.5, w - 0.5, -0.5]), torch.tensor([h / 2 - 0.5, -0.5, h - 0.5]), w, h
    )
    torch.testing.assert_close(az, torch.tensor([0.0, -math.pi, math.pi]))
    torch.testing.assert_close(el, torch.tensor([0.0, math.pi / 2, -math.pi / 2]))
    u = torch.rand(100, dtype=torch.float64) * w
    v = torch.rand(100, dtype=torch.float64) * h
    u2, v2 = angles_to_equirect(*equirect_to_angles(u, v, w, h), w, h)
    torch.testing.assert_close(u2, u)
    torch.testing.assert_close(v2, v)


def test_image_right_is_world_right():
    cam = PinholeCamera(90, 64)
    rays = cam.rays().directions  # camera frame
    R = R_world_camera(torch.zeros((), dtype=torch.float64), torch.zeros((), dtype=torch.float64))
    az, el = direction_to_angles(rays @ R.T)
    assert float(az[32, 63]) < 0 < float(az[32, 0])  # right edge turns right
    assert float(el[0, 32]) > 0 > float(el[63, 32])  # top row looks up


def _py360_fov(fov_deg: float, size: int) -> float:
    """py360convert puts the FOV on the edge pixel centres; convert to our edge convention."""
    f = ((size - 1) / 2) / math.tan(math.radians(fov_deg) / 2)
    return math.degrees(2 * math.atan((size / 2) / f))


def test_matches_py360convert_published_view(world_map):
    ref = cv2.cvtColor(
        cv2.imread(str(TEST_DATA / "world_map_e2p_fov60_u120_v23_300.png")), cv2.COLOR_BGR2RGB
    )
    view = render(world_map, deg(-120), deg(23), PinholeCamera(_py360_fov(60, 300), 300))[0]
    mad = np.abs(view.permute(1, 2, 0).numpy() - ref.astype(np.float32) / 255).mean()
    assert mad < 2 / 255, f"mean abs difference {mad * 255:.2f}/255"


@pytest.mark.parametrize(("az_deg", "el_deg"), [(0, 0), (75, 10), (-150, -30), (179, 40)])
def test_matches_py360convert_e2p(jordan_pond_small, az_deg, el_deg):
    # A magnifying view (footprint < 1 texel), so that our anti-aliasing samples the full
    # resolution level like py360convert's plain bilinear lookup does.
    img = jordan_pond_small.permute(1, 2, 0).numpy()
    ref = py360convert.e2p(
        img, fov_deg=20, u_deg=-az_deg, v_deg=el_deg, out_hw=(128, 128), mode="bilinear"
    )
    view = render(
        jordan_pond_small, deg(az_deg), deg(el_deg), PinholeCamera(_py360_fov(20, 128), 128)
    )[0]
    mad = np.abs(view.permute(1, 2, 0).numpy() - ref.astype(np.float32) / 255).mean()
    assert mad < 1 / 255, f"mean abs difference {mad * 255:.2f}/255"


# Face colours of the labelled cube (py360convert's demo_equirec.png), RGB.
FACES = {
    "+Z front": ((0, 0), (252, 1, 7)),
    "-X left": ((90, 0), (255, 255, 0)),
    "+X right": ((-90, 0), (113, 245, 22)),
    "-Z back": ((180, 0), (27, 42, 250)),
    "+Y up": ((0, 90), (220, 59, 254)),
    "-Y down": ((0, -90), (33, 255, 255)),
}


@pytest.mark.parametrize("face", list(FACES))
def test_axes_cube_face_in_each_direction(axes_cube, face):
    (az, el), rgb = FACES[face]
    view = render(axes_cube, deg(az), deg(el), PinholeCamera(30, 32))[0]
    # The corners of a narrow view avoid the white letters in each face's centre.
    corners = view[:, [0, 0, -1, -1], [0, -1, 0, -1]].T.numpy() * 255
    colour = np.median(corners, axis=0)
    assert np.abs(colour - np.array(rgb)).max() < 60, f"{face}: saw {colour.round()}"


def test_axes_cube_upright(axes_cube):
    view = render(axes_cube, 0.0, 0.0, PinholeCamera(160, 64))[0].numpy() * 255
    # The last rows look at the white mark round the nadir (red ~220 in the supersampled
    # truth, eyerl.render.reference); eight rows up the bottom face is cyan.
    top, bottom = view[:, 1, 32], view[:, -8, 32]
    assert top[0] > 180 and top[1] < 100 and top[2] > 180, (
        f"top row shows {top.round()}, not magenta"
    )
    assert bottom[0] < 160 and bottom[1] > 200 and bottom[2] > 200, (
        f"bottom row shows {bottom.round()}, not cyan"
    )

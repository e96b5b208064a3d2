"""The viewer's scene geometry follows docs/conventions.md (x forward, y left, z up)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from viser.transforms import SO3

from eyerl.render import eye_camera, gaze_direction
from eyerl.viewer import geometry as geo
from eyerl.viewer.gui import pyramid_strip


def test_sphere_texture_puts_the_centre_column_ahead_and_the_right_side_right():
    vertices, faces, uv = geo.panorama_sphere(2.0, n_azimuth=8, n_elevation=4)
    d = vertices / 2.0
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    ahead = np.argmin(np.linalg.norm(d - [1, 0, 0], axis=1))
    right = np.argmin(np.linalg.norm(d - [0, -1, 0], axis=1))
    up = np.argmax(d[:, 2])
    assert uv[ahead].tolist() == pytest.approx([0.5, 0.5])  # the image's centre
    assert uv[right, 0] == pytest.approx(0.75)  # right of centre in the image
    assert uv[up, 1] == pytest.approx(1.0)  # the top row (trimesh's v points up)
    # Faces wind towards the centre (seen from inside they are front faces).
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    centres = (a + b + c) / 3
    keep = np.linalg.norm(normals, axis=1) > 1e-9
    assert (np.einsum("ij,ij->i", normals[keep], centres[keep]) < 0).all()


def test_frustum_looks_along_the_gaze_without_roll():
    az, el = math.radians(30.0), math.radians(-20.0)
    R = SO3(geo.camera_wxyz(az, el)).as_matrix()  # columns: the camera's axes in the world
    expected = gaze_direction(torch.tensor(az), torch.tensor(el)).numpy()
    assert R[:, 2] == pytest.approx(expected, abs=1e-6)
    assert R[2, 0] == pytest.approx(0.0, abs=1e-9)  # x axis horizontal: no roll


def test_click_ray_from_inside_hits_the_sphere_at_its_direction():
    target = geo.directions(np.array(-1.0), np.array(0.4))
    origin = np.array([-2.0, 1.0, 0.5])
    point = 10.0 * target
    hit = geo.click_on_sphere(origin, point - origin, 10.0)
    assert hit == pytest.approx((-1.0, 0.4), abs=1e-9)
    assert geo.click_on_sphere(np.array([20.0, 0, 0]), np.array([0, 1.0, 0]), 10.0) is None


def test_trail_fades_from_old_to_new_along_great_circles():
    gazes = np.radians([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    points, colours = geo.trail_segments(gazes, 5.0, subdivide=3)
    assert points.shape == (6, 2, 3) and colours.shape == (6, 2, 3)
    assert np.allclose(np.linalg.norm(points, axis=-1), 5.0)
    assert colours[0, 0].tolist() == [60, 40, 90] and colours[-1, 1].tolist() == [255, 220, 0]
    assert geo.trail_segments(gazes[:1], 5.0)[0].shape == (0, 2, 3)


def test_preview_camera_keeps_the_eye_cameras_field_of_view():
    eye = eye_camera()
    small = geo.scaled_camera(eye, 192)
    assert (small.width, small.height) == (192, 120)
    assert geo.vertical_fov(small) == pytest.approx(geo.vertical_fov(eye), abs=1e-3)
    assert 1.0 < geo.vertical_fov(eye) < math.radians(110)


def test_pyramid_strip_puts_levels_side_by_side():
    crops = (np.zeros((4, 4, 3), np.uint8), np.ones((4, 4, 3), np.uint8))
    assert pyramid_strip(crops, gap=2).shape == (4, 10, 3)

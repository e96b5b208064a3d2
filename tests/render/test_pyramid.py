"""The foveal pyramid: its definition, and sim-real agreement on a real panorama."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from eyerl.render import (
    PYRAMID_PRESETS,
    EquirectTextures,
    FovealPyramid,
    eye_camera,
    gaze_direction,
    pyramid_from_frame,
    render,
    render_pyramid,
)
from eyerl.render.geometry import R_world_camera

deg = math.radians


def test_presets():
    assert PYRAMID_PRESETS["paper"].crop_sizes == (240.0, 480.0, 960.0, 1920.0)
    assert PYRAMID_PRESETS["paper"].resolution == 224
    release = PYRAMID_PRESETS["release"]
    assert (release.levels, release.resolution) == (3, 256)
    assert release.crop_sizes[0] == 320.0 and release.crop_sizes[-1] == 1920.0
    assert PYRAMID_PRESETS["no-fovea"].crop_sizes == (1920.0,)
    with pytest.raises(ValueError, match="fovea_px"):
        FovealPyramid(fovea_px=4000.0)


def test_every_level_is_centred_on_the_gaze():
    pyr = FovealPyramid(levels=3, resolution=32, fovea_px=300.0)
    rays = pyr.rays()
    assert rays.directions.shape == (3, 32, 32, 3)
    az, el = torch.tensor(0.4, dtype=torch.float64), torch.tensor(-0.2, dtype=torch.float64)
    centre = rays.directions[:, 15:17, 15:17].mean(dim=(1, 2))  # 4 pixels around the image centre
    world = centre @ R_world_camera(az, el).T
    world = world / world.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(world, gaze_direction(az, el).expand(3, 3), atol=1e-6, rtol=0)


def test_levels_nest():
    # The fovea is the centre of the next level up: downsizing level 0 matches that centre.
    pyr = FovealPyramid(levels=2, resolution=128, fovea_px=480.0, full_px=960.0)
    from eyerl.data import default_panorama, load_panorama

    pano = load_panorama(default_panorama(), size=(2048, 1024))
    views = render_pyramid(pano, 0.3, 0.05, pyr)[0]
    fovea_small = torch.nn.functional.avg_pool2d(views[0][None], 2)[0]
    centre = views[1][:, 32:96, 32:96]
    assert float((fovea_small - centre).abs().mean()) < 0.03


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / np.mean((a - b) ** 2)))


def test_sim_matches_real_crop_and_area_resize(jordan_pond):
    """Each level rendered straight from the panorama vs the real pipeline: render the full
    eye image at full resolution, crop it and area-resize (as the robot does with its camera)."""
    textures = EquirectTextures.from_images(jordan_pond)
    pyr = PYRAMID_PRESETS["paper"]
    az, el = [deg(-30.0)], [deg(8.0)]
    eye = render(textures, az, el, eye_camera())[0]  # (3, 1200, 1920)
    real = pyramid_from_frame(eye.permute(1, 2, 0).numpy(), pyr)
    sim = render_pyramid(textures, az, el, pyr)[0]
    for level in range(pyr.levels):
        psnr = _psnr(sim[level].numpy(), real[level].numpy())
        assert psnr >= 30.0, f"level {level}: PSNR {psnr:.1f} dB"


def test_pyramid_from_frame_checks_the_frame_size():
    with pytest.raises(ValueError, match="1920x1200"):
        pyramid_from_frame(np.zeros((100, 100, 3), np.uint8), FovealPyramid(camera=eye_camera()))

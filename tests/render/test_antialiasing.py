"""Anisotropic anti-aliasing against a supersampled, box-filtered truth (issue #18, item 0).

The truth (``eyerl.render.reference.supersampled_view``) renders each view 6x larger by
bilinear sampling and area-filters it down, so each pixel is the panorama's mean over its
footprint. eyerl must be at least as close to it as plain bilinear sampling (py360convert's
method) at every gaze, and clearly closer where the view is minified: looking down or up,
where rows are stretched by 1 / cos(latitude), and in wide views.
"""

from __future__ import annotations

import math

import pytest
import torch

from eyerl.data import assets_dir, load_panorama
from eyerl.render import EquirectTextures, PinholeCamera, render, sampler_for
from eyerl.render.maps import MAX_TAPS, equirect_uv, footprint_axes
from eyerl.render.reference import bilinear_view, supersampled_view

deg = math.radians

# (name, azimuth deg, elevation deg, fov deg, size px, minified). The first four are the
# issue's gazes on Jordan Pond at 1024x512, sized so the view centre is not minified.
GAZES = [
    ("up", 30.0, 49.0, 58.0, 162, True),
    ("level", 30.0, 0.0, 58.0, 162, False),
    ("down", 30.0, -51.0, 58.0, 162, True),
    ("down-narrow", 30.0, -43.0, 53.0, 145, True),
    ("wide-level", 100.0, 0.0, 90.0, 128, True),
    ("wide-down", 100.0, -60.0, 90.0, 128, True),
    # Barely minified (1.2 texels per pixel): where a coarser level would over-blur.
    ("barely-minified", 100.0, -20.0, 40.0, 96, False),
]


@pytest.fixture(scope="module")
def textured() -> dict[str, torch.Tensor]:
    """Two textured 1024x512 panoramas: a photo (rock, water, trees) and the Earth."""
    return {
        "jordan_pond": load_panorama(assets_dir() / "jordan_pond_4096x2048.jpg", size=(1024, 512)),
        "blue_marble": load_panorama(assets_dir() / "earth_blue_marble_1024x512.jpg"),
    }


def mean_error_255(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().mean()) * 255


@pytest.mark.parametrize("backend", ["opencv", "torch"])
@pytest.mark.parametrize("pano", ["jordan_pond", "blue_marble"])
def test_closer_to_the_supersampled_truth_than_bilinear(textured, pano, backend):
    image = textured[pano]
    tex = EquirectTextures.from_images(image)
    report = []
    for name, az_deg, el_deg, fov, size, minified in GAZES:
        cam = PinholeCamera(fov, size)
        az, el = deg(az_deg), deg(el_deg)
        truth = supersampled_view(image, az, el, cam)
        ours = render(tex, torch.tensor([az]), torch.tensor([el]), cam, backend=backend)[0]
        plain = bilinear_view(image, az, el, cam)
        e_ours, e_plain = mean_error_255(ours, truth), mean_error_255(plain, truth)
        report.append(f"{name}: eyerl {e_ours:.2f} vs bilinear {e_plain:.2f} (/255)")
        # At least as close everywhere (a hair of float noise where both are the same samples).
        assert e_ours <= e_plain + 0.01, report
        if minified:
            assert e_ours < 0.8 * e_plain, report


def test_footprint_is_stretched_along_rows_by_one_over_cos_latitude():
    # A narrow view's centre ray at elevation el: its footprint is 1 / cos(el) times longer
    # along u than along v, the major axis along u.
    cam = PinholeCamera(10, 33)
    for el_deg in (0.0, 45.0, -60.0):
        un, vn, _, _ = equirect_uv(cam.rays().directions[None], deg(el_deg))
        major, minor, du, dv = (x[0, 16, 16] for x in footprint_axes(un, vn, 2048, 1024))
        assert float(major / minor) == pytest.approx(1 / math.cos(deg(el_deg)), rel=0.02)
        if el_deg != 0.0:
            assert abs(float(du)) > 0.999 and abs(float(dv)) < 0.05


def test_taps_only_where_the_footprint_is_anisotropic(jordan_pond_small):
    tex = EquirectTextures.from_images(jordan_pond_small)
    sampler = sampler_for(PinholeCamera(20, 64))  # 0.9 texels per pixel at the centre
    level = sampler.cache(tex).exact(0.0)
    down = sampler.cache(tex).exact(deg(-60.0))
    # Near the horizon a narrow view takes one bilinear sample per pixel, as before.
    assert level.taps.used == 1
    # Looking down 60 deg the rows are stretched 2x: every pixel averages taps along u.
    assert 2 <= down.taps.used <= MAX_TAPS
    assert down.taps.pixel.unique().numel() == 64 * 64
    weights = down.taps.weight.sum(0)
    torch.testing.assert_close(weights, torch.ones_like(weights))

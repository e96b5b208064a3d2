"""The batched sampler: seam wrap, batching, backends, the elevation correction, anti-aliasing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from eyerl.render import (
    EquirectTextures,
    FovealPyramid,
    PinholeCamera,
    eye_camera,
    render,
    render_pyramid,
    sampler_for,
)
from eyerl.render.maps import compute_entry, equirect_uv
from eyerl.render.reference import bilinear_view, supersampled_view
from eyerl.render.texture import AtlasLayout

deg = math.radians


def test_seam_wraps_like_a_rolled_panorama(jordan_pond_small):
    # Rolling the panorama by half its width turns the world by pi: a view across the seam of
    # the original is a view of the middle of the rolled one.
    rolled = torch.roll(jordan_pond_small, shifts=jordan_pond_small.shape[-1] // 2, dims=-1)
    cam = PinholeCamera(70, 96)
    az = torch.tensor([deg(179.0), deg(-178.0), deg(180.0)])
    el = torch.tensor([0.0, deg(20.0), deg(-35.0)])
    a = render(jordan_pond_small, az, el, cam)
    b = render(rolled, az - math.pi, el, cam)
    assert (a - b).abs().max() < 2e-3
    assert a.std() > 0.05  # a real image, not a blank


def test_batch_equals_one_by_one_and_backends_agree(jordan_pond_small):
    cam = PinholeCamera(55, (80, 60))
    az = torch.tensor([0.3, -2.9, 1.7, 3.1])
    el = torch.tensor([0.1, -0.6, 0.9, 0.0])
    batch = render(jordan_pond_small, az, el, cam)
    assert batch.shape == (4, 3, 60, 80) and batch.dtype == torch.float32
    for i in range(4):
        torch.testing.assert_close(
            render(jordan_pond_small, az[i : i + 1], el[i : i + 1], cam)[0], batch[i]
        )
    torch.testing.assert_close(
        render(jordan_pond_small, az, el, cam, backend="torch"), batch, atol=1e-4, rtol=0
    )


def test_one_panorama_per_gaze(jordan_pond_small, world_map):
    import torch.nn.functional as F

    other = (
        F.interpolate(world_map[None].float(), size=(512, 1024), mode="area")[0]
        .round()
        .to(torch.uint8)
    )
    both = torch.stack((jordan_pond_small, other))
    cam = PinholeCamera(60, 48)
    views = render(both, [0.5, 0.5], [0.2, 0.2], cam)
    torch.testing.assert_close(views[0], render(jordan_pond_small, 0.5, 0.2, cam)[0])
    torch.testing.assert_close(views[1], render(other, 0.5, 0.2, cam)[0])
    # The torch backend samples all panoramas of the batch in one call, each view its own.
    torch.testing.assert_close(
        render(both, [0.5, 0.5], [0.2, 0.2], cam, backend="torch"), views, atol=1e-4, rtol=0
    )


def test_uint8_and_float_scales(jordan_pond_small):
    cam = PinholeCamera(60, 32)
    v8 = render(jordan_pond_small, 0.0, 0.0, cam)
    assert 0.0 <= float(v8.min()) and float(v8.max()) <= 1.0
    vf = render(jordan_pond_small.float() * 4.0, 0.0, 0.0, cam)  # e.g. linear HDR radiance
    torch.testing.assert_close(vf, v8 * 255 * 4.0, atol=1e-3, rtol=1e-5)


def tap_counts(entry) -> torch.Tensor:
    """(V, h, w) taps each pixel of a map entry averages."""
    counts = torch.ones(entry.A.numel())
    counts[entry.taps.pixel] = (1 / entry.taps.weight[0]).round()
    return counts.view_as(entry.A)


def test_elevation_correction_matches_exact_maps():
    cam = PinholeCamera(40, 64)
    rays = cam.rays()
    layout = AtlasLayout.for_size(2048, 1024)
    sampler = sampler_for(cam)
    tex = EquirectTextures(layout, torch.zeros(3, 1, layout.atlas_height, layout.atlas_width))
    cache = sampler.cache(tex)
    for el_deg in (0.2, 13.37, -41.1, 62.24):
        el = deg(el_deg)
        bins, eps = cache.split(torch.tensor([el]))
        e = cache.get(bins[0])
        exact = compute_entry(rays.directions[None], rays.valid[None], layout, el)
        # Compare where both pick the same mip level and tap count (either can flip at a
        # boundary; the centre map samples an anisotropic pixel's first tap).
        same = (exact.S == e.S) & (exact.B > e.B.min() - 1)
        same &= tap_counts(exact) == tap_counts(e)
        x = e.A + float(eps[0]) * e.DX
        y = e.B + float(eps[0]) * e.DY
        # A column step spans cos(latitude) of a row step on the sphere: levels chosen by the
        # footprint's minor axis put high-latitude pixels on levels up to 1 / cos(latitude)
        # finer, so the x error is measured as an arc, in texels of the pixel's level. The
        # bound is 0.03 texels: levels sit half an octave finer than the footprint (maps.
        # LEVEL_BIAS, so texels are sqrt(2) smaller), and a first tap off the pixel's centre
        # is corrected with the centre's derivative.
        _, vn, _, _ = equirect_uv(rays.directions[None], el)
        arc = torch.cos(math.pi * (0.5 - vn)).to(torch.float32)
        assert float(((x - exact.A) * arc)[same].abs().max()) < 0.03, el_deg
        assert float((y - exact.B)[same].abs().max()) < 0.03, el_deg


def test_wide_view_of_fine_stripes_is_anti_aliased():
    # 1-pixel vertical stripes: sampled without prefiltering, a wide view would alias into
    # coarse bands; through the mip pyramid it becomes the stripes' mean grey, keeping no more
    # stripe contrast than the box-filtered truth does (some survives at the view's edges,
    # where a pinhole's pixels cover less of the sphere).
    h, w = 512, 1024
    stripes = (torch.arange(w) % 2).to(torch.uint8).mul(255).expand(3, h, w).contiguous()
    cam = PinholeCamera(120, 64)
    view = render(stripes, 0.0, 0.0, cam)[0]
    truth = supersampled_view(stripes, 0.0, 0.0, cam)
    plain = bilinear_view(stripes, 0.0, 0.0, cam)
    assert abs(float(view.mean()) - 0.5) < 0.02
    assert float(view.std()) < float(truth.std()) + 0.005  # truth 0.05; bilinear 0.29
    assert (view - truth).abs().mean() < (plain - truth).abs().mean() / 4


def test_magnified_view_keeps_full_resolution(jordan_pond):
    # A narrow view samples the full-resolution level: its detail survives.
    view = render(jordan_pond, 0.0, deg(-10.0), PinholeCamera(10, 128))[0]
    assert float(view.std()) > 0.05


def test_invalid_pixels_are_black(jordan_pond_small):
    pyr = FovealPyramid(levels=2, resolution=64, fovea_px=480.0)
    views = render_pyramid(jordan_pond_small, 0.0, 0.0, pyr)
    valid = pyr.rays().valid
    top = views[0, 1]
    assert not bool(valid[1].all())  # the full-frame crop reaches beyond a 1920x1200 sensor
    assert float(top[:, ~valid[1]].abs().max()) == 0.0
    assert float(top[:, valid[1]].mean()) > 0.1
    eye = render(jordan_pond_small, 0.0, 0.0, eye_camera())
    assert eye.shape == (1, 3, 1200, 1920)


@pytest.mark.parametrize(
    ("panorama", "az", "el", "match"),
    [
        (torch.zeros(3, 100, 100, dtype=torch.uint8), 0.0, 0.0, "2:1"),
        (torch.zeros(100, 200, dtype=torch.uint8), 0.0, 0.0, "shape"),
        (torch.zeros(4, 100, 200, dtype=torch.uint8), 0.0, 0.0, "shape"),
        (torch.zeros(3, 100, 200, dtype=torch.int32), 0.0, 0.0, "dtype"),
        (torch.full((3, 100, 200), math.nan), 0.0, 0.0, "NaN"),
        (np.zeros((100, 200, 3), np.uint8), 0.0, 0.0, "torch.Tensor"),
        (torch.zeros(3, 100, 200), [0.0, math.nan], [0.0, 0.0], "azimuth"),
        (torch.zeros(3, 100, 200), [0.0], [math.inf], "elevation"),
        (torch.zeros(3, 100, 200), [0.0, 1.0], [0.0], "one shape"),
        (torch.zeros(3, 100, 200), [[0.0]], [[0.0]], "azimuth"),
        (torch.zeros(2, 3, 100, 200), [0.0, 1.0, 2.0], [0.0, 0.0, 0.0], "2 panoramas for 3 gazes"),
    ],
)
def test_bad_input_gets_a_clear_error(panorama, az, el, match):
    with pytest.raises((ValueError, TypeError), match=match):
        render(panorama, az, el, PinholeCamera(60, 16))


def test_half_precision_textures_keep_subtexel_accuracy(jordan_pond_small):
    # The torch (CUDA) path with fp16 textures: coordinates stay float32, so only the texel
    # values are rounded.
    cam = PinholeCamera(30, 48)
    az, el = torch.tensor([2.5, -0.4]), torch.tensor([0.3, -0.1])
    ref = render(jordan_pond_small, az, el, cam)
    half = EquirectTextures.from_images(jordan_pond_small, dtype=torch.float16)
    out = render(half, az, el, cam)
    assert out.dtype == torch.float16
    assert float((out.float() - ref).abs().max()) < 2e-3


def test_exact_mode_matches_the_cached_path_and_caches_nothing(jordan_pond_small):
    cam = PinholeCamera(45, 40)
    sampler = sampler_for(cam)
    tex = EquirectTextures.from_images(jordan_pond_small)
    before = len(sampler.cache(tex))
    az, el = torch.tensor([1.0, -2.0]), torch.tensor([deg(7.3), deg(-22.9)])
    exact = sampler(tex, az, el, exact=True)
    assert len(sampler.cache(tex)) == before
    diff = (exact - sampler(tex, az, el)).abs()
    # Equal but where a pixel's mip level flips between the exact and the grid elevation.
    assert float((diff > 2e-3).float().mean()) < 0.01 and float(diff.mean()) < 1e-3


@pytest.mark.parametrize("backend", ["opencv", "torch"])
def test_uint8_textures_render_like_float_ones(jordan_pond_small, backend):
    cam = PinholeCamera(50, (64, 48))
    az, el = torch.tensor([0.4, 3.0]), torch.tensor([0.1, -0.7])
    ref = render(jordan_pond_small, az, el, cam)
    small = EquirectTextures.from_images(jordan_pond_small, dtype=torch.uint8)
    assert small.atlas.dtype == torch.uint8
    out = render(small, az, el, cam, backend=backend)
    assert out.dtype == torch.float32
    # Mip levels rounded to 8 bits and (OpenCV) 8-bit bilinear results: within 2 grey levels.
    assert float((out - ref).abs().max()) < 2.5 / 255


def test_textures_give_back_their_full_resolution_images(world_map: torch.Tensor) -> None:
    images = [world_map, world_map.flip(-1)]
    tex = EquirectTextures.from_images(images)
    for i, image in enumerate(images):
        torch.testing.assert_close(tex.image(i), image.float() / 255, atol=1e-6, rtol=0)
    assert torch.equal(EquirectTextures.from_images(images, dtype=torch.uint8).image(1), images[1])

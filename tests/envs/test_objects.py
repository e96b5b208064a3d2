"""Pasted objects land where their annotation says, on a real panorama."""

from __future__ import annotations

import math

import pytest
import torch

from eyerl.data import load_panorama
from eyerl.data.objects import SceneObject, disc_sprite, paste_sprite
from eyerl.envs import make_search_env
from eyerl.render import FovealPyramid, PinholeCamera, render


def red_centroid(view: torch.Tensor) -> tuple[float, float, int]:
    """Centroid (x, y) in pixels of the sprite's red disc, and its pixel count."""
    r, g, b = view
    red = (r > 0.6) & (g < 0.25) & (b < 0.25)
    ys, xs = torch.nonzero(red, as_tuple=True)
    return float(xs.float().mean()), float(ys.float().mean()), int(red.sum())


def test_pasted_sprite_renders_centred_toward_its_annotation(panoramas_dir):
    pano = load_panorama(panoramas_dir / "jordan_pond_4096x2048.jpg", size=(2048, 1024))
    for az_deg, el_deg in [(30.0, 10.0), (-170.0, -25.0), (179.5, 0.0), (80.0, 50.0)]:
        obj = SceneObject("disc", math.radians(az_deg), math.radians(el_deg), math.radians(6.0))
        pasted = paste_sprite(pano, disc_sprite(), obj)
        view = render(pasted, obj.azimuth, obj.elevation, PinholeCamera(30.0, 128))[0]
        x, y, n = red_centroid(view)
        assert n > 500, (az_deg, el_deg, n)
        assert abs(x - 63.5) < 1.0 and abs(y - 63.5) < 1.0, (az_deg, el_deg, x, y)
        # Elsewhere the panorama is untouched.
        away = render(pasted, obj.azimuth + math.pi, 0.0, PinholeCamera(30.0, 64))
        torch.testing.assert_close(
            away, render(pano, obj.azimuth + math.pi, 0.0, PinholeCamera(30.0, 64))
        )


def test_object_search_targets_are_the_pasted_sprites(panoramas_dir):
    env = make_search_env(
        [panoramas_dir / "jordan_pond_4096x2048.jpg"],
        batch_size=4,
        task="object_search",
        panorama_width=1024,
        pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0),
        pasted_per_panorama=3,
    )
    td = env.reset()
    base = env.base_env
    d = td["target_direction"].double()
    az, el = torch.atan2(d[:, 1], d[:, 0]), torch.asin(d[:, 2].clamp(-1, 1))
    tex = base._state["texture"]
    for i in range(4):
        one = type(base.textures)(
            base.textures.layout, base.textures.atlas[:, int(tex[i]) : int(tex[i]) + 1]
        )
        view = render(one, az[i : i + 1], el[i : i + 1], PinholeCamera(30.0, 96))[0]
        x, y, n = red_centroid(view)
        assert n > 100 and abs(x - 47.5) < 1.5 and abs(y - 47.5) < 1.5, (i, x, y, n)
    radius = torch.rad2deg(td["target_radius"])
    assert bool(((radius >= 4.0 - 1e-4) & (radius <= 8.0 + 1e-4)).all())


def test_object_search_can_start_looking_away_from_the_object(panoramas_dir):
    """start_away_deg: every episode starts 70-150 degrees of azimuth from its object (either
    side, on the lattice), as the object-search protocol does; only for object search."""
    import pytest

    from eyerl.render import direction_to_angles, wrap_angle

    kw = dict(
        batch_size=64, task="object_search", panorama_width=256, continuous_start=False,
        pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0), pasted_per_panorama=3,
    )  # fmt: skip
    env = make_search_env(
        [panoramas_dir / "venice_sunset_1024x512.hdr"], start_away_deg=(70.0, 150.0), **kw
    )
    offsets = []
    for _ in range(3):
        td = env.reset()
        obj_az, _ = direction_to_angles(td["target_direction"].double())
        gaze = td["gaze_angles"].double()
        offsets.append(torch.rad2deg(wrap_angle(gaze[:, 0] - obj_az)))
        step = torch.rad2deg(gaze) / 10.0
        assert torch.allclose(step, step.round(), atol=1e-6)  # on the 10-degree lattice
    off = torch.cat(offsets)
    # The object's own direction is not on the lattice: snapping moves the offset by <= 5 deg.
    assert bool(((off.abs() >= 65.0) & (off.abs() <= 155.0)).all()), off
    assert 0.3 < float((off > 0).float().mean()) < 0.7  # both sides
    with pytest.raises(ValueError, match="start_away_deg needs task='object_search'"):
        make_search_env([panoramas_dir / "venice_sunset_1024x512.hdr"], start_away_deg=(70.0, 150.0),
                        **{**kw, "task": "scene_search"})  # fmt: skip


def test_paste_seed_fixes_the_placements_whatever_the_env_seed(panoramas_dir):
    def placements(seed: int, paste_seed: int | None) -> list[tuple[float, float, float]]:
        env = make_search_env(
            [panoramas_dir / "jordan_pond_4096x2048.jpg"], batch_size=2, seed=seed,
            task="object_search", panorama_width=256, pasted_per_panorama=3,
            pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0), paste_seed=paste_seed,
        )  # fmt: skip
        objects = env.base_env._objects
        return [(o.azimuth, o.elevation, o.radius) for objs in objects for o in objs]

    shared = placements(0, paste_seed=7)
    assert len(shared) == 3 and placements(1, paste_seed=7) == shared  # training seeds share them
    assert placements(0, paste_seed=8) != shared
    assert placements(0, None) != placements(1, None)  # by default they follow the env's seed


def test_objects_are_pasted_inside_the_band_where_the_task_puts_them(panoramas_dir):
    def placements(**band) -> torch.Tensor:
        env = make_search_env(
            [panoramas_dir / "jordan_pond_4096x2048.jpg"], batch_size=2, task="object_search",
            panorama_width=256, pasted_per_panorama=40, paste_seed=3,
            pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0), **band,
        )  # fmt: skip
        objs = [o for objects in env.base_env._objects for o in objects]
        return torch.tensor([(o.azimuth, o.elevation) for o in objs]).rad2deg()

    table = placements(paste_elevation_deg=(-55.0, -35.0), paste_azimuth_deg=90.0)
    assert len(table) == 40
    assert table[:, 1].min() >= -55.0 - 1e-9 and table[:, 1].max() <= -35.0 + 1e-9
    assert table[:, 0].abs().max() <= 90.0 + 1e-9 and table[:, 0].abs().max() > 60.0
    anywhere = placements()
    assert anywhere[:, 1].max() > -35.0 and anywhere[:, 0].abs().max() > 90.0
    with pytest.raises(ValueError, match="paste_elevation_deg"):
        placements(paste_elevation_deg=(-80.0, -35.0))  # below the eye's -60 deg limit
    with pytest.raises(ValueError, match="paste_azimuth_deg"):
        placements(paste_azimuth_deg=0.0)


def test_pasted_objects_are_drawn_from_the_sprites_asked_for(panoramas_dir):
    """sprites ("disc", "bucket"): both kinds are pasted (red or blue at the object's centre);
    by default only the disc."""

    def env_of(**kw):
        return make_search_env(
            [panoramas_dir / "jordan_pond_4096x2048.jpg"], batch_size=2, task="object_search",
            panorama_width=512, pasted_per_panorama=12, paste_seed=3, sprite_radius_deg=(8.0, 8.0),
            pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0), **kw,
        ).base_env  # fmt: skip

    def centre_colours(env) -> list[str]:
        """Red or blue at each pasted object's centre, from the env's pasting re-run (its
        placements have their own seed, so they come out the same)."""
        env._objects.clear()
        env._texture_panorama.clear()
        image = load_panorama(panoramas_dir / "jordan_pond_4096x2048.jpg", size=(512, 256))
        out = []
        for texture, (obj,) in zip(env._object_textures([image]), env._objects, strict=True):
            _, h, w = texture.shape
            u = int((0.5 - obj.azimuth / (2 * math.pi)) * w) % w
            v = int((0.5 - obj.elevation / math.pi) * h)
            r, _, b = texture[:, v, u].tolist()
            out.append("red" if r > b else "blue")
        return out

    one, both = env_of(), env_of(sprites=("disc", "bucket"))
    assert set(centre_colours(one)) == {"red"}
    assert set(centre_colours(both)) == {"red", "blue"}
    with pytest.raises(ValueError, match="sprites"):
        env_of(sprites=("towel",))

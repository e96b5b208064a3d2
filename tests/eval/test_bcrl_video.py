"""BC-RL rollout videos: tool paths land where the eye sees them, the MP4 decodes with one frame
per state and the hand's path drawn, it is written atomically, and the recipes write it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import av
import numpy as np
import pytest
import torch

from eyerl.data import assets_dir, write_synth_dataset
from eyerl.envs import ACTION_SETS, make_search_env
from eyerl.eval.video import eye_panel, eye_panel_pixels, write_bcrl_rollout
from eyerl.render import FovealPyramid, R_world_camera, gaze_direction, render_pyramid
from eyerl.train.bcrl import bcrl_hand, fixed_gaze_eye, make_bcrl_env
from tests.recipes.test_scene_search import load

PYRAMID = FovealPyramid()  # the paper's: the eye camera's full width is the widest level
SIZE = 256
CENTRE = SIZE / 2 - 0.5  # OpenCV pixel centres


def camera_axes(az: float, el: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The gaze direction and the camera's left and up, in the world frame."""
    R = R_world_camera(torch.tensor(az, dtype=torch.float64), torch.tensor(el, dtype=torch.float64))
    return R[:, 2], -R[:, 0], -R[:, 1]  # OpenCV camera axes: x right, y down, z forward


def test_point_along_the_gaze_lands_at_the_centre_and_behind_is_dropped() -> None:
    az, el = math.radians(30.0), math.radians(-20.0)
    ahead = gaze_direction(torch.tensor(az), torch.tensor(el)).double()
    points = torch.stack((2.0 * ahead, -0.5 * ahead, torch.zeros(3, dtype=torch.float64)))
    px, ok = eye_panel_pixels(points, az, el, PYRAMID, SIZE)
    assert ok.tolist() == [True, False, False]  # behind the eye; no direction at all
    np.testing.assert_allclose(px[0], [CENTRE, CENTRE], atol=1e-6)


def test_left_and_up_of_the_gaze_land_left_and_up_of_centre() -> None:
    az, el = math.radians(-50.0), math.radians(25.0)
    ahead, left, up = camera_axes(az, el)
    points = torch.stack((ahead + 0.2 * left, ahead + 0.2 * up, ahead - 0.2 * left - 0.2 * up))
    px, ok = eye_panel_pixels(points, az, el, PYRAMID, SIZE)
    assert ok.all()
    (lx, ly), (ux, uy), (rx, ry) = px
    assert lx < CENTRE - 10 and abs(ly - CENTRE) < 1e-6
    assert uy < CENTRE - 10 and abs(ux - CENTRE) < 1e-6
    assert rx > CENTRE + 10 and ry > CENTRE + 10  # right and down
    # At gaze (0, 0) the camera's left is the world's +y and its up the world's +z.
    px0, _ = eye_panel_pixels(
        torch.tensor([[1.0, 0.3, 0.0], [1.0, 0.0, 0.3]]), 0.0, 0.0, PYRAMID, SIZE
    )
    assert px0[0, 0] < CENTRE - 10 and px0[1, 1] < CENTRE - 10


def test_the_widest_crop_spans_the_panel() -> None:
    # A ray through the eye image's pixel at the widest crop's right edge (or a quarter of the
    # way in) lands at the panel's right edge (a quarter in): the panel is that crop, resized.
    cam, side = PYRAMID.camera, PYRAMID.crop_sizes[-1]
    cx, cy = cam.width / 2 - 0.5, cam.height / 2 - 0.5
    u = torch.tensor([cx + side / 2, cx + side / 4], dtype=torch.float64)
    rays, _ = cam.pixel_rays(u, torch.full_like(u, cy))
    R = R_world_camera(
        torch.tensor(0.0, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64)
    )
    px, ok = eye_panel_pixels(rays @ R.T, 0.0, 0.0, PYRAMID, SIZE)
    assert ok.all()
    np.testing.assert_allclose(px[:, 0], [SIZE - 0.5, CENTRE + SIZE / 4], atol=1e-3)


def test_a_rendered_spot_lands_where_it_is_projected() -> None:
    # A bright spot on a black panorama, rendered into the widest level and shown as the eye
    # panel, sits where eye_panel_pixels puts its direction (to a fraction of a panel pixel).
    h, w, size = 512, 1024, 192
    pyramid = FovealPyramid(levels=1, resolution=size)
    spot_az, spot_el = 0.35, -0.2
    u, v = w * (0.5 - spot_az / (2 * math.pi)) - 0.5, h * (0.5 - spot_el / math.pi) - 0.5
    vv, uu = np.mgrid[0:h, 0:w]
    pano = ((uu - u) ** 2 + (vv - v) ** 2 <= 9).astype(np.float32)
    view = render_pyramid(torch.from_numpy(pano).expand(3, h, w), 0.1, -0.05, pyramid)[0]
    panel = eye_panel(view, pyramid.crop_sizes, None, size)[..., 0].astype(float)
    ys, xs = np.mgrid[0:size, 0:size]
    seen = np.array([(panel * xs).sum(), (panel * ys).sum()]) / panel.sum()
    spot = gaze_direction(torch.tensor(spot_az), torch.tensor(spot_el))[None]
    px, ok = eye_panel_pixels(spot, 0.1, -0.05, pyramid, size)
    assert ok[0] and seen[0] < size / 2 - 20 and seen[1] > size / 2 + 5  # left and down of centre
    np.testing.assert_allclose(px[0], seen, atol=0.5)


# -- end to end on the BC-RL smoke setup ----------------------------------------------------


@pytest.fixture(scope="module")
def smoke_env(tmp_path_factory):
    """The BC-RL recipe's smoke preset: its synthetic demos, tiny model and playback."""
    bt = load("bcrl_train")
    smoke = bt.PRESETS["smoke"]
    data = write_synth_dataset(
        smoke.background, tmp_path_factory.mktemp("bcrl") / "data", smoke.synth
    )
    fort = bt.build_fort(smoke)  # in training mode, as the recipe has it
    env = make_bcrl_env(
        data, fort, smoke.playback, batch_size=smoke.batch_size, action_set=smoke.action_set
    )
    yield env, fort, smoke.playback.episode_steps
    env.close()


def decode(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def magenta(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 170) & (g < 110) & (b > 170)


def test_video_of_the_eye_on_the_workspace_shows_the_predicted_path(smoke_env, tmp_path) -> None:
    env, fort, steps = smoke_env
    torch.manual_seed(0)
    eye = fixed_gaze_eye("exo", ACTION_SETS["paper"])  # looks down at the arm's workspace
    path = write_bcrl_rollout(env, eye, bcrl_hand(fort, env), tmp_path / "exo.mp4", height=96)
    frames = decode(path)
    assert len(frames) == steps + 1  # the reset and every step
    assert frames[0].shape == (96, 288, 3)
    drawn = [int(magenta(f[:, :96]).sum()) for f in frames]
    assert max(drawn) >= 4, drawn  # the hand's path, over the eye's view
    assert frames[-1][:, 96:].std() > 10  # the panorama is there
    assert [p.name for p in tmp_path.iterdir()] == ["exo.mp4"]  # no temporary file left
    assert fort.training  # put back in the mode it came in


def test_a_failed_rollout_leaves_no_file(smoke_env, tmp_path) -> None:
    env, fort, steps = smoke_env
    hand = bcrl_hand(fort, env)
    calls = []

    def failing_hand(td):  # type: ignore[no-untyped-def]
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("hand failed")
        return hand(td)

    eye = fixed_gaze_eye("fixed_gaze", ACTION_SETS["paper"])
    with pytest.raises(RuntimeError, match="hand failed"):
        write_bcrl_rollout(env, eye, failing_hand, tmp_path / "x.mp4", height=32)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="steps"):
        write_bcrl_rollout(env, eye, hand, tmp_path / "x.mp4", steps=steps + 1)
    search = make_search_env(
        [assets_dir() / "world_map_800x400.png"], batch_size=1, pyramid=fort.config.pyramid,
        episode_steps=4, panorama_width=256,
    )  # fmt: skip
    with pytest.raises(ValueError, match="BC-RL env"):
        write_bcrl_rollout(search, eye, hand, tmp_path / "x.mp4")
    assert list(tmp_path.iterdir()) == []


def test_recipe_and_evaluation_write_the_video(tmp_path) -> None:
    bt = load("bcrl_train")
    smoke = dataclasses.replace(bt.PRESETS["smoke"], iterations=1, out=tmp_path / "run")
    assert smoke.video and smoke.baselines == ("fixed_gaze",)
    bt.main(smoke)
    frames = decode(smoke.out / "rollout.mp4")
    assert len(frames) == smoke.playback.episode_steps + 1 and frames[0].shape == (256, 768, 3)
    assert not (smoke.out / "fixed_gaze" / "rollout.mp4").exists()  # baselines write none

    ev = load("evaluate")
    out, video = tmp_path / "eval", tmp_path / "eval" / "policy.mp4"
    argv = ["bcrl", "--checkpoint", str(smoke.out), "--data", str(smoke.out / "data" / "train")]
    argv += ["--out", str(out), "--episodes", "2", "--batch-size", "2", "--video", str(video)]
    assert ev.main(argv) == 0
    assert len(decode(video)) == smoke.playback.episode_steps + 1

"""EyeGym: specs, dynamics, partial resets, determinism, gymnasium, and bad input."""

from __future__ import annotations

import json
import math
import shutil

import cv2
import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from eyerl.data import PanoramaError
from eyerl.data.lattice import render_target_views
from eyerl.envs import ACTION_SETS, EyeGym, EyeGymConfig, make_search_env
from eyerl.render import FovealPyramid

SMALL = FovealPyramid(levels=2, resolution=32, fovea_px=480.0)


@pytest.fixture(scope="module")
def pano_files(panoramas_dir):
    return [
        panoramas_dir / "jordan_pond_4096x2048.jpg",
        panoramas_dir / "earth_blue_marble_1024x512.jpg",
    ]


def small_env(files, batch_size=4, **kw):
    kw.setdefault("panorama_width", 512)
    kw.setdefault("pyramid", SMALL)
    return make_search_env(files, batch_size=batch_size, **kw)


@pytest.mark.parametrize("b", [1, 8])
def test_check_env_specs(pano_files, b):
    env = make_search_env(pano_files, batch_size=b, panorama_width=1024, episode_steps=10)
    check_env_specs(env)


def test_random_rollout_has_documented_keys_shapes_dtypes(pano_files):
    env = make_search_env(pano_files, batch_size=2, panorama_width=1024, paused_steps=30)
    td = env.rollout(130, break_when_any_done=False)
    b, t = 2, 130
    nxt = td["next"]
    expected = {
        "pyramid": ((b, t, 4, 3, 224, 224), torch.float32),
        "gaze": ((b, t, 3), torch.float32),
        "gaze_angles": ((b, t, 2), torch.float32),
        "proprio": ((b, t, 7), torch.float32),
        "target_view": ((b, t, 3, 224, 224), torch.float32),
        "target_direction": ((b, t, 3), torch.float32),
        "target_radius": ((b, t, 1), torch.float32),
        "paused": ((b, t, 1), torch.bool),
        "eye_valid": ((b, t, 1), torch.bool),
        "reward": ((b, t, 1), torch.float32),
        "done": ((b, t, 1), torch.bool),
        "terminated": ((b, t, 1), torch.bool),
        "truncated": ((b, t, 1), torch.bool),
    }
    for key, (shape, dtype) in expected.items():
        assert nxt[key].shape == shape and nxt[key].dtype == dtype, key
    assert td["action"].shape == (b, t) and td["action"].dtype == torch.int64
    assert bool(nxt["done"][:, -1].all()) and not bool(nxt["done"][:, :-1].any())
    # Paused for the first 30 steps of the episode (the observation before step k has step k-1).
    assert bool(td["paused"][:, :30].all()) and not bool(td["paused"][:, 30:].any())
    torch.testing.assert_close(nxt["gaze"].norm(dim=-1), torch.ones(b, t))
    assert 0 <= float(nxt["pyramid"].min()) and float(nxt["pyramid"].max()) <= 1
    assert float(nxt["pyramid"].std()) > 0.05 and float(td["target_view"].std()) > 0.05


def _step(env, td, actions):
    td["action"] = torch.as_tensor(actions)
    return env.step(td)["next"]


def test_dynamics_stay_right_and_limits(pano_files):
    acts = ACTION_SETS["paper"]
    env = small_env(pano_files, batch_size=3, elevation_limits_deg=(-20.0, 20.0))
    td = env.reset()
    start = td["gaze_angles"].double()
    stay, right, up = acts.index("stay"), acts.index("right 10"), acts.index("up 10")
    out = _step(env, td, [stay, right, up])
    a = out["gaze_angles"].double()
    torch.testing.assert_close(a[0], start[0])
    torch.testing.assert_close(a[1, 0], start[1, 0] - math.radians(10), atol=1e-6, rtol=0)
    torch.testing.assert_close(
        a[2, 1],
        min(start[2, 1] + math.radians(10), torch.tensor(math.radians(20), dtype=torch.float64)),
        atol=1e-6,
        rtol=0,
    )
    for _ in range(6):
        out = _step(env, out, [up, up, up])
    assert torch.allclose(
        out["gaze_angles"][:, 1].double(),
        torch.full((3,), math.radians(20), dtype=torch.float64),
        atol=1e-6,
    )


def test_azimuth_wraps_or_clamps(pano_files):
    left = ACTION_SETS["paper"].index("left 10")
    wrap = small_env(pano_files, batch_size=1)
    out = wrap.reset()
    for _ in range(40):  # 400 deg of turning: stays within [-pi, pi)
        out = _step(wrap, out, [left])
        assert -math.pi <= float(out["gaze_angles"][0, 0]) < math.pi
    clamp = small_env(pano_files, batch_size=1, azimuth_limit_deg=100.0)
    out = clamp.reset()
    for _ in range(40):
        out = _step(clamp, out, [left])
    assert float(out["gaze_angles"][0, 0]) == pytest.approx(math.radians(100), abs=1e-6)


def test_release_action_set_has_25_moves_in_three_sizes():
    acts = ACTION_SETS["release"]
    assert acts.n == 25
    d = acts.deltas(dtype=torch.float64)
    assert sorted({round(math.degrees(abs(x)), 6) for x in d[:, 0].tolist()}) == [
        0.0,
        1.0,
        3.0,
        10.0,
    ]
    assert d[acts.index("right 3")].tolist() == pytest.approx([-math.radians(3), 0.0])


def test_partial_reset_changes_only_masked_rows(pano_files):
    env = small_env(pano_files, batch_size=4)
    td = env.reset()
    for _ in range(3):
        td["action"] = env.action_spec.rand()
        td = env.step(td)["next"]
    before = td.clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    # As a collector does: the last observations, with "_reset" marking the rows to restart.
    after = env.reset(before.clone().update({"_reset": mask}))
    for key in ("gaze_angles", "target_direction", "pyramid"):
        assert torch.equal(after[key][1], before[key][1]) and torch.equal(
            after[key][3], before[key][3]
        ), key
        assert not torch.equal(after[key][0], before[key][0]), key


def test_same_seed_same_run(pano_files):
    def run(seed):
        env = small_env(pano_files, batch_size=3, seed=seed)
        td = env.reset()
        rng = torch.Generator().manual_seed(123)
        outs = []
        for _ in range(15):
            td["action"] = torch.randint(9, (3,), generator=rng)
            td = env.step(td)["next"]
            outs.append(td.select("pyramid", "gaze_angles", "target_view", "reward").clone())
        return torch.stack(outs)

    a, b, c = run(5), run(5), run(6)
    assert (a == b).all()
    assert not torch.equal(a["gaze_angles"], c["gaze_angles"])


def test_lattice_start_keeps_gazes_on_the_lattice(pano_files):
    env = small_env(pano_files, batch_size=8, continuous_start=False, action_set="release")
    td = env.reset()
    for _ in range(5):
        td["action"] = env.action_spec.rand()
        td = env.step(td)["next"]
    deg = torch.rad2deg(td["gaze_angles"].double())
    assert torch.allclose(deg, deg.round(), atol=1e-4)


def test_gymnasium_registration_and_check_env(pano_files):
    env = gymnasium.make(
        "eyerl/EyeGym-v0",
        panoramas=pano_files,
        task="scene_search",
        panorama_width=512,
        pyramid=SMALL,
        episode_steps=20,
        image_format="float_chw",
    )
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs["pyramid"].shape == (2, 3, 32, 32) and obs["pyramid"].dtype == np.float32
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert isinstance(reward, float) and not terminated and not truncated


def test_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(PanoramaError, match="holds no panoramas"):
        EyeGym(tmp_path, EyeGymConfig(pyramid=SMALL), batch_size=1)


def test_non_panorama_image_is_a_clear_error(tmp_path):
    bad = tmp_path / "photo.jpg"
    cv2.imwrite(str(bad), np.full((300, 400, 3), 128, np.uint8))
    with pytest.raises(PanoramaError, match=r"photo\.jpg: an equirect panorama is 2:1"):
        EyeGym(tmp_path, EyeGymConfig(pyramid=SMALL), batch_size=1)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("{not json", "not valid JSON"),
        ('{"name": "x"}', "expected a list"),
        ('[{"name": "cup", "azimuth_deg": 10}]', "exactly the keys"),
        (
            '[{"name": "cup", "azimuth_deg": 10, "elevation_deg": 120, "radius_deg": 5}]',
            "elevation_deg",
        ),
        (
            '[{"name": "cup", "azimuth_deg": "left", "elevation_deg": 0, "radius_deg": 5}]',
            "non-numeric",
        ),
    ],
)
def test_bad_sidecar_is_a_clear_error(tmp_path, panoramas_dir, content, match):
    pano = tmp_path / "earth.jpg"
    shutil.copy(panoramas_dir / "earth_blue_marble_1024x512.jpg", pano)
    (tmp_path / "earth.objects.json").write_text(content)
    with pytest.raises(PanoramaError, match=rf"earth\.objects\.json: .*{match}"):
        EyeGym(
            [pano],
            EyeGymConfig(task="object_search", pyramid=SMALL, panorama_width=256),
            batch_size=1,
        )


def test_sidecar_objects_are_the_targets(tmp_path, panoramas_dir):
    pano = tmp_path / "earth.jpg"
    shutil.copy(panoramas_dir / "earth_blue_marble_1024x512.jpg", pano)
    objects = [
        {"name": "a", "azimuth_deg": 40.0, "elevation_deg": 10.0, "radius_deg": 5.0},
        {"name": "b", "azimuth_deg": -120.0, "elevation_deg": -20.0, "radius_deg": 3.0},
    ]
    (tmp_path / "earth.objects.json").write_text(json.dumps(objects))
    env = make_search_env(
        [pano], batch_size=6, task="object_search", panorama_width=256, pyramid=SMALL
    )
    td = env.reset()
    az = torch.rad2deg(torch.atan2(td["target_direction"][:, 1], td["target_direction"][:, 0]))
    assert {round(float(a)) for a in az} <= {40, -120}


def test_observations_are_not_rewritten_by_later_resets(pano_files):
    # A rollout across an episode boundary keeps each step's own target view.
    env = small_env(pano_files, batch_size=2, episode_steps=3)
    td = env.rollout(6, break_when_any_done=False)
    views = td["target_view"]
    assert torch.equal(views[:, 0], views[:, 2])  # one episode, one target
    assert not torch.equal(views[:, 0], views[:, 3])  # the next episode drew a new one


def _angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Wrapped (azimuth, elevation) differences of (..., 2) angle pairs, rad."""
    d = a - b
    d[..., 0] = torch.remainder(d[..., 0] + math.pi, 2 * math.pi) - math.pi
    return d.abs()


def test_local_targets_and_retargeting(pano_files):
    """target_offset_deg keeps every target near the gaze it was drawn at; retarget_steps draws
    a new one every N steps on the same panorama, and the eye carries on from where it is."""
    n, steps = 5, 20
    env = small_env(
        pano_files,
        batch_size=6,
        episode_steps=steps,
        retarget_steps=n,
        target_offset_deg=(60.0, 20.0),
    )
    base = env.base_env
    td = env.reset()
    target = base._state["target_angles"].clone()
    assert (_angle_between(target, base.gaze_angles()) <= torch.tensor([1.05, 0.35]) + 1e-6).all()
    texture = base.texture_index()
    changes = 0
    for t in range(1, steps):
        td["action"] = torch.randint(base.action_spec.n, (6,))
        td = env.step(td)["next"]
        now = base._state["target_angles"].clone()
        moved = (now != target).any(-1)
        if t % n == 0:
            assert moved.all(), f"step {t}: every row draws a new target"
            gaze = base.gaze_angles()
            assert (_angle_between(now, gaze) <= torch.tensor([1.05, 0.35]) + 1e-6).all()
            changes += 1
        else:
            assert not moved.any(), f"step {t}: targets only change every {n} steps"
        target = now
    assert changes == 3
    assert torch.equal(base.texture_index(), texture)
    # The target view shown is the new target's.
    want = render_target_views(
        base.textures,
        texture,
        target,
        torch.rad2deg(2 * base._state["target_radius"]),
        base.config.pyramid.resolution,
    )
    torch.testing.assert_close(td["target_view"], want)


def test_bad_retarget_options_are_refused():
    with pytest.raises(ValueError, match="retarget_steps"):
        EyeGymConfig(retarget_steps=-1)
    with pytest.raises(ValueError, match="target_offset_deg"):
        EyeGymConfig(target_offset_deg=(-5.0, 10.0))

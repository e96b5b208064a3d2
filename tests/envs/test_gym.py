"""The gymnasium views of EyeGym: the env checker, image conventions, make_vec (native batch
and gymnasium's sync vector env), and the stable-baselines3 example."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import eyerl.envs  # noqa: F401 (registers eyerl/EyeGym-v0)
from eyerl.envs.gym import EyeGymVectorEnv
from eyerl.render import FovealPyramid

SMALL = FovealPyramid(levels=2, resolution=32, fovea_px=480.0)
EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "sb3_ppo.py"


@pytest.fixture(scope="module")
def kwargs(panoramas_dir):
    return {
        "panoramas": [panoramas_dir / "jordan_pond_4096x2048.jpg"],
        "task": "scene_search",
        "panorama_width": 512,
        "pyramid": SMALL,
        "episode_steps": 6,
    }


def test_env_checker_passes_with_uint8_hwc_images(kwargs):
    env = gymnasium.make("eyerl/EyeGym-v0", render_mode="rgb_array", **kwargs)
    check_env(env.unwrapped)  # render check included
    obs, _ = env.reset(seed=3)
    assert obs["pyramid"].shape == (2, 32, 32, 3) and obs["pyramid"].dtype == np.uint8
    assert obs["target_view"].shape == (32, 32, 3) and obs["target_view"].dtype == np.uint8
    assert obs["pyramid"].std() > 5  # a real view, not a blank
    assert env.render().shape == (32, 32, 3)
    # The float CHW option holds the same pixels.
    chw = gymnasium.make("eyerl/EyeGym-v0", image_format="float_chw", **kwargs)
    obs_f, _ = chw.reset(seed=3)
    hwc = np.moveaxis(obs_f["pyramid"], 1, -1)
    assert np.abs(hwc * 255 - obs["pyramid"]).max() <= 0.5 + 1e-3
    with pytest.raises(ValueError, match="image_format"):
        gymnasium.make("eyerl/EyeGym-v0", image_format="chw", **kwargs)


def test_make_vec_native_batch_matches_sync_vector_env(kwargs):
    native = gymnasium.make_vec("eyerl/EyeGym-v0", num_envs=3, **kwargs)
    assert isinstance(native.unwrapped, EyeGymVectorEnv)
    assert native.observation_space["pyramid"].shape == (3, 2, 32, 32, 3)
    obs, _ = native.reset(seed=1)
    assert obs["pyramid"].shape == (3, 2, 32, 32, 3) and obs["pyramid"].dtype == np.uint8
    assert native.observation_space.contains(obs)
    for step in range(6):
        obs, reward, _, truncated, info = native.step(native.action_space.sample())
        assert reward.shape == (3,) and native.observation_space.contains(obs)
        if step < 5:
            assert not truncated.any()
    assert truncated.all() and info["_final_obs"].all()  # 6-step episodes, reset in the step
    assert info["final_obs"][0]["pyramid"].shape == (2, 32, 32, 3)

    # One env: the native batch and gymnasium's sync loop over EyeGymEnv see the same thing.
    one = gymnasium.make_vec("eyerl/EyeGym-v0", num_envs=1, **kwargs)
    sync = gymnasium.make_vec("eyerl/EyeGym-v0", num_envs=1, vectorization_mode="sync", **kwargs)
    a, _ = one.reset(seed=7)
    b, _ = sync.reset(seed=7)
    for action in [0, 3, 5, 8]:
        np.testing.assert_array_equal(a["pyramid"], b["pyramid"])
        np.testing.assert_allclose(a["gaze_angles"], b["gaze_angles"], atol=1e-6)
        a, ra, *_ = one.step(np.array([action]))
        b, rb, *_ = sync.step(np.array([action]))
        np.testing.assert_allclose(ra, rb, atol=1e-6)
    native.close(), one.close(), sync.close()


def test_stable_baselines3_example_trains_ppo(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    spec = importlib.util.spec_from_file_location("sb3_ppo", EXAMPLE)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = example  # its dataclass looks its module up
    spec.loader.exec_module(example)
    cfg = example.Config(
        total_timesteps=256, n_envs=2, n_steps=64, episode_steps=16, eval_episodes=1, out=tmp_path
    )
    before, after = example.main(cfg)
    assert np.isfinite(before) and np.isfinite(after)
    trained = PPO.load(tmp_path / "ppo.zip", device="cpu")
    assert trained.num_timesteps == 256

    def initial():  # the example's model as built, before learning (the same seed)
        envs = make_vec_env(lambda: example.make_env(cfg), n_envs=2)
        return dict(example.make_model(cfg, envs).policy.named_parameters())

    first, again = initial(), initial()
    assert all(p.equal(again[n]) for n, p in first.items())  # the start is reproducible
    moved = [n for n, p in trained.policy.named_parameters() if not p.data.equal(first[n].data)]
    assert moved  # and learning moved the weights from it

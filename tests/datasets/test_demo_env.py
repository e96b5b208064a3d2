"""EyeGym's demo mode on a synthetic dataset: specs, playback timing, paused steps, and the
demonstrated chunk at every step equal to the table's rows."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from eyerl.data import DatasetError, DemoDataset, load_frames
from eyerl.envs import ACTION_SETS, DemoModeConfig, EyeGym, EyeGymConfig, make_demo_env
from eyerl.render import FovealPyramid, gaze_direction

SMALL = FovealPyramid(levels=2, resolution=32, fovea_px=480.0)


def demo_config(**kw) -> EyeGymConfig:
    demos = kw.pop("demos", DemoModeConfig(frames="memory"))
    return EyeGymConfig(mode="demos", pyramid=SMALL, demos=demos, **kw)


@pytest.fixture(scope="module")
def frames(synth_dataset):
    return load_frames(DemoDataset.open(synth_dataset))


def test_check_env_specs_at_b8(synth_dataset, frames):
    env = make_demo_env(
        synth_dataset, batch_size=8, pyramid=SMALL, episode_steps=20, paused_steps=5, frames=frames
    )
    check_env_specs(env)
    spec = env.observation_spec
    assert spec["demo_chunk"].shape == (8, 10, 7) and spec["demo_chunk_valid"].shape == (8, 10)
    assert spec["proprio"].shape == (8, 7) and spec["pyramid"].shape == (8, 2, 3, 32, 32)


@pytest.mark.parametrize("parameterization", ["absolute", "relative"])
def test_chunks_are_the_tables_rows_and_paused_steps_are_masked(
    synth_dataset, frames, parameterization
):
    steps, paused, speedup = 55, 5, 2.0  # advances 100 of the 120 frames: chunks run past the end
    demos = DemoModeConfig(frames="memory", speedup=speedup, parameterization=parameterization)
    env = EyeGym(
        synth_dataset,
        demo_config(episode_steps=steps, paused_steps=paused, demos=demos),
        batch_size=6,
        frames=frames,
        seed=3,
    )
    td = env.rollout(steps, break_when_any_done=False)
    ds = env.demos
    assert ds is not None
    codec = ds.codec
    # Observations of env steps 0..steps: the reset's, then every step's "next".
    keys = list(env.observation_spec.keys())
    obs = torch.cat((td[:, :1].select(*keys), td["next"].select(*keys)), dim=1)
    k = ds.K
    for b in range(6):
        e, start = int(ds.episode[b]), int(ds.start[b])
        table = ds.dataset.episodes[e]
        states = torch.from_numpy(table.states)
        n = len(table)
        for s in range(steps + 1):
            f = start + int(max(0, s - paused) * speedup)
            assert f < n  # never past the demo's end
            rows = torch.arange(f + 1, f + 1 + k)
            valid = rows < n
            o = obs[b, s]
            assert bool(o["paused"]) == (s < paused)
            assert torch.equal(o["demo_chunk_valid"], valid)
            torch.testing.assert_close(o["demo_joints"], states[f].float())
            torch.testing.assert_close(o["proprio"], codec.normalize_state(states[f]).float())
            decoded = codec.decode(o["demo_chunk"].double(), states[f])
            torch.testing.assert_close(decoded[valid], states[rows[valid]], atol=1e-5, rtol=0)
            torch.testing.assert_close(
                decoded[~valid], states[n - 1].expand(int((~valid).sum()), 7)
            )
            az, el, r = torch.from_numpy(table.targets[f])
            torch.testing.assert_close(o["target_direction"], gaze_direction(az, el).float())
            torch.testing.assert_close(o["target_radius"], r.float().reshape(1))
    assert bool((~obs["demo_chunk_valid"]).any())  # some chunks ran past the end
    # The video is frozen while paused: with the eye staying put, the view does not change.
    td = env.reset()
    views = [td["pyramid"]]
    for _ in range(paused + 1):
        td["action"] = torch.full((6,), ACTION_SETS["paper"].index("stay"))
        td = env.step(td)["next"]
        views.append(td["pyramid"])
    assert all(torch.equal(v, views[0]) for v in views[:paused])  # steps 0 .. paused-1
    assert not torch.equal(views[paused + 1], views[0])


def test_sources_agree_and_same_seed_same_run(synth_dataset, frames, tmp_path):
    def run(kind: str, seed: int):
        demos = DemoModeConfig(frames=kind, cache_dir=tmp_path / "cache")
        env = EyeGym(
            synth_dataset,
            demo_config(episode_steps=12, paused_steps=2, demos=demos),
            batch_size=3,
            seed=seed,
        )
        torch.manual_seed(0)
        out = env.rollout(12, break_when_any_done=False)
        env.close()
        return out["next"].select("pyramid", "demo_chunk", "gaze_angles")

    memory = run("memory", 1)
    for kind in ("cache", "stream"):
        assert (run(kind, 1) == memory).all(), kind
    assert not torch.equal(run("memory", 2)["demo_chunk"], memory["demo_chunk"])


def test_too_short_dataset_and_wrong_input_are_clear_errors(synth_dataset, frames):
    with pytest.raises(DatasetError, match="every episode is shorter"):
        EyeGym(
            synth_dataset,
            demo_config(episode_steps=130, paused_steps=30),
            batch_size=2,
            frames=frames,
        )
    with pytest.raises(TypeError, match="one dataset"):
        EyeGym([synth_dataset], demo_config(), batch_size=2, frames=frames)
    with pytest.raises(ValueError, match="speedup"):
        DemoModeConfig(speedup=0)
    with pytest.raises(ValueError, match="mode"):
        dataclasses.replace(EyeGymConfig(), mode="dreams")  # type: ignore[arg-type]

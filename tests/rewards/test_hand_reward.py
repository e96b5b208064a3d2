"""The BC-RL hand reward: masked path distances, and the Transform on a demo-mode env."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from eyerl.data import SynthConfig, assets_dir, write_synth_dataset
from eyerl.kinematics import chamfer_mean, frechet_distance
from eyerl.models import PRESETS, make_hand_module
from eyerl.rewards import HandReward, masked_path_distance
from eyerl.train.bcrl import PlaybackConfig, hand_reward_of, make_bcrl_env

PLAYBACK = PlaybackConfig(episode_steps=10, paused_steps=3, speedup=1.0, frames="memory")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    cfg = SynthConfig(episodes=2, seconds=2.0, fps=15.0, width=256, chunk_length=6, crf=0)
    bg = assets_dir() / "earth_blue_marble_1024x512.jpg"
    return write_synth_dataset(bg, tmp_path_factory.mktemp("hand") / "ds", cfg)


class DemoHand:
    """A stand-in hand: the demonstrated chunk plus ``offset`` (normalised units)."""

    def __init__(self, offset: float = 0.0):
        self.offset = offset

    def __call__(self, td):
        td["hand_chunk"] = td["demo_chunk"] + self.offset
        return td


def test_masked_distances_ignore_invalid_rows():
    g = torch.Generator().manual_seed(0)
    pred, demo = torch.randn(4, 7, 3, generator=g), torch.randn(4, 7, 3, generator=g)
    n = torch.tensor([7, 4, 1, 0])
    valid = torch.arange(7) < n[:, None]
    junk = torch.where(valid[..., None], 0.0, 100.0)  # past the end: must not matter
    for kind, ref in (("frechet", frechet_distance), ("chamfer", chamfer_mean)):
        d = masked_path_distance(pred + junk, demo - junk, valid, kind)
        for i, k in enumerate(n.tolist()):
            want = ref(pred[i, :k], demo[i, :k]) if k else torch.tensor(0.0)
            torch.testing.assert_close(d[i], want)
    with pytest.raises(ValueError, match="frechet"):
        masked_path_distance(pred, demo, valid, "hausdorff")  # type: ignore[arg-type]


def test_reward_is_zero_for_the_demo_negative_otherwise_and_masked_when_paused(dataset):
    fort = PRESETS["tiny"].setup()
    for offset in (0.0, 0.3):
        env = make_bcrl_env(dataset, fort, DemoHand(offset), PLAYBACK, batch_size=3, seed=1)
        td = env.rollout(PLAYBACK.episode_steps, break_when_any_done=False)
        reward = td["next", "reward"].squeeze(-1)
        paused = td["next", "paused"].squeeze(-1)
        assert paused.any() and (reward[paused] == 0).all()
        if offset == 0:
            assert reward.abs().max() < 1e-5
        else:
            assert (reward[~paused] < -1e-3).all()
        torch.testing.assert_close(td["next", "episode_reward"][:, -1], reward.sum(1, keepdim=True))


def test_env_specs_and_the_hand_stays_out_of_the_env(dataset):
    fort = PRESETS["tiny"].setup()
    hand = make_hand_module(fort)
    hand.train()
    env = make_bcrl_env(dataset, fort, hand, PLAYBACK, batch_size=2)
    check_env_specs(env)
    assert "target_view" not in env.observation_spec.keys()  # BC-RL: the target token is zeros
    assert not list(env.parameters()) and not any(
        isinstance(v, torch.Tensor) and v.numel() > 1000 for v in env.state_dict().values()
    )
    reward = hand_reward_of(env)
    assert isinstance(reward, HandReward) and reward.hand is hand
    td = env.reset()
    chunk = reward.predict(td)
    assert chunk.shape == (2, fort.config.chunk, 7) and not chunk.requires_grad
    assert hand.training and fort.tokens.training  # run in eval mode, then put back


def test_chamfer_option_and_bad_names(dataset):
    fort = PRESETS["tiny"].setup()
    pb = PlaybackConfig(**{**PLAYBACK.__dict__, "distance": "chamfer"})
    env = make_bcrl_env(dataset, fort, DemoHand(0.2), pb, batch_size=2)
    td = env.rollout(5, break_when_any_done=False)
    assert (td["next", "reward"] <= 0).all()
    with pytest.raises(ValueError, match="distance"):
        HandReward(DemoHand(), hand_reward_of(env).paths.codec, distance="l2")  # type: ignore[arg-type]
    empty = TensorDict({}, batch_size=[2])
    with pytest.raises(KeyError):
        hand_reward_of(env)._call(empty)


def test_windowed_hand_reward_equals_the_sequence_mode_hand_over_episodes(dataset):
    # A hand with an 8-step window (longer than the paused start): the reward's step-mode hand must see what the sequence-mode
    # hand (the evaluation's, BC's) sees, the reset observation included, and forget the
    # previous episode at a reset. Two episodes in a row, each checked against its sequence.
    import dataclasses

    from eyerl.models import StreamConfig
    from eyerl.rewards.hand import eval_mode

    torch.manual_seed(0)
    cfg = dataclasses.replace(PRESETS["tiny"], hand=StreamConfig(depth=1, window=8))
    fort = cfg.setup()
    env = make_bcrl_env(dataset, fort, make_hand_module(fort), PLAYBACK, batch_size=2, seed=3)
    reward = hand_reward_of(env)
    reference = make_hand_module(fort)
    keys = ["pyramid_features", "gaze", "proprio", "is_init"]
    steps = PLAYBACK.episode_steps - 1
    for _ in range(2):
        td = env.rollout(steps, break_when_any_done=False)  # starts with a reset
        seq = torch.cat((td[:, :1].select(*keys), td["next"].select(*keys, strict=False)), 1)
        if "is_init" not in td["next"].keys():
            seq["is_init"] = torch.zeros(*seq.shape, 1, dtype=torch.bool)
            seq["is_init"][:, 0] = True
        with torch.no_grad(), eval_mode(reference):
            chunks = reference(seq)["hand_chunk"][:, 1:]  # the chunk after each step
        live = ~td["next", "paused"].squeeze(-1)
        for t in range(steps):
            nxt = td["next"][:, t]
            want = -reward.distances(nxt, chunks[:, t])
            got = td["next", "reward"][:, t].squeeze(-1)
            torch.testing.assert_close(got[live[:, t]], want[live[:, t]].float(), atol=1e-5, rtol=0)
        assert live.any()

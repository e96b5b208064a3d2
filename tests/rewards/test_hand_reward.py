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
        env = make_bcrl_env(dataset, fort, PLAYBACK, hand=DemoHand(offset), batch_size=3, seed=1)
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
    env = make_bcrl_env(dataset, fort, PLAYBACK, hand=hand, batch_size=2)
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
    env = make_bcrl_env(dataset, fort, pb, hand=DemoHand(0.2), batch_size=2)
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
    env = make_bcrl_env(dataset, fort, PLAYBACK, batch_size=2, seed=3)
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


def test_lattice_tables_of_the_distinct_frames_equal_the_rendered_features(dataset, tmp_path):
    # The fast path (demo mode on lattice tables: one entry per distinct frame x lattice gaze x
    # level) against the per-step render and backbone: same seed, same actions, same features
    # at every step, and the env emits indices, not pixels.
    from eyerl.data.demos import DemoDataset
    from eyerl.data.distinct_frames import DistinctFrames
    from eyerl.data.lattice import GazeLattice, TableBuilder, backbone_key
    from eyerl.envs import make_demo_env

    torch.manual_seed(0)
    fort = PRESETS["tiny"].setup().eval()
    bb = fort.backbone
    ds = DemoDataset.open(dataset)
    builder = TableBuilder(
        fort.config.pyramid, bb, backbone_key(bb), GazeLattice(), dtype=torch.float32,
        cache=tmp_path / "tables", progress=False,
    )  # fmt: skip
    kw = dict(
        batch_size=3, seed=5, pyramid=fort.config.pyramid, episode_steps=10, paused_steps=3,
        speedup=1.0, chunk_length=6, continuous_start=False,
    )  # fmt: skip
    rendered = make_demo_env(ds, frames=DistinctFrames(ds), **kw)
    looked_up = make_demo_env(ds, frames=DistinctFrames(ds), tables=builder, **kw)
    tables = looked_up.base_env.tables
    assert tables is not None and tables.views.shape[0] == DistinctFrames(ds).distinct * 468
    assert "pyramid" not in looked_up.observation_spec.keys()
    assert "target_index" not in looked_up.observation_spec.keys()  # demos have no target view
    actions = torch.randint(0, 9, (12, 3), generator=torch.Generator().manual_seed(1))
    a, b = rendered.reset(), looked_up.reset()
    for t in range(12):
        with torch.no_grad():
            want = bb(a["pyramid"].flatten(0, 1)).unflatten(0, (3, -1))
        got = tables.lookup_views(b["view_index"])
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(a["demo_chunk"], b["demo_chunk"])
        a = rendered.step(a.set("action", actions[t]))["next"]
        b = looked_up.step(b.set("action", actions[t]))["next"]
    check_env_specs(looked_up)


def test_bcrl_env_on_lattice_tables_pays_what_the_rendering_env_pays(dataset):
    # The whole BC-RL env on the fast path: same hand, same actions, same rewards as the
    # rendering env's (to the float16 tables' precision), and the eye and hand built for it.
    from eyerl.train.bcrl import bcrl_eye, bcrl_hand

    torch.manual_seed(0)
    fort = PRESETS["tiny"].setup()
    pb = PlaybackConfig(
        episode_steps=10, paused_steps=3, speedup=1.0, frames="distinct", features="lattice"
    )
    fast = make_bcrl_env(dataset, fort, pb, batch_size=2, seed=4)
    slow = make_bcrl_env(
        dataset, fort, PlaybackConfig(**{**pb.__dict__, "features": "cache"}), batch_size=2,
        seed=4,
    )  # fmt: skip
    eye = bcrl_eye(fort, fast).get_policy_operator()
    with torch.no_grad():
        td = fast.rollout(9, eye, break_when_any_done=False)
        replay = slow.rollout(9, _Replay(td["action"]), break_when_any_done=False)
        chunk = bcrl_hand(fort, fast)(td.copy())["hand_chunk"]
    assert "view_index" in td.keys() and "pyramid_features" not in td.keys()
    assert chunk.shape == (2, 9, fort.config.chunk, 7)
    torch.testing.assert_close(td["next", "reward"], replay["next", "reward"], atol=2e-3, rtol=0)
    assert (td["next", "reward"] != 0).any()


class _Replay:
    """A stand-in eye replaying recorded (B, T) actions, one step per call."""

    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td["action"] = self.actions[:, self.t]
        self.t += 1
        return td


def test_lattice_features_need_distinct_frames_on_the_lattice():
    with pytest.raises(ValueError, match="distinct"):
        PlaybackConfig(frames="cache", features="lattice")
    with pytest.raises(ValueError, match="lattice True"):
        PlaybackConfig(frames="distinct", features="lattice", lattice=False)
    with pytest.raises(ValueError, match="features"):
        PlaybackConfig(features="pixels")  # type: ignore[arg-type]

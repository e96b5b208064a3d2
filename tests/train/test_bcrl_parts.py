"""BC-RL training parts: the hand's BC learner, the scripted eyes, single-process no-ops."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from eyerl.envs import ACTION_SETS
from eyerl.models import PRESETS, make_hand_module
from eyerl.train.bcrl import BCConfig, GazeHold, HandLearner, bc_l1, bc_mask, fixed_gaze_eye
from eyerl.train.distributed import DistContext, init_distributed


def batch(b: int = 2, t: int = 5, k: int = 6) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    fort_cfg = PRESETS["tiny"]
    nl, r = fort_cfg.pyramid.levels, fort_cfg.pyramid.resolution
    paused = torch.zeros(b, t, 1, dtype=torch.bool)
    paused[:, :2] = True
    valid = torch.ones(b, t, k, dtype=torch.bool)
    valid[:, -1, 3:] = False
    return TensorDict(
        {
            "pyramid": torch.rand(b, t, nl, 3, r, r, generator=g),
            "gaze": torch.nn.functional.normalize(torch.randn(b, t, 3, generator=g), dim=-1),
            "proprio": torch.randn(b, t, 7, generator=g),
            "demo_chunk": torch.rand(b, t, k, 7, generator=g) * 1.6 - 0.8,
            "demo_chunk_valid": valid,
            "paused": paused,
        },
        batch_size=[b, t],
    )


def test_mask_and_l1():
    td = batch()
    mask = bc_mask(td)
    assert mask.shape == (2, 5, 6) and not mask[:, :2].any() and mask[:, 2].all()
    assert not mask[:, -1, 3:].any()
    pred = td["demo_chunk"].clone()
    pred[~mask] += 5.0  # errors where the mask is off do not count
    loss, n = bc_l1(pred, td["demo_chunk"], mask)
    assert float(loss) == 0.0 and int(n) == int(mask.sum())


def test_hand_learner_fits_a_batch():
    torch.manual_seed(0)
    fort = PRESETS["tiny"].setup()
    hand = make_hand_module(fort)
    params = fort.hand_parameters() + fort.shared_parameters()
    learner = HandLearner(hand, params, BCConfig(epochs=5, minibatch_episodes=2, lr=3e-3), 20)
    td = batch()
    first = learner.update(td)["bc_loss"]
    for _ in range(10):
        last = learner.update(td)
    assert last["bc_loss"] < 0.7 * first
    assert last["bc_lr"] < 3e-3  # the cosine schedule moved
    eye_before = [p.clone() for p in fort.eye_parameters()]
    learner.update(td)
    assert all(torch.equal(a, b) for a, b in zip(eye_before, fort.eye_parameters(), strict=True))
    state = learner.state_dict()
    other = HandLearner(hand, params, BCConfig(), 20)
    other.load_state_dict(state)
    assert other.scheduler.last_epoch == learner.scheduler.last_epoch


def test_hand_learner_replays_its_last_batches_and_resumes_them():
    torch.manual_seed(0)
    fort = PRESETS["tiny"].setup()
    hand = make_hand_module(fort)
    params = fort.hand_parameters() + fort.shared_parameters()
    cfg = BCConfig(epochs=1, minibatch_episodes=1, replay_batches=2)
    learner = HandLearner(hand, params, cfg, 10)
    seen: list[int] = []
    loss = learner.loss
    learner.loss = lambda td: (seen.append(td.shape[0]), loss(td))[1]  # type: ignore[method-assign]
    batches = [batch() for _ in range(4)]
    for i, td in enumerate(batches):
        td["proprio"] += i  # tell the batches apart
        if i >= 2:  # keys the eye's learner adds to later batches are no obstacle
            td["advantage"] = torch.zeros(*td.shape, 1)
        seen.clear()
        learner.update(td)
        assert len(seen) == 2 * min(i + 1, 3)  # 2 episodes each: the new batch + up to 2 kept
    kept = [float(td["proprio"].mean()) for td in learner.replay]
    assert kept == [float(batches[3]["proprio"].mean()), float(batches[2]["proprio"].mean())]
    other = HandLearner(hand, params, cfg, 10)
    other.load_state_dict(learner.state_dict())
    assert len(other.replay) == 2
    for a, b in zip(other.replay, learner.replay, strict=True):
        assert a.batch_size == b.batch_size and torch.equal(a["pyramid"], b["pyramid"])
        assert a["pyramid"].dtype == torch.float16  # kept compact, in memory and on disk
    torch.testing.assert_close(
        learner.replay[0]["pyramid"].float(), batches[3]["pyramid"], atol=1e-3, rtol=0
    )
    plain = HandLearner(hand, params, BCConfig(epochs=1, minibatch_episodes=1), 10)
    plain.update(batches[0])
    assert plain.replay == []


def test_gaze_hold_goes_to_its_gaze_and_stays():
    actions = ACTION_SETS["paper"]
    eye = fixed_gaze_eye("exo", actions)
    deltas = actions.deltas(dtype=torch.float64)
    start_deg = torch.tensor([[70.0, 10.0], [-90.0, -10.0], [0.0, -40.0]], dtype=torch.float64)
    gaze = torch.deg2rad(start_deg)  # on the 10-degree lattice, as the env starts them
    for _ in range(30):
        td = eye(TensorDict({"gaze_angles": gaze.float()}, batch_size=[3]))
        gaze = gaze + deltas[td["action"]]
    held = torch.tensor([[0.0, math.radians(-40)]] * 3, dtype=torch.float64)
    torch.testing.assert_close(gaze, held)
    assert (td["action"] == 0).all()  # "stay" once there
    assert isinstance(fixed_gaze_eye("fixed_gaze", actions), GazeHold)


def test_oracle_eye_follows_a_moving_target():
    from eyerl.render import gaze_direction

    actions = ACTION_SETS["paper"]
    eye = fixed_gaze_eye("oracle", actions)
    deltas = actions.deltas(dtype=torch.float64)
    gaze = torch.deg2rad(torch.tensor([[170.0, 30.0], [-20.0, 0.0]], dtype=torch.float64))

    def run(target_deg: list[list[float]], steps: int) -> TensorDict:
        nonlocal gaze
        t = torch.deg2rad(torch.tensor(target_deg, dtype=torch.float64))
        direction = gaze_direction(t[:, 0], t[:, 1]).float()
        for _ in range(steps):
            td = eye(TensorDict({"gaze_angles": gaze.float(), "target_direction": direction}, [2]))
            gaze = gaze + deltas[td["action"]]
        return td

    # Across the +-180 seam for the first env, down to the table for the second.
    td = run([[-160.0, -40.0], [50.0, -50.0]], 20)
    want = torch.deg2rad(torch.tensor([[200.0, -40.0], [50.0, -50.0]], dtype=torch.float64))
    torch.testing.assert_close(gaze, want, atol=1e-9, rtol=0)
    assert (td["action"] == 0).all()  # it holds once it is there
    run([[-120.0, -40.0], [80.0, -50.0]], 10)  # the target jumps: the eye follows
    want = torch.deg2rad(torch.tensor([[240.0, -40.0], [80.0, -50.0]], dtype=torch.float64))
    torch.testing.assert_close(gaze, want, atol=1e-9, rtol=0)


def test_single_process_distributed_is_a_no_op(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    ctx = init_distributed()
    assert ctx == DistContext() and ctx.is_main and not ctx.active
    p = torch.nn.Parameter(torch.ones(3))
    p.grad = torch.full((3,), 2.0)
    ctx.reduce_gradients([p])
    assert torch.equal(p.grad, torch.full((3,), 2.0))
    assert ctx.mean({"a": 1.5}) == {"a": 1.5}


def test_distinct_frames_hold_each_repeated_frame_once(tmp_path):
    from eyerl.data import DemoDataset, SynthConfig, assets_dir, load_frames, write_synth_dataset
    from eyerl.data.distinct_frames import DistinctFrames

    cfg = SynthConfig(episodes=2, seconds=2.0, fps=15.0, width=128, chunk_length=6, crf=0)
    ds = DemoDataset.open(
        write_synth_dataset(assets_dir() / "world_map_800x400.png", tmp_path / "ds", cfg)
    )
    distinct, every = DistinctFrames(ds), load_frames(ds)
    assert distinct.frame_counts == every.frame_counts
    assert distinct.distinct < sum(ds.frame_counts) / 3  # the target holds still between jumps
    episode = torch.tensor([0, 0, 1, 1, 1])
    frame = torch.tensor([0, 29, 0, 7, 29])
    (ta, ia), (tb, ib) = distinct.textures(episode, frame), every.textures(episode, frame)
    assert torch.equal(ta.atlas[:, ia], tb.atlas[:, ib])


def test_placement_bins_put_targets_on_the_bin_centres():
    import numpy as np

    from eyerl.data import SynthConfig
    from eyerl.data.synth import synth_episode
    from eyerl.kinematics import UR5e

    cfg = SynthConfig(seconds=12.0, placement_bins=(4, 1), move_every_s=(1.0, 1.5))
    _, objects, _ = synth_episode(cfg, UR5e(dtype=torch.float64), np.random.default_rng(0), 15.0)
    centres = np.radians([-67.5, -22.5, 22.5, 67.5])
    az = np.array([o.azimuth for o in objects])
    assert len(az) > 5 and np.abs(az[:, None] - centres).min(1).max() < 1e-9
    assert len({round(o.elevation, 9) for o in objects}) == 1  # one distance bin: one elevation


def test_image_position_embedding_starts_as_a_no_op():
    import dataclasses

    td = batch(1, 3)
    torch.manual_seed(0)
    plain = dataclasses.replace(PRESETS["tiny"], image_positions=False).setup().eval()
    with_pos = dataclasses.replace(PRESETS["tiny"], image_positions=True).setup().eval()
    assert "tokens.position_embed" not in plain.state_dict()
    missing, _ = with_pos.load_state_dict(plain.state_dict(), strict=False)
    assert missing == ["tokens.position_embed"]
    torch.testing.assert_close(
        plain.sequence(td, ("hand",))["hand_chunk"], with_pos.sequence(td, ("hand",))["hand_chunk"]
    )


def test_flat_bc_minibatches_train_a_memoryless_hand_and_refuse_a_windowed_one():
    import dataclasses

    from eyerl.models import StreamConfig
    from eyerl.models.readout import FlatReadoutConfig

    torch.manual_seed(0)
    head = StreamConfig(depth=1, window=1, readout=FlatReadoutConfig(mode="head"))
    flat = dataclasses.replace(PRESETS["tiny"], hand=head)
    fort = flat.setup()
    params = fort.hand_parameters() + fort.shared_parameters()
    cfg = BCConfig(epochs=5, minibatch_frames=4, lr=3e-3)
    learner = HandLearner(make_hand_module(fort), params, cfg, 20)
    td = batch()
    first = learner.update(td)["bc_loss"]
    for _ in range(10):
        last = learner.update(td)
    assert last["bc_loss"] < 0.7 * first
    assert make_hand_module(fort).memoryless
    blocks = make_hand_module(PRESETS["tiny"].setup())  # attention blocks over a step window
    assert not blocks.memoryless
    with pytest.raises(ValueError, match="memoryless"):
        HandLearner(blocks, params, cfg, 20)

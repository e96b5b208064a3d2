"""The flat readout option of a FoRT stream: both modes agree step vs sequence, it reads *where*
a feature is, it is off in the paper's model, and its parameters belong to the right stream."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from eyerl.models import PRESETS, FoRTConfig
from eyerl.models.readout import FlatReadout, FlatReadoutConfig

from .conftest import random_obs
from .test_fort import KEYS, _steps


def _with_readouts(
    cfg: FoRTConfig,
    eye: str | None,
    hand: str | None,
    levels: tuple[int, ...] | None = None,
    hand_inputs: str = "slots",
) -> FoRTConfig:
    def ro(mode: str | None, inputs: str = "slots") -> FlatReadoutConfig | None:
        if mode is None:
            return None
        return FlatReadoutConfig(mode=mode, hidden=32, levels=levels, inputs=inputs)  # type: ignore[arg-type]

    return dataclasses.replace(
        cfg,
        eye=dataclasses.replace(cfg.eye, readout=ro(eye)),
        hand=dataclasses.replace(cfg.hand, readout=ro(hand, hand_inputs)),
    )


@pytest.mark.parametrize(
    ("eye", "hand", "inputs"),
    [
        ("head", "head", "slots"),
        ("token", "token", "slots"),
        (None, "head", "slots"),
        ("token", None, "slots"),
        ("head", "head", "world"),
        (None, "token", "world"),
    ],
)
@torch.no_grad()
def test_step_mode_equals_sequence_mode_with_readouts(tiny_config, eye, hand, inputs):
    torch.manual_seed(0)
    cfg = _with_readouts(tiny_config, eye, hand, hand_inputs=inputs)
    fort = cfg.setup().eval()
    obs = random_obs(cfg, 3, 9, boundary=5)
    seq, step = fort.sequence(obs), _steps(fort, obs)
    for k in KEYS:
        assert seq[k].shape == step[k].shape
        torch.testing.assert_close(step[k], seq[k], atol=1e-5, rtol=0)
    assert seq["hand_chunk"].shape == (3, 9, cfg.chunk, cfg.joints)
    assert seq["hand_chunk"].abs().max() <= 1


@torch.no_grad()
def test_a_head_readout_sees_only_its_step_and_its_levels(tiny_config):
    """A "head" readout at step t changes with step t's image of a read level, nothing else."""
    torch.manual_seed(0)
    fort = _with_readouts(tiny_config, "head", "head", levels=(1,)).setup().eval()
    obs = random_obs(tiny_config, 2, 5)
    with torch.no_grad():
        feats = fort.pyramid_features(obs["pyramid"].flatten(0, 1)).unflatten(0, (2, 5))
    obs = obs.exclude("pyramid").set("pyramid_features", feats)
    ref = fort.sequence(obs)
    for level, reads in ((0, False), (1, True)):
        poked = obs.clone()
        poked["pyramid_features"][0, 2, level] += 1.0 + torch.rand_like(feats[0, 2, level])
        out = fort.sequence(poked)
        for k in KEYS:
            diff = (out[k] - ref[k]).abs().flatten(2).amax(-1)  # (B, T)
            assert bool((diff[0, 2] > 1e-4) == reads), (k, level)
            mask = torch.ones_like(diff, dtype=torch.bool)
            mask[0, 2] = False
            assert diff[mask].max() < 1e-6, (k, level)


def test_the_readout_learns_where_a_feature_is():
    """Which of 16 token places holds a bright feature: a few hundred steps of the readout get
    it right (an order-blind pooling of the tokens could not)."""
    torch.manual_seed(0)
    channels, tokens, width = 12, 16, 16
    readout = FlatReadout(
        FlatReadoutConfig(token_dim=4, hidden=64), channels, tokens, levels=1, width=width
    )
    head = torch.nn.Linear(width, tokens)
    params = [*readout.parameters(), *head.parameters()]
    opt = torch.optim.Adam(params, lr=3e-3)
    hot = torch.randn(channels)

    def batch(n: int) -> tuple[torch.Tensor, torch.Tensor]:
        feats = torch.randn(n, 1, tokens, channels)
        where = torch.randint(tokens, (n,))
        feats[torch.arange(n), 0, where] = hot + 0.1 * torch.randn(n, channels)
        return feats, where

    base = torch.zeros(1, 3, width)
    for _ in range(300):
        feats, where = batch(64)
        loss = torch.nn.functional.cross_entropy(
            head(readout(feats, base.expand(64, -1, -1))), where
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    feats, where = batch(512)
    with torch.no_grad():
        guess = head(readout(feats, base.expand(512, -1, -1))).argmax(-1)
    assert (guess == where).float().mean() > 0.95


def _world_readout(tokens: int = 16, **kw) -> tuple[FlatReadout, torch.Tensor]:
    """A one-level world readout over a 4 x 4 token grid of the cpu-bcrl pyramid's widest level."""
    from eyerl.models.backbones import token_rays

    rays = token_rays(PRESETS["cpu-bcrl"].pyramid, 4)
    cfg = FlatReadoutConfig(inputs="world", levels=(2,), **kw)
    return FlatReadout(cfg, 12, tokens, levels=3, width=16, token_rays=rays), rays[2]


def test_a_world_readout_attends_to_the_world_direction_of_a_feature():
    """With one head scoring a feature far above the rest, the attended direction is the ray of
    the token holding it, turned by the gaze: the same world direction from any gaze."""
    from eyerl.render import R_world_camera, gaze_direction

    torch.manual_seed(0)
    readout, rays = _world_readout(heads=1, token_dim=4)
    with torch.no_grad():
        readout.score.weight.zero_()
        readout.score.weight[0, 0] = 50.0
        readout.score.bias.zero_()
    az = torch.deg2rad(torch.tensor([0.0, 40.0, -120.0]))
    el = torch.deg2rad(torch.tensor([0.0, -40.0, 20.0]))
    feats = torch.zeros(3, 1, 16, 12)
    hot = torch.tensor([5, 0, 10])
    proj = readout.proj.weight.detach()  # the standardised hot vector projects to slot 0
    vec = torch.linalg.pinv(proj)[:, 0]
    feats[torch.arange(3), 0, hot] = 10 * vec / vec.std()
    x = readout.proj(readout.norm(feats))
    pooled = readout._pool(x, gaze_direction(az, el))  # (3, 1, 1, 3 + 4 + 1)
    want = torch.einsum("nij,nj->ni", R_world_camera(az, el), rays[hot])
    torch.testing.assert_close(pooled[:, 0, 0, :3], want, atol=1e-3, rtol=0)


def test_a_world_readout_learns_a_world_place_across_gazes_where_slots_do_not():
    """The world azimuth of a bright feature seen from random gazes (the hand's problem when
    the eye wanders): a world readout learns it from few examples, a slot readout must learn
    every (gaze, slot) pair and stays far off."""
    from eyerl.render import R_world_camera, direction_to_angles, gaze_direction

    _, rays = _world_readout()
    hot = torch.randn(12)

    def batch(n: int, gen: torch.Generator):
        az = torch.deg2rad(10.0 * torch.randint(-9, 10, (n,), generator=gen))
        el = torch.deg2rad(10.0 * torch.randint(-4, 1, (n,), generator=gen))
        where = torch.randint(16, (n,), generator=gen)
        feats = torch.randn(n, 3, 16, 12, generator=gen)
        feats[torch.arange(n), 2, where] = hot + 0.1 * torch.randn(n, 12, generator=gen)
        d = torch.einsum("nij,nj->ni", R_world_camera(az, el), rays[where])
        gaze = gaze_direction(az, el)
        return feats, gaze, direction_to_angles(d)[0]

    errors = {}
    for inputs in ("world", "slots"):
        torch.manual_seed(0)
        if inputs == "world":
            readout, _ = _world_readout(hidden=64, token_dim=4)
        else:
            slots = FlatReadoutConfig(levels=(2,), hidden=64, token_dim=4)
            readout = FlatReadout(slots, 12, 16, levels=3, width=16)
        gaze_in = torch.nn.Linear(3, 16)  # the gaze token a stream would pass
        head = torch.nn.Linear(16, 2)  # (cos, sin) of the world azimuth
        params = [*readout.parameters(), *gaze_in.parameters(), *head.parameters()]
        opt = torch.optim.Adam(params, lr=3e-3)
        train = batch(512, torch.Generator().manual_seed(1))  # few examples, as in one rollout
        for _ in range(300):
            feats, gaze, az = train
            base = torch.cat((gaze_in(gaze)[:, None], torch.zeros(len(gaze), 2, 16)), 1)
            out = head(readout(feats, base, gaze))
            loss = (out - torch.stack((az.cos(), az.sin()), -1)).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        feats, gaze, az = batch(512, torch.Generator().manual_seed(2))
        with torch.no_grad():
            base = torch.cat((gaze_in(gaze)[:, None], torch.zeros(len(gaze), 2, 16)), 1)
            out = head(readout(feats, base, gaze))
        err = torch.atan2(out[:, 1], out[:, 0]) - az
        errors[inputs] = float(torch.rad2deg(torch.atan2(err.sin(), err.cos()).abs().mean()))
    assert errors["world"] < 8.0, errors
    assert errors["slots"] > 2 * errors["world"], errors


def test_readout_parameters_belong_to_their_stream(tiny_config):
    fort = _with_readouts(tiny_config, "token", "head").setup()
    eye_ids = {id(p) for p in fort.eye_parameters()}
    hand_ids = {id(p) for p in fort.hand_parameters()}
    assert fort.eye.readout is not None and fort.hand.readout is not None
    assert {id(p) for p in fort.eye.readout.parameters()} <= eye_ids
    assert {id(p) for p in fort.hand.readout.parameters()} <= hand_ids
    assert fort.hand_chunk_head is not None
    assert {id(p) for p in fort.hand_chunk_head.parameters()} <= hand_ids
    assert not eye_ids & hand_ids
    plain = tiny_config.setup()
    assert plain.hand_chunk_head is None and plain.eye.readout is None


def test_the_paper_models_have_no_readout():
    for name in ("paper", "release", "no-fovea", "cpu-demo", "tiny"):
        assert PRESETS[name].eye.readout is None and PRESETS[name].hand.readout is None
    assert PRESETS["cpu-bcrl"].hand.readout == FlatReadoutConfig(mode="head", inputs="world")
    assert PRESETS["cpu-bcrl"].eye.readout == FlatReadoutConfig(mode="head")


def test_bad_readout_settings_are_clear_errors(tiny_config):
    with pytest.raises(ValueError, match="mode"):
        FlatReadoutConfig(mode="pool")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=">= 1"):
        FlatReadoutConfig(token_dim=0)
    with pytest.raises(ValueError, match="inputs"):
        FlatReadoutConfig(inputs="grid")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="token_rays"):
        FlatReadout(FlatReadoutConfig(inputs="world"), 12, 16, levels=3, width=16)
    with pytest.raises(ValueError, match="out of range"):
        _with_readouts(tiny_config, None, "head", levels=(5,)).setup()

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
    cfg: FoRTConfig, eye: str | None, hand: str | None, levels: tuple[int, ...] | None = None
) -> FoRTConfig:
    def ro(mode: str | None) -> FlatReadoutConfig | None:
        return None if mode is None else FlatReadoutConfig(mode=mode, hidden=32, levels=levels)  # type: ignore[arg-type]

    return dataclasses.replace(
        cfg,
        eye=dataclasses.replace(cfg.eye, readout=ro(eye)),
        hand=dataclasses.replace(cfg.hand, readout=ro(hand)),
    )


@pytest.mark.parametrize(
    ("eye", "hand"), [("head", "head"), ("token", "token"), (None, "head"), ("token", None)]
)
@torch.no_grad()
def test_step_mode_equals_sequence_mode_with_readouts(tiny_config, eye, hand):
    torch.manual_seed(0)
    cfg = _with_readouts(tiny_config, eye, hand)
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
    assert PRESETS["cpu-bcrl"].hand.readout == FlatReadoutConfig(mode="head")


def test_bad_readout_settings_are_clear_errors(tiny_config):
    with pytest.raises(ValueError, match="mode"):
        FlatReadoutConfig(mode="pool")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=">= 1"):
        FlatReadoutConfig(token_dim=0)
    with pytest.raises(ValueError, match="out of range"):
        _with_readouts(tiny_config, None, "head", levels=(5,)).setup()

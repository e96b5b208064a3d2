"""FoRT: step mode equals sequence mode, and each attention rule, probed by perturbing inputs."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from eyerl.models import PRESETS, FoRT, parameter_counts

from .conftest import random_obs

KEYS = ("logits", "state_value", "hand_chunk")


def _steps(fort: FoRT, obs) -> dict[str, torch.Tensor]:
    state, outs = None, []
    for t in range(obs.shape[1]):
        out, state = fort.step(obs[:, t], state)
        outs.append(out)
    return {k: torch.stack([o[k] for o in outs], 1) for k in KEYS}


@torch.no_grad()
def test_step_mode_equals_sequence_mode(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 3, 9, boundary=5)  # W = 4: the window slides and resets
    seq = tiny_fort.sequence(obs)
    step = _steps(tiny_fort, obs)
    for k in KEYS:
        assert seq[k].shape == step[k].shape
        torch.testing.assert_close(step[k], seq[k], atol=1e-5, rtol=0)
    assert seq["logits"].shape == (3, 9, tiny_config.n_actions)
    assert seq["hand_chunk"].shape == (3, 9, tiny_config.chunk, 7)
    assert seq["hand_chunk"].abs().max() <= 1


@torch.no_grad()
def test_step_state_resets_rows_at_is_init(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 2, 6)
    state = None
    for t in range(4):
        _, state = tiny_fort.step(obs[:, t], state)
    nxt = obs[:, 4].clone()
    nxt["is_init"][0] = True
    out, _ = tiny_fort.step(nxt, state)
    fresh, _ = tiny_fort.step(nxt[:1], None)
    torch.testing.assert_close(out["logits"][0], fresh["logits"][0], atol=1e-6, rtol=0)
    cont, _ = tiny_fort.step(obs[1:2, 4], None)  # row 1 kept its history: not a fresh start
    assert (out["logits"][1] - cont["logits"][0]).abs().max() > 1e-4


@torch.no_grad()
def test_step_rows_advance_only_the_chosen_rows_memory(tiny_fort, tiny_config):
    # A partial reset: row 0 restarts on a new observation, row 1 keeps its episode. With
    # rows=[True, False] the step touches row 0's memory alone, so row 1 then goes on exactly
    # as if that step had never been taken, and row 0 as if it had.
    obs = random_obs(tiny_config, 2, 6)
    state = None
    for t in range(3):
        _, state = tiny_fort.step(obs[:, t], state)
    before = [h.clone() for h in state.history["eye"]]
    restart = obs[:, 3].clone()
    restart["is_init"][:] = True
    _, state = tiny_fort.step(restart, state, rows=torch.tensor([True, False]))
    for h, old in zip(state.history["eye"], before, strict=True):
        assert torch.equal(h[1], old[1]) and not torch.equal(h[0], old[0])
    out, _ = tiny_fort.step(obs[:, 4], state)
    _, restarted = tiny_fort.step(restart[:1], None)
    alone, _ = tiny_fort.step(obs[:1, 4], restarted)
    torch.testing.assert_close(out["logits"][0], alone["logits"][0], atol=1e-6, rtol=0)
    kept = None
    for t in (0, 1, 2, 4):
        one, kept = tiny_fort.step(obs[1:2, t], kept)
    torch.testing.assert_close(out["logits"][1], one["logits"][0], atol=1e-6, rtol=0)


@pytest.fixture
def shallow_fort(tiny_config) -> FoRT:
    """One eye block: the per-block attention rules become end-to-end rules."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny_config, eye=dataclasses.replace(tiny_config.eye, depth=1))
    return cfg.setup().eval()


def _changed(fort, obs, key, b, t, stream_key):
    """Per-step max change of ``stream_key`` outputs of row b after perturbing obs[key][b, t]."""
    with torch.no_grad():
        ref = fort.sequence(obs)[stream_key]
        poked = obs.clone()
        poked[key][b, t] += 0.5 * torch.randn_like(poked[key][b, t]) + 0.5
        out = fort.sequence(poked)[stream_key]
    return (out - ref)[b].abs().flatten(1).amax(1) > 1e-6


def test_images_reach_only_their_own_step(shallow_fort, tiny_config):
    obs = random_obs(tiny_config, 2, 8)
    for key in ("logits", "hand_chunk"):
        changed = _changed(shallow_fort, obs, "pyramid", 1, 3, key)
        assert changed.tolist() == [t == 3 for t in range(8)], key  # no past images


def test_eye_sees_a_window_of_non_image_tokens(shallow_fort, tiny_config):
    w = tiny_config.eye.window  # 4
    obs = random_obs(tiny_config, 2, 9)
    changed = _changed(shallow_fort, obs, "gaze", 0, 2, "logits")
    assert changed.tolist() == [2 <= t < 2 + w for t in range(9)]  # causal, W steps


def test_eye_memory_grows_by_a_window_per_block(tiny_fort, tiny_config):
    """History travels through earlier steps' non-image tokens, one window per block: a gaze at
    step 1 (an input of block 1) reaches 1 + depth (W - 1); an image at step 1 (read by block 1,
    so in the history only from block 2 on) reaches 1 + (depth - 1) (W - 1)."""
    w, depth = tiny_config.eye.window, tiny_config.eye.depth
    obs = random_obs(tiny_config, 1, 10)
    for key, hops in (("gaze", depth), ("pyramid", depth - 1)):
        changed = _changed(tiny_fort, obs, key, 0, 1, "logits")
        assert changed.tolist() == [1 <= t <= 1 + hops * (w - 1) for t in range(10)], key


def test_eye_window_never_crosses_an_episode_start(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 2, 9, boundary=4)
    for key in ("gaze", "pyramid"):
        changed = _changed(tiny_fort, obs, key, 1, 3, "logits")
        assert changed.tolist() == [t == 3 for t in range(9)], key
    # The same perturbation in row 0 (no boundary) does reach later steps.
    assert _changed(tiny_fort, obs, "gaze", 0, 3, "logits")[4]


def test_hand_sees_only_its_current_step(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 2, 6)
    for key in ("gaze", "proprio"):
        changed = _changed(tiny_fort, obs, key, 0, 2, "hand_chunk")
        assert changed.tolist() == [t == 2 for t in range(6)], key


def test_image_tokens_are_read_only(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 1, 3)
    seen: list[torch.Tensor] = []
    hooks = [
        block.register_forward_hook(lambda mod, args, out: seen.append(args[1]))
        for stream in (tiny_fort.eye, tiny_fort.hand)
        for block in stream.blocks
    ]
    with torch.no_grad():
        tiny_fort.sequence(obs)
        feats = tiny_fort.pyramid_features(obs["pyramid"].flatten(0, 1))
        tokens = tiny_fort.tokens.image(feats)
    for h in hooks:
        h.remove()
    assert len(seen) == len(tiny_fort.eye.blocks) + len(tiny_fort.hand.blocks)
    for images in seen:  # every block of both streams reads the tokeniser's output, unchanged
        torch.testing.assert_close(images, tokens)


def test_feature_hook_and_precomputed_features(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 2, 3)
    with torch.no_grad():
        ref = tiny_fort.sequence(obs)["logits"]
        feats = tiny_fort.pyramid_features(obs["pyramid"].flatten(0, 1))
        given = obs.exclude("pyramid")
        given["pyramid_features"] = feats.unflatten(0, (2, 3))
        torch.testing.assert_close(tiny_fort.sequence(given)["logits"], ref)
        calls = []

        def cache(pyramid: torch.Tensor) -> torch.Tensor:
            calls.append(pyramid.shape)
            return feats

        tiny_fort.feature_fn = cache
        torch.testing.assert_close(tiny_fort.sequence(obs)["logits"], ref)
        assert calls == [(6, *obs["pyramid"].shape[2:])]
        tiny_fort.feature_fn = lambda p: torch.zeros_like(feats)
        assert (tiny_fort.sequence(obs)["logits"] - ref).abs().max() > 1e-4


def test_missing_target_view_gives_a_zero_target_token(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 1, 2)
    with torch.no_grad():
        out = tiny_fort.sequence(obs.exclude("target_view"))["logits"]
        with_target = tiny_fort.sequence(obs)["logits"]
    assert out.shape == with_target.shape and (out - with_target).abs().max() > 1e-5


def test_proprio_token_dropout_only_in_training(tiny_fort):
    x = torch.randn(4000, 7)
    tok = tiny_fort.tokens
    tok.train()
    dropped = (tok.proprio_token(x, 0.1) == tok.proprio_dropped).all(-1).float().mean()
    assert 0.07 < dropped < 0.13
    tok.eval()
    assert not (tok.proprio_token(x, 0.1) == tok.proprio_dropped).all(-1).any()


def test_presets_and_parameter_counts():
    counts = {name: parameter_counts(cfg) for name, cfg in PRESETS.items()}
    assert 21e6 < counts["paper"]["backbone"] < 23e6  # ViT-S
    assert 21e6 < counts["release"]["backbone"] < 23e6
    assert PRESETS["release"].n_actions == 25 and PRESETS["release"].pyramid.levels == 3
    assert PRESETS["no-fovea"].pyramid.levels == 1 and PRESETS["no-fovea"].pyramid.resolution == 448
    for c in counts.values():
        assert c["tokenisers"] > 0 and c["eye"] > 0 and c["hand"] > 0
    assert (
        counts["tiny"]["trainable"] < counts["cpu-demo"]["trainable"] < counts["paper"]["trainable"]
    )


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_runs_both_modes(name):
    cfg = PRESETS[name]
    cfg = dataclasses.replace(cfg, backbone=dataclasses.replace(cfg.backbone, pretrained=False))
    torch.manual_seed(0)
    fort = cfg.setup().eval()
    obs = random_obs(cfg, 1, 2)
    with torch.no_grad():  # run the backbone over the crops once, then both modes
        feats = fort.pyramid_features(obs["pyramid"].flatten(0, 1)).unflatten(0, (1, 2))
        obs = obs.exclude("pyramid").set("pyramid_features", feats)
        seq = fort.sequence(obs)
        step = _steps(fort, obs)
    n_tokens = {"paper": 1024, "release": 768, "no-fovea": 1024}
    if name in n_tokens:
        assert fort.token_xy.shape == (n_tokens[name], 2)
    assert seq["logits"].shape == (1, 2, cfg.n_actions)
    assert seq["hand_chunk"].shape == (1, 2, cfg.chunk, cfg.joints)
    for k in KEYS:
        torch.testing.assert_close(step[k], seq[k], atol=1e-5, rtol=0)


def test_a_pyramid_of_the_wrong_shape_is_a_clear_error(tiny_fort, tiny_config):
    obs = random_obs(tiny_config, 1, 2)
    obs = obs.exclude("pyramid").set("pyramid", torch.rand(1, 2, 3, 3, 32, 32))
    with pytest.raises(ValueError, match="env's pyramid"):
        tiny_fort.sequence(obs)


@pytest.mark.parametrize("name", list(PRESETS))
def test_parameter_groups_cover_the_model_without_overlap(name):
    """Eye, hand and shared groups against model.parameters() itself: every trainable parameter
    is in exactly one group, and the frozen backbone in none."""
    cfg = PRESETS[name]
    cfg = dataclasses.replace(cfg, backbone=dataclasses.replace(cfg.backbone, pretrained=False))
    fort = cfg.setup()
    groups = {
        "eye": fort.eye_parameters(),
        "shared": fort.shared_parameters(),
        "hand": fort.hand_parameters(),
    }
    owner: dict[int, str] = {}
    for group, params in groups.items():
        for p in params:
            assert id(p) not in owner, f"a parameter is in both {owner[id(p)]} and {group}"
            owner[id(p)] = group
    backbone = {id(p) for p in fort.backbone.parameters()}
    for pname, p in fort.named_parameters():
        if id(p) in backbone:
            assert id(p) not in owner and not p.requires_grad, f"{pname}: backbone in a group"
        else:
            assert id(p) in owner, f"{pname}: trainable but in no parameter group"
    counts = parameter_counts(fort)
    assert counts["trainable"] == sum(p.numel() for p in fort.parameters() if id(p) in owner)

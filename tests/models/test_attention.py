"""Masked attention: the FlexAttention path equals the dense SDPA path (forward, on CPU), both
come from the same mask function, and cached block masks follow new episode boundaries."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F
from torch.nn.attention.flex_attention import create_mask

from eyerl.models import FlexMasks, dense_mask, masked_attention, window_mask_mod, window_valid

from .conftest import random_obs


def _qkv(bt, m, n_image, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    kv = n_image + w * m
    return [torch.randn(bt, 2, length, 16, generator=g) for length in (m, kv, kv)]


def _valid(bt, w, seed=0):
    valid = torch.rand(bt, w, generator=torch.Generator().manual_seed(seed)) > 0.5
    valid[:, -1] = True  # the current step is always visible
    return valid


@pytest.mark.parametrize("n_image", [30, 256])  # 256: whole image-only flex blocks
def test_flex_equals_sdpa_forward(n_image):
    bt, m, w = 6, 4, 5
    q, k, v = _qkv(bt, m, n_image, w)
    valid = _valid(bt, w)
    sdpa = masked_attention(q, k, v, valid, n_image, backend="sdpa")
    flex = masked_attention(q, k, v, valid, n_image, backend="flex")
    torch.testing.assert_close(flex, sdpa, atol=1e-5, rtol=1e-5)
    # The mask matters: without it the result differs.
    assert (F.scaled_dot_product_attention(q, k, v) - sdpa).abs().max() > 1e-3


def test_dense_mask_is_the_mask_function_evaluated_everywhere():
    bt, m, n_image, w = 3, 4, 10, 3
    mod = window_mask_mod(n_image, m, _valid(bt, w, seed=2))
    kv = n_image + w * m
    expected = create_mask(mod, bt, 1, m, kv, device="cpu")
    assert torch.equal(dense_mask(mod, bt, m, kv, torch.device("cpu")), expected)


def test_cached_block_mask_reads_new_boundaries_without_rebuilding():
    masks = FlexMasks()
    bt, m, n_image, w = 5, 3, 20, 4
    q, k, v = _qkv(bt, m, n_image, w)
    first = masks(_valid(bt, w, seed=0), n_image, m)
    for seed in (1, 2):
        valid = _valid(bt, w, seed=seed)
        block_mask = masks(valid, n_image, m)
        assert block_mask is first  # same bucket: not rebuilt
        flex = masked_attention(q, k, v, valid, n_image, backend="flex", flex_masks=masks)
        sdpa = masked_attention(q, k, v, valid, n_image, backend="sdpa")
        torch.testing.assert_close(flex, sdpa, atol=1e-5, rtol=1e-5)
    assert masks(_valid(3, w), n_image, m) is first  # fewer rows fit the same bucket


def test_window_valid_counts_back_to_the_episode_start():
    is_init = torch.tensor([[True, False, False, True, False]])
    valid = window_valid(is_init, 3)[0]
    # slot w of step t is step t - 2 + w
    assert valid.tolist() == [
        [False, False, True],
        [False, True, True],
        [True, True, True],
        [False, False, True],
        [False, True, True],
    ]


def test_fort_flex_and_sdpa_give_the_same_outputs(tiny_config):
    obs = random_obs(tiny_config, 2, 6, boundary=3)
    outs = {}
    for backend in ("sdpa", "flex"):
        torch.manual_seed(0)
        fort = dataclasses.replace(tiny_config, attention=backend).setup().eval()
        with torch.no_grad():
            outs[backend] = fort.sequence(obs)
    for key in ("logits", "state_value", "hand_chunk"):
        torch.testing.assert_close(outs["flex"][key], outs["sdpa"][key], atol=1e-5, rtol=1e-5)

"""Backbones: local DINO checkpoints through the user path, clear errors, EfficientNet's real
ImageNet weights, frozen behaviour, and token positions in eye-image pixels."""

from __future__ import annotations

import math

import pytest
import torch

from eyerl.models import (
    BackboneConfig,
    BackboneWeightsError,
    FrozenBackbone,
    VisionTransformer,
    ViTConfig,
    token_positions,
)
from eyerl.models.backbones import IMAGENET_MEAN, IMAGENET_STD
from eyerl.render import FovealPyramid, PinholeCamera, render

TINY_V2 = ViTConfig(
    family="dinov2", patch_size=14, width=64, depth=2, heads=1, mlp_hidden=128, pos_grid=4
)
TINY_V3 = ViTConfig(
    family="dinov3",
    patch_size=16,
    width=128,
    depth=2,
    heads=2,
    mlp_hidden=256,
    registers=4,
    norm_eps=1e-5,
)


def _normalise(x: torch.Tensor) -> torch.Tensor:
    return (x - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(
        1, 3, 1, 1
    )


def _random_vit(cfg: ViTConfig) -> VisionTransformer:
    torch.manual_seed(1)
    vit = VisionTransformer(cfg)
    with torch.no_grad():  # LayerScale at 1e-5 would hide the blocks: make them count
        for name, p in vit.named_parameters():
            if name.endswith("gamma"):
                p.fill_(1.0)
    return vit.eval()


@pytest.mark.parametrize("registers", [0, 4])
def test_dinov2_checkpoint_loads_from_env_var_folder(tmp_path, monkeypatch, registers):
    import dataclasses

    ref = _random_vit(dataclasses.replace(TINY_V2, registers=registers))
    torch.save(ref.state_dict(), tmp_path / "dinov2_vits14_pretrain.pth")
    monkeypatch.setenv("EYERL_DINOV2_WEIGHTS", str(tmp_path))
    backbone = FrozenBackbone(
        BackboneConfig("dinov2_vits14"), resolution=70
    )  # 5x5: pos-embed resized
    assert (backbone.grid, backbone.channels) == (5, 64)
    x = torch.rand(3, 3, 70, 70)
    expected = ref(_normalise(x)).flatten(1, 2)
    torch.testing.assert_close(backbone(x), expected)
    other = VisionTransformer(dataclasses.replace(TINY_V2, registers=registers)).eval()
    assert not torch.allclose(other(_normalise(x)).flatten(1, 2), expected)


def test_dinov3_checkpoint_loads_from_path_and_masks_key_bias(tmp_path):
    ref = _random_vit(TINY_V3)
    state = {k: v.clone() for k, v in ref.state_dict().items()}
    width = TINY_V3.width
    for i in range(TINY_V3.depth):  # official files carry a k-bias mask and a (masked) k bias
        state[f"blocks.{i}.attn.qkv.bias"][width : 2 * width] = 5.0
        mask = torch.ones(3 * width)
        mask[width : 2 * width] = 0
        state[f"blocks.{i}.attn.qkv.bias_mask"] = mask
    path = tmp_path / "my_dinov3.pth"
    torch.save(state, path)
    backbone = FrozenBackbone(BackboneConfig("dinov3_vits16", weights=str(path)), resolution=64)
    with torch.no_grad():  # what the mask means: no key bias at all
        for block in ref.blocks:
            block.attn.qkv.bias[width : 2 * width] = 0
    x = torch.rand(2, 3, 64, 64)
    torch.testing.assert_close(backbone(x), ref(_normalise(x)).flatten(1, 2))


def test_missing_checkpoint_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("EYERL_DINOV2_WEIGHTS", raising=False)
    with pytest.raises(BackboneWeightsError) as err:
        FrozenBackbone(BackboneConfig("dinov2_vits14"), resolution=224)
    msg = str(err.value)
    assert (
        "EYERL_DINOV2_WEIGHTS" in msg
        and "dinov2_vits14_pretrain.pth" in msg
        and "never downloads" in msg
    )
    with pytest.raises(BackboneWeightsError, match="does not exist"):
        FrozenBackbone(
            BackboneConfig("dinov3_vits16", weights=str(tmp_path / "nope.pth")), resolution=256
        )
    junk = tmp_path / "junk.pth"
    torch.save({"something": torch.zeros(1)}, junk)
    with pytest.raises(BackboneWeightsError, match="not a DINO ViT"):
        FrozenBackbone(BackboneConfig("dinov2_vits14", weights=str(junk)), resolution=224)


def test_efficientnet_lite0_weights_give_imagenet_features(jordan_pond_small):
    backbone = FrozenBackbone(BackboneConfig("efficientnet_lite0"), resolution=224)
    az = torch.tensor([0.0, 1.0, 2.0, -1.0, -2.0, 3.0], dtype=torch.float64)
    views = render(
        jordan_pond_small, az, torch.zeros(6, dtype=torch.float64), PinholeCamera(70, 224)
    )
    noise = torch.rand(6, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        top5 = {
            name: backbone.extractor.classify(_normalise(x)).topk(5).indices
            for name, x in (("pano", views), ("noise", noise))
        }
    # ImageNet 970..980 are landscapes (alp, cliff, lakeside, promontory, valley, ...).
    landscape = lambda idx: ((idx >= 970) & (idx <= 980)).any(-1)  # noqa: E731
    assert landscape(top5["pano"]).sum() >= 5
    assert landscape(top5["noise"]).sum() == 0
    assert set(top5["pano"][:, 0].tolist()).isdisjoint(top5["noise"][:, 0].tolist())
    assert backbone(views[:2]).shape == (2, 14 * 14, 112)


def test_backbone_stays_frozen(tiny_fort):
    tiny_fort.train()
    bb = tiny_fort.backbone
    assert not bb.extractor.training
    assert all(not p.requires_grad for p in bb.parameters())
    x = torch.rand(2, 3, 32, 32, requires_grad=True)
    assert bb(x).grad_fn is None
    assert torch.equal(bb(x), bb(x))


def test_token_positions_are_patch_centres_in_eye_pixels():
    pyramid = FovealPyramid(levels=3, resolution=32, fovea_px=320.0)
    grid, patch = 4, 8
    pos = token_positions(pyramid, grid).view(3, grid, grid, 2)
    for level in range(3):
        u, v = pyramid.crop_pixels(level)  # OpenCV pixel centres of every crop pixel
        # The pixel-edge convention of token positions is OpenCV's + 0.5.
        cu = u.view(grid, patch, grid, patch).mean((1, 3)) + 0.5
        cv = v.view(grid, patch, grid, patch).mean((1, 3)) + 0.5
        torch.testing.assert_close(pos[level, ..., 0], cu.float())
        torch.testing.assert_close(pos[level, ..., 1], cv.float())
    # Every level is centred on the image centre; spacing grows with the crop side.
    centre = torch.tensor([pyramid.camera.width / 2, pyramid.camera.height / 2])
    torch.testing.assert_close(pos.mean((1, 2)), centre.expand(3, 2))
    spacing = pos[:, 0, 1, 0] - pos[:, 0, 0, 0]
    torch.testing.assert_close(spacing, torch.tensor(pyramid.crop_sizes) / grid)
    assert math.isclose(spacing[-1] / spacing[0], pyramid.crop_sizes[-1] / pyramid.crop_sizes[0])


@pytest.mark.parametrize(
    ("name", "layout_name"),
    [("dinov2_vits14", "DINOV2_VITS14"), ("dinov3_vits16", "DINOV3_VITS16")],
)
def test_official_checkpoint_layout_loads_and_matches_the_random_architecture(name, layout_name):
    """A state dict with the published names and shapes loads strictly (every key used, none
    missing), and eyerl's own architecture for the preset has exactly that layout."""
    from eyerl.models.backbones import BACKBONES, build_dino
    from eyerl.models.vit import vit_from_state_dict

    from . import dino_layouts

    layout = getattr(dino_layouts, layout_name)
    state = {key: torch.zeros(shape) for key, shape in layout.items()}
    vit = vit_from_state_dict(state)  # strict load: a renamed or reshaped key fails here
    loaded = {k: tuple(v.shape) for k, v in vit.state_dict().items()}
    expected = {k: v for k, v in layout.items() if not k.endswith("attn.qkv.bias_mask")}
    assert loaded == expected
    random = build_dino(BACKBONES[name], None, pretrained=False)
    assert {k: tuple(v.shape) for k, v in random.state_dict().items()} == expected

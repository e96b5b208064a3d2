"""Named FoRT configurations, all made with ``dataclasses.replace`` from one base, and their sizes.

- "paper": DINOv2 ViT-S/14 over the paper's 4 x 224 pyramid, width 384, 12 heads, 9 actions;
- "release": DINOv3 ViT-S/16 over the released code's 3 x 256 pyramid, 3 blocks each for eye and
  hand, RoPE axes (8, 12, 12), theta 1000, 25 actions;
- "no-fovea": the paper's model on one full-frame level at twice the resolution (1 x 448);
- "cpu-demo": EfficientNet-Lite0 (packaged ImageNet weights, stride 16: 7 x 7 tokens a level)
  over the released code's 3 crops (320 to 1920 px) resized to 112, width 128, 2 blocks each:
  an eye + hand step fits the 30 Hz budget on two CPU cores (benchmarks/policy.py);
- "cpu-bcrl": the BC-RL loop on two CPU cores: EfficientNet-Lite0 over the released 3 crops
  resized to 64 (4 x 4 tokens a level), width 64, 15-step chunks (1 s at 15 Hz). Both streams
  read the step's features through a flat "head" readout (:mod:`eyerl.models.readout`), not
  through attention: a one-block attention hand never learned *where* the target is from the
  tokens (its error after a target jump stayed at the blind level), the readout does. The eye
  reads every token in its own slots (where in the *image*: which way to turn); the hand
  reads attention poolings that give the *world* direction of what they attend to, so it
  learns where the target is from every view that shows it, whatever the gaze. With slots the
  hand learned one gaze at a time, did worse with a wandering eye than blind, and taught the
  eye to look away (held-out target in view 0.24 after cpu-demo training; 0.76 with the world
  readout). So this preset's eye is memoryless (the step's view, gaze and proprio) and its
  transformer blocks, kept for the attention variant, go unused. The hand drops its proprio
  token half the time in training (paper 0.1): without it the hand must read the target to
  place its absolute chunks, so it learns to look from every step with the target in view;
  "cpu-bcrl-no-fovea" is its non-foveal ablation (one full-frame level at 112: 49 tokens);
- "cpu-search": scene and object search on two CPU cores: EfficientNet-Lite0 over the released
  3 crops at 64 px (4 x 4 tokens a level; 112 px costs 3x the table-building time), read by a
  memoryless eye through a "similarity" readout: each token's cosine similarity to the
  target's pooled feature, standardised over the step's tokens, by position, into a 2 x 256
  MLP with the gaze token only (docs/search.md). The comparison an attention eye has to
  discover from reward is its input, so it trains from a lattice feature table at thousands
  of frames per second (recipes/scene_search.py --preset cpu-search);
- "tiny": a random tiny ViT over 2 x 32 crops, width 32: for tests ("tiny-search": with the
  "cpu-search" eye).
"""

from __future__ import annotations

import dataclasses

from eyerl.models.backbones import BackboneConfig
from eyerl.models.fort import FoRT, FoRTConfig, StreamConfig
from eyerl.models.readout import FlatReadoutConfig
from eyerl.models.rope import RoPEConfig
from eyerl.render import PYRAMID_PRESETS, FovealPyramid

_PAPER = FoRTConfig()
_CPU_BCRL = dataclasses.replace(
    _PAPER,
    backbone=BackboneConfig("efficientnet_lite0"),
    pyramid=dataclasses.replace(PYRAMID_PRESETS["release"], resolution=64),
    width=64,
    heads=4,
    rope=RoPEConfig(axes=(4, 6, 6)),
    eye=StreamConfig(depth=1, window=10, readout=FlatReadoutConfig(mode="head")),
    hand=StreamConfig(
        depth=1,
        window=1,
        proprio_dropout=0.5,
        readout=FlatReadoutConfig(mode="head", inputs="world"),
    ),
    chunk=15,
    image_positions=True,
)

PRESETS: dict[str, FoRTConfig] = {
    "paper": _PAPER,
    "release": dataclasses.replace(
        _PAPER,
        backbone=BackboneConfig("dinov3_vits16"),
        pyramid=PYRAMID_PRESETS["release"],
        n_actions=25,
    ),
    "no-fovea": dataclasses.replace(_PAPER, pyramid=PYRAMID_PRESETS["no-fovea"]),
    "cpu-demo": dataclasses.replace(
        _PAPER,
        backbone=BackboneConfig("efficientnet_lite0"),
        pyramid=dataclasses.replace(PYRAMID_PRESETS["release"], resolution=112),
        width=128,
        heads=4,
        eye=dataclasses.replace(_PAPER.eye, depth=2),
        hand=dataclasses.replace(_PAPER.hand, depth=2),
    ),
    "cpu-search": dataclasses.replace(
        _CPU_BCRL,  # its backbone, 3 x 64 px pyramid, width, heads and RoPE
        image_positions=False,
        eye=StreamConfig(
            depth=1,
            window=1,
            readout=FlatReadoutConfig(
                inputs="similarity", hidden=256, standardise=True, base_tokens=("gaze",)
            ),
        ),
        hand=StreamConfig(depth=1, window=1),
        chunk=1,
    ),
    "cpu-bcrl": _CPU_BCRL,
    "cpu-bcrl-no-fovea": dataclasses.replace(
        _CPU_BCRL, pyramid=dataclasses.replace(PYRAMID_PRESETS["no-fovea"], resolution=112)
    ),
    "tiny": dataclasses.replace(
        _PAPER,
        backbone=BackboneConfig("tiny_vit"),
        pyramid=FovealPyramid(levels=2, resolution=32, fovea_px=480.0),
        width=32,
        heads=2,
        rope=RoPEConfig(axes=(4, 6, 6)),
        eye=StreamConfig(depth=2, window=4),
        hand=StreamConfig(depth=1, window=1, proprio_dropout=0.1),
        chunk=6,
    ),
}
PRESETS["tiny-search"] = dataclasses.replace(
    PRESETS["tiny"], eye=PRESETS["cpu-search"].eye, hand=StreamConfig(depth=1, window=1), chunk=1
)


def parameter_counts(model: FoRT | FoRTConfig) -> dict[str, int]:
    """Parameters of each part: "backbone" (frozen), "tokenisers", "eye", "hand", "trainable".

    A config is built with random backbone weights (no checkpoint needed).
    """
    if isinstance(model, FoRTConfig):
        backbone = dataclasses.replace(model.backbone, pretrained=False)
        model = FoRT(dataclasses.replace(model, backbone=backbone))

    def count(params: list) -> int:
        return sum(p.numel() for p in params)

    counts = {
        "backbone": count(list(model.backbone.parameters())),
        "tokenisers": count(model.shared_parameters()),
        "eye": count(model.eye_parameters()),
        "hand": count(model.hand_parameters()),
    }
    counts["trainable"] = counts["tokenisers"] + counts["eye"] + counts["hand"]
    return counts

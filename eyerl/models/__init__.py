"""FoRT, the foveal robot transformer, and its parts.

::

    from eyerl.models import PRESETS, make_eye_operator, make_hand_module
    fort = PRESETS["cpu-demo"].setup()              # FoRT (an nn.Module)
    eye = make_eye_operator(fort)                   # torchrl ActorValueOperator
    collector_policy = eye.get_policy_operator()    # step mode in a collector, sequence mode in PPO
    hand = make_hand_module(fort)                   # "hand_chunk" (..., K, 7) in [-1, 1]

Backbone weights are read from local files only (``EYERL_DINOV2_WEIGHTS``,
``EYERL_DINOV3_WEIGHTS`` or ``BackboneConfig(weights=...)``).
"""

from eyerl.models.attention import (
    FlexMasks,
    FoRTBlock,
    dense_mask,
    masked_attention,
    window_mask_mod,
    window_valid,
)
from eyerl.models.backbones import (
    BACKBONES,
    BackboneConfig,
    BackboneSpec,
    BackboneWeightsError,
    FrozenBackbone,
    resolve_checkpoint,
    token_positions,
)
from eyerl.models.fort import FoRT, FoRTConfig, StepState, Stream, StreamConfig
from eyerl.models.policy import FoRTTrunk, make_eye_operator, make_hand_module
from eyerl.models.presets import PRESETS, parameter_counts
from eyerl.models.rope import RoPEConfig, apply_rope, rope_angles, rope_tables
from eyerl.models.tokens import Tokenisers
from eyerl.models.vit import VisionTransformer, ViTConfig, infer_vit_config, vit_from_state_dict

__all__ = [
    "BACKBONES",
    "PRESETS",
    "BackboneConfig",
    "BackboneSpec",
    "BackboneWeightsError",
    "FlexMasks",
    "FoRT",
    "FoRTBlock",
    "FoRTConfig",
    "FoRTTrunk",
    "FrozenBackbone",
    "RoPEConfig",
    "StepState",
    "Stream",
    "StreamConfig",
    "Tokenisers",
    "ViTConfig",
    "VisionTransformer",
    "apply_rope",
    "dense_mask",
    "infer_vit_config",
    "make_eye_operator",
    "make_hand_module",
    "masked_attention",
    "parameter_counts",
    "resolve_checkpoint",
    "rope_angles",
    "rope_tables",
    "token_positions",
    "vit_from_state_dict",
    "window_mask_mod",
    "window_valid",
]

"""The state-dict layouts (names and shapes) of the official DINOv2 ViT-S/14 and DINOv3
ViT-S/16 checkpoints, written from the published model definitions, not from eyerl's ViT.

DINOv2 (facebookresearch/dinov2, ``vit_small``, ``dinov2_vits14_pretrain.pth``): patch 14,
embed 384, depth 12, 6 heads, MLP ratio 4, LayerScale, a learned position embedding for a
518 x 518 image (37 x 37 patches + the class token), a mask token, no registers.

DINOv3 (facebookresearch/dinov3, ``vit_small``, ``dinov3_vits16_pretrain_lvd1689m``): patch
16, embed 384, depth 12, 6 heads, MLP ratio 4, LayerScale, 4 storage (register) tokens, RoPE
(a buffer of head_dim / 4 periods, no position embedding), and a key-bias mask buffer in every
attention's qkv layer.
"""

from __future__ import annotations

EMBED, DEPTH, MLP = 384, 12, 4 * 384


def _block(i: int, *, key_bias_mask: bool) -> dict[str, tuple[int, ...]]:
    b = f"blocks.{i}."
    layout = {
        b + "norm1.weight": (EMBED,),
        b + "norm1.bias": (EMBED,),
        b + "attn.qkv.weight": (3 * EMBED, EMBED),
        b + "attn.qkv.bias": (3 * EMBED,),
        b + "attn.proj.weight": (EMBED, EMBED),
        b + "attn.proj.bias": (EMBED,),
        b + "ls1.gamma": (EMBED,),
        b + "norm2.weight": (EMBED,),
        b + "norm2.bias": (EMBED,),
        b + "mlp.fc1.weight": (MLP, EMBED),
        b + "mlp.fc1.bias": (MLP,),
        b + "mlp.fc2.weight": (EMBED, MLP),
        b + "mlp.fc2.bias": (EMBED,),
        b + "ls2.gamma": (EMBED,),
    }
    if key_bias_mask:
        layout[b + "attn.qkv.bias_mask"] = (3 * EMBED,)
    return layout


def _blocks(*, key_bias_mask: bool) -> dict[str, tuple[int, ...]]:
    out: dict[str, tuple[int, ...]] = {}
    for i in range(DEPTH):
        out.update(_block(i, key_bias_mask=key_bias_mask))
    return out


DINOV2_VITS14: dict[str, tuple[int, ...]] = {
    "cls_token": (1, 1, EMBED),
    "pos_embed": (1, 37 * 37 + 1, EMBED),
    "mask_token": (1, EMBED),
    "patch_embed.proj.weight": (EMBED, 3, 14, 14),
    "patch_embed.proj.bias": (EMBED,),
    **_blocks(key_bias_mask=False),
    "norm.weight": (EMBED,),
    "norm.bias": (EMBED,),
}

DINOV3_VITS16: dict[str, tuple[int, ...]] = {
    "cls_token": (1, 1, EMBED),
    "storage_tokens": (1, 4, EMBED),
    "mask_token": (1, EMBED),
    "patch_embed.proj.weight": (EMBED, 3, 16, 16),
    "patch_embed.proj.bias": (EMBED,),
    "rope_embed.periods": (EMBED // 6 // 4,),
    **_blocks(key_bias_mask=True),
    "norm.weight": (EMBED,),
    "norm.bias": (EMBED,),
}

"""A plain vision transformer whose parameter names match the official DINOv2 and DINOv3 ones.

So a user's ``dinov2_vits14_pretrain.pth`` or ``dinov3_vits16_pretrain_*.pth`` state dict loads
into it unchanged (:func:`vit_from_state_dict`). Written from the published architecture:

- patch embedding ``patch_embed.proj`` (a stride-p convolution), a class token ``cls_token``,
  register tokens (``register_tokens`` in DINOv2, ``storage_tokens`` in DINOv3) and an unused
  ``mask_token``;
- DINOv2: a learned position embedding ``pos_embed`` (1, 1 + M*M, C) for an M x M grid,
  bicubically resized to other grids (with DINOv2's +0.1 offset on the scale factor);
  DINOv3: 2-D RoPE on the patch tokens' queries and keys (coordinates of patch centres in
  [-1, 1] per axis, periods ``base ** (4 i / head_dim)``), no position embedding;
- pre-norm blocks ``blocks.i.{norm1, attn.qkv, attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2,
  ls2.gamma}`` with LayerScale and a GELU MLP, then a final ``norm``.

Heads are 64 channels wide in both families, which is how the number of heads is inferred
from a checkpoint.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

Family = Literal["dinov2", "dinov3"]

DINO_HEAD_DIM = 64


@dataclass(frozen=True)
class ViTConfig:
    """Architecture of a DINO-style ViT.

    Args:
        family: "dinov2" (learned position embedding) or "dinov3" (2-D RoPE).
        patch_size: patch side p in pixels (14 for DINOv2, 16 for DINOv3).
        width: channels C. depth: blocks. heads: attention heads (C / heads = head dim).
        mlp_hidden: MLP hidden channels (4 C in ViT-S).
        registers: register (storage) tokens after the class token.
        pos_grid: side M of the learned position-embedding grid (DINOv2: 518 / 14 = 37).
        rope_base: DINOv3 RoPE base.
        norm_eps: LayerNorm epsilon (1e-6 DINOv2, 1e-5 DINOv3).
    """

    family: Family = "dinov2"
    patch_size: int = 14
    width: int = 384
    depth: int = 12
    heads: int = 6
    mlp_hidden: int = 1536
    registers: int = 0
    pos_grid: int = 37
    rope_base: float = 100.0
    norm_eps: float = 1e-6

    def __post_init__(self) -> None:
        if self.width % self.heads or (self.width // self.heads) % 4:
            raise ValueError(f"ViTConfig: width / heads must be a multiple of 4, got {self}")

    @property
    def register_key(self) -> str:
        return "register_tokens" if self.family == "dinov2" else "storage_tokens"


class _LayerScale(nn.Module):
    def __init__(self, width: int, init: float = 1e-5):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((width,), init))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class _Mlp(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


def _rotate_half(x: Tensor) -> Tensor:
    a, b = x.chunk(2, dim=-1)
    return torch.cat((-b, a), dim=-1)


class _Attention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: Tensor, rope: tuple[Tensor, Tensor] | None, prefix: int) -> Tensor:
        n, t, c = x.shape
        q, k, v = self.qkv(x).view(n, t, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        if rope is not None:  # DINOv3: rotate the patch tokens only
            cos, sin = rope
            q = torch.cat(
                (q[:, :, :prefix], q[:, :, prefix:] * cos + _rotate_half(q[:, :, prefix:]) * sin), 2
            )
            k = torch.cat(
                (k[:, :, :prefix], k[:, :, prefix:] * cos + _rotate_half(k[:, :, prefix:]) * sin), 2
            )
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(n, t, c))


class _Block(nn.Module):
    def __init__(self, cfg: ViTConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.width, eps=cfg.norm_eps)
        self.attn = _Attention(cfg.width, cfg.heads)
        self.ls1 = _LayerScale(cfg.width)
        self.norm2 = nn.LayerNorm(cfg.width, eps=cfg.norm_eps)
        self.mlp = _Mlp(cfg.width, cfg.mlp_hidden)
        self.ls2 = _LayerScale(cfg.width)

    def forward(self, x: Tensor, rope: tuple[Tensor, Tensor] | None, prefix: int) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), rope, prefix))
        return x + self.ls2(self.mlp(self.norm2(x)))


class _PatchEmbed(nn.Module):
    def __init__(self, patch: int, width: int):
        super().__init__()
        self.proj = nn.Conv2d(3, width, patch, patch)


class _RopePeriods(nn.Module):
    """Holds DINOv3's ``rope_embed.periods`` buffer, so official checkpoints load strictly."""

    periods: Tensor

    def __init__(self, head_dim: int, base: float):
        super().__init__()
        n = head_dim // 4
        self.register_buffer(
            "periods", base ** (2 * torch.arange(n, dtype=torch.float32) / (2 * n))
        )


class VisionTransformer(nn.Module):
    """DINO-style ViT returning its patch tokens as a grid.

    Input: (N, 3, H, W) images normalised with ImageNet mean and std, H and W multiples of the
    patch size. Output: (N, H/p, W/p, C) final-norm patch tokens (class and register tokens
    dropped).
    """

    def __init__(self, config: ViTConfig):
        super().__init__()
        self.config = cfg = config
        self.stride, self.channels = cfg.patch_size, cfg.width
        self.patch_embed = _PatchEmbed(cfg.patch_size, cfg.width)
        self.cls_token = nn.Parameter(torch.randn(1, 1, cfg.width) * 0.02)
        self.mask_token = nn.Parameter(torch.zeros(1, cfg.width))
        if cfg.registers:
            self.register_parameter(
                cfg.register_key, nn.Parameter(torch.randn(1, cfg.registers, cfg.width) * 0.02)
            )
        if cfg.family == "dinov2":
            self.pos_embed = nn.Parameter(torch.randn(1, 1 + cfg.pos_grid**2, cfg.width) * 0.02)
        else:
            self.rope_embed = _RopePeriods(cfg.width // cfg.heads, cfg.rope_base)
        self.blocks = nn.ModuleList(_Block(cfg) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.width, eps=cfg.norm_eps)
        self._pos_cache: dict[tuple, Tensor] = {}

    def _patch_pos(self, gh: int, gw: int) -> Tensor:
        """DINOv2 patch position embedding for a gh x gw grid, (1, gh*gw, C); cached per weights."""
        pe = self.pos_embed
        key = (gh, gw, pe._version, pe.device, pe.dtype)
        if key not in self._pos_cache:
            m = self.config.pos_grid
            grid = pe[:, 1:].detach().reshape(1, m, m, -1).permute(0, 3, 1, 2)
            if (gh, gw) != (m, m):
                scale = ((gh + 0.1) / m, (gw + 0.1) / m)
                grid = F.interpolate(grid.float(), scale_factor=scale, mode="bicubic").to(pe.dtype)
            self._pos_cache = {key: grid.flatten(2).transpose(1, 2)}
        return self._pos_cache[key]

    def _rope(self, gh: int, gw: int, device: torch.device) -> tuple[Tensor, Tensor]:
        periods = self.rope_embed.periods.float()
        ys = (torch.arange(gh, device=device) + 0.5) / gh * 2 - 1
        xs = (torch.arange(gw, device=device) + 0.5) / gw * 2 - 1
        coords = torch.stack(torch.meshgrid(ys, xs, indexing="ij"), -1).reshape(-1, 2)
        angles = (2 * math.pi * coords[:, :, None] / periods).flatten(1).tile(2)
        return angles.cos(), angles.sin()

    def forward(self, x: Float[Tensor, "N 3 H W"]) -> Float[Tensor, "N h w C"]:
        cfg = self.config
        n, _, h, w = x.shape
        gh, gw = h // cfg.patch_size, w // cfg.patch_size
        tokens = self.patch_embed.proj(x).flatten(2).transpose(1, 2)
        cls = self.cls_token.expand(n, -1, -1)
        rope = None
        if cfg.family == "dinov2":
            cls = cls + self.pos_embed[:, :1]
            tokens = tokens + self._patch_pos(gh, gw)
        else:
            cos, sin = self._rope(gh, gw, x.device)
            rope = (cos.to(x.dtype), sin.to(x.dtype))
        prefix = [cls]
        if cfg.registers:
            prefix.append(getattr(self, cfg.register_key).expand(n, -1, -1))
        seq = torch.cat([*prefix, tokens], 1)
        for block in self.blocks:
            seq = block(seq, rope, 1 + cfg.registers)
        return self.norm(seq[:, 1 + cfg.registers :]).reshape(n, gh, gw, cfg.width)


def infer_vit_config(state_dict: dict[str, Tensor]) -> ViTConfig:
    """Read a DINO ViT's architecture off its official state dict (heads: 64 channels each)."""
    proj = state_dict["patch_embed.proj.weight"]
    width, patch = proj.shape[0], proj.shape[-1]
    depth = 1 + max(int(m.group(1)) for k in state_dict if (m := re.match(r"blocks\.(\d+)\.", k)))
    family: Family = "dinov2" if "pos_embed" in state_dict else "dinov3"
    reg_key = "register_tokens" if family == "dinov2" else "storage_tokens"
    registers = state_dict[reg_key].shape[1] if reg_key in state_dict else 0
    pos_grid = math.isqrt(state_dict["pos_embed"].shape[1] - 1) if family == "dinov2" else 0
    return ViTConfig(
        family=family,
        patch_size=patch,
        width=width,
        depth=depth,
        heads=max(1, width // DINO_HEAD_DIM),
        mlp_hidden=state_dict["blocks.0.mlp.fc1.weight"].shape[0],
        registers=registers,
        pos_grid=pos_grid,
        norm_eps=1e-6 if family == "dinov2" else 1e-5,
    )


def vit_from_state_dict(state_dict: dict[str, Tensor]) -> VisionTransformer:
    """A :class:`VisionTransformer` holding an official DINOv2 / DINOv3 state dict.

    DINOv3 masks the key part of its qkv bias (``attn.qkv.bias_mask``); the masked part is
    zeroed here and the mask buffers are dropped. Raises KeyError/RuntimeError on a state dict
    that is not a DINO ViT (callers add the file name).
    """
    sd = dict(state_dict)
    cfg = infer_vit_config(sd)
    for key in [k for k in sd if k.endswith("attn.qkv.bias_mask")]:
        del sd[key]
        bias = sd[key.replace("bias_mask", "bias")].clone()
        bias[cfg.width : 2 * cfg.width] = 0
        sd[key.replace("bias_mask", "bias")] = bias
    model = VisionTransformer(cfg)
    model.load_state_dict(sd, strict=True)
    return model

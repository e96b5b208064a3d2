"""FoRT's masked attention: non-image tokens read the current images and a window of the past.

Layout of one query row (one env at one step, "bt" for batch x time): the M non-image tokens of
that step are the queries; the keys and values are the N image tokens of the same step followed
by the non-image tokens of the last W steps, slot W - 1 being the current step::

    keys = [ image_0 .. image_{N-1} | step t-W+1 (M tokens) | ... | step t (M tokens) ]

So by construction image tokens never attend (they are never queries) and are never updated,
and no step sees another step's images. The mask adds the one data-dependent rule: a window slot
is visible only if that step exists and lies in the same episode (``valid`` (bt, W)). The same
mask function drives both paths: a FlexAttention block mask (CUDA) and a dense boolean mask
(True = attend) for ``F.scaled_dot_product_attention`` (CPU, and anywhere flex has no backward).

The rules hold per block: the window's non-image tokens are the block's inputs at earlier steps,
which earlier blocks have already mixed with those steps' images. So a stream's memory reaches
depth x (W - 1) steps back, through non-image tokens only, never by reading a past image.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Literal

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float
from torch import Tensor, nn
from torch.nn.attention.flex_attention import BlockMask, flex_attention

from eyerl.models.rope import apply_rope

Backend = Literal["auto", "sdpa", "flex"]
MaskMod = Callable[[Tensor, Tensor, Tensor, Tensor], Tensor]

FLEX_BLOCK = 128


def window_valid(is_init: Bool[Tensor, "B T"], window: int) -> Bool[Tensor, "B T W"]:
    """Sequence mode: slot w of step t (step s = t - W + 1 + w) is visible iff s >= 0 and no
    episode starts in (s, t]. A sequence is taken to start an episode at t = 0."""
    t = is_init.shape[1]
    steps = torch.arange(t, device=is_init.device)
    starts = torch.where(is_init, steps, torch.zeros_like(steps)).cummax(dim=1).values  # (B, T)
    source = steps[:, None] - (window - 1) + torch.arange(window, device=is_init.device)  # (T, W)
    return source[None] >= starts[..., None]


def window_mask_mod(n_image: int, m: int, valid: Bool[Tensor, "BT W"]) -> MaskMod:
    """The attention rule as a FlexAttention ``mask_mod(b, h, q_idx, kv_idx) -> bool``: image keys
    always, window slot ``(kv - N) // M`` where ``valid[b, slot]``. Written with tensor ops only, so
    it also evaluates on broadcast index grids (:func:`dense_mask`)."""

    def mask_mod(b: Tensor, h: Tensor, q_idx: Tensor, kv_idx: Tensor) -> Tensor:
        slot = torch.clamp((kv_idx - n_image) // m, min=0)
        return (kv_idx < n_image) | valid[b, slot]

    return mask_mod


def dense_mask(mask_mod: MaskMod, bt: int, m: int, kv: int, device: torch.device) -> Tensor:
    """(bt, 1, m, kv) bool: ``mask_mod`` evaluated on broadcast index grids (True = attend)."""
    b = torch.arange(bt, device=device).view(bt, 1, 1, 1)
    q = torch.arange(m, device=device).view(1, 1, m, 1)
    kvi = torch.arange(kv, device=device).view(1, 1, 1, kv)
    return mask_mod(b, torch.zeros_like(b), q, kvi).expand(bt, 1, m, kv)


def _bucket(n: int) -> int:
    """Capacity bucket: the next power of two (so a buffer is rebuilt O(log n) times)."""
    return 1 << max(0, n - 1).bit_length()


class FlexMasks:
    """Block masks cached per (M, KV, W, device), their ``valid`` buffer bucketed by rows.

    The block structure is fixed (image-only key blocks are full, blocks touching the window are
    partial so the mask function runs there); each call only copies ``valid`` into the buffer
    the cached mask function reads, so no block mask is rebuilt per step.
    """

    def __init__(self) -> None:
        self._cache: dict[tuple, tuple[BlockMask, Tensor]] = {}

    def __call__(self, valid: Bool[Tensor, "BT W"], n_image: int, m: int) -> BlockMask:
        bt, w = valid.shape
        kv = n_image + w * m
        key = (m, kv, w, valid.device)
        entry = self._cache.get(key)
        if entry is None or entry[1].shape[0] < bt:
            buffer = torch.ones(_bucket(bt), w, dtype=torch.bool, device=valid.device)
            n_blocks = -(-kv // FLEX_BLOCK)
            n_full = n_image // FLEX_BLOCK
            # Each row lists its blocks first, padded to all n_blocks columns (the API's layout).
            idx = torch.arange(n_blocks, dtype=torch.int32, device=valid.device)
            full = torch.cat((idx[:n_full], idx[n_full:])).view(1, 1, 1, -1)
            part = torch.cat((idx[n_full:], idx[:n_full])).view(1, 1, 1, -1)
            one = torch.ones(1, 1, 1, dtype=torch.int32, device=valid.device)
            block = BlockMask.from_kv_blocks(
                one * (n_blocks - n_full),
                part.contiguous(),
                one * n_full if n_full else None,
                full.contiguous() if n_full else None,
                BLOCK_SIZE=FLEX_BLOCK,
                mask_mod=window_mask_mod(n_image, m, buffer),
                seq_lengths=(m, kv),
            )
            entry = self._cache[key] = (block, buffer)
        entry[1][:bt].copy_(valid)
        return entry[0]


_compiled_flex: Callable[..., Tensor] | None = None


def _flex(q: Tensor, k: Tensor, v: Tensor, block_mask: BlockMask) -> Tensor:
    global _compiled_flex
    if not q.is_cuda:  # the eager reference path (forward only on CPU); unfused on purpose
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="flex_attention called without torch.compile")
            return flex_attention(q, k, v, block_mask=block_mask)
    if _compiled_flex is None:
        _compiled_flex = torch.compile(flex_attention)
    return _compiled_flex(q, k, v, block_mask=block_mask)


def masked_attention(
    q: Float[Tensor, "BT H M Dh"],
    k: Float[Tensor, "BT H KV Dh"],
    v: Float[Tensor, "BT H KV Dh"],
    valid: Bool[Tensor, "BT W"],
    n_image: int,
    *,
    backend: Backend = "auto",
    flex_masks: FlexMasks | None = None,
) -> Float[Tensor, "BT H M Dh"]:
    """Attention of M non-image queries over [N image keys | W window slots of M keys]."""
    m = q.shape[2]
    use_flex = backend == "flex" or (backend == "auto" and q.is_cuda)
    if use_flex:
        block_mask = (flex_masks or FlexMasks())(valid, n_image, m)
        return _flex(q, k, v, block_mask)
    mask = dense_mask(window_mask_mod(n_image, m, valid), q.shape[0], m, k.shape[2], q.device)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


class FoRTBlock(nn.Module):
    """One pre-norm transformer block updating the current step's non-image tokens only.

    Image tokens enter every block unchanged (read-only keys/values through this block's own
    projections); the window's non-image tokens are this block's inputs at the earlier steps.
    """

    def __init__(self, width: int, heads: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width)
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(width, 2 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        hidden = int(width * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width))

    def _kv(self, x: Tensor, cos: Tensor, sin: Tensor) -> tuple[Tensor, Tensor]:
        """(..., n, D) tokens -> rotated keys and values, each (..., n, H, Dh)."""
        k, v = self.kv(self.norm1(x)).unflatten(-1, (2, self.heads, -1)).unbind(-3)
        return apply_rope(k, cos, sin), v

    def forward(
        self,
        window: Float[Tensor, "BT W M D"],
        images: Float[Tensor, "BT N D"],
        rope: dict[str, tuple[Tensor, Tensor]],
        valid: Bool[Tensor, "BT W"],
        *,
        backend: Backend = "auto",
        flex_masks: FlexMasks | None = None,
    ) -> Float[Tensor, "BT M D"]:
        """Args:
        window: this block's input non-image tokens of the last W steps (slot W-1 = now).
        images: the current step's image tokens.
        rope: (cos, sin) tables: "image" (N, P), "window" (W*M, P), "query" (M, P).
        valid: which window slots may be seen.
        """
        bt, w, m, d = window.shape
        x = window[:, -1]
        q = apply_rope(self.q(self.norm1(x)).unflatten(-1, (self.heads, -1)), *rope["query"])
        k_img, v_img = self._kv(images, *rope["image"])
        k_win, v_win = self._kv(window.reshape(bt, w * m, d), *rope["window"])
        k = torch.cat((k_img, k_win), 1).transpose(1, 2)
        v = torch.cat((v_img, v_win), 1).transpose(1, 2)
        out = masked_attention(
            q.transpose(1, 2), k, v, valid, images.shape[1], backend=backend, flex_masks=flex_masks
        )
        x = x + self.proj(out.transpose(1, 2).reshape(bt, m, d))
        return x + self.mlp(self.norm2(x))

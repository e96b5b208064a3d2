"""Input tokenisers shared by the eye and the hand (one set of projections for shared inputs).

- image: LayerNorm + linear projection of each backbone token, plus a learned level embedding
  and, optionally, a learned embedding of the token's place in its level (so attention can read
  *where* something is, not only weigh by it);
- gaze: an MLP of the (3,) unit gaze direction;
- proprio: an MLP of the (7,) normalised joints; in training a stream may drop it (replaced by
  a learned "dropped" embedding) with some probability per step;
- target: the backbone tokens of the target view, mean-pooled, LayerNorm + linear; all zeros
  when there is no target view.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor, nn


def _mlp(n_in: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, width), nn.GELU(), nn.Linear(width, width))


class Tokenisers(nn.Module):
    """Args:
    channels: backbone feature channels C. width: model width D. levels: pyramid levels L.
    joints: proprio size (6 arm joints + gripper).
    positions: tokens per level G2 for a learned per-position image embedding (zeros at
        initialisation); 0 for none.
    """

    def __init__(self, channels: int, width: int, levels: int, joints: int = 7, positions: int = 0):
        super().__init__()
        self.image_norm = nn.LayerNorm(channels)
        self.image_proj = nn.Linear(channels, width)
        self.level_embed = nn.Parameter(torch.randn(levels, width) * 0.02)
        self.position_embed = (
            nn.Parameter(torch.zeros(levels, positions, width)) if positions > 0 else None
        )
        self.gaze = _mlp(3, width)
        self.proprio = _mlp(joints, width)
        self.proprio_dropped = nn.Parameter(torch.zeros(width))
        self.target_norm = nn.LayerNorm(channels)
        self.target_proj = nn.Linear(channels, width)

    def image(self, features: Float[Tensor, "*B L G2 C"]) -> Float[Tensor, "*B N D"]:
        """Image tokens, N = L * G2, levels in order (fovea first)."""
        x = self.image_proj(self.image_norm(features)) + self.level_embed[:, None]
        if self.position_embed is not None:
            x = x + self.position_embed
        return x.flatten(-3, -2)

    def gaze_token(self, gaze: Float[Tensor, "*B 3"]) -> Float[Tensor, "*B D"]:
        return self.gaze(gaze)

    def proprio_token(
        self, proprio: Float[Tensor, "*B J"], drop: float = 0.0
    ) -> Float[Tensor, "*B D"]:
        """Proprio token; in training mode each one is dropped with probability ``drop``."""
        x = self.proprio(proprio)
        if self.training and drop > 0:
            dropped = torch.rand(x.shape[:-1], device=x.device) < drop
            x = torch.where(dropped[..., None], self.proprio_dropped.to(x.dtype), x)
        return x

    def target_token(
        self, pooled: Float[Tensor, "*B C"] | None, like: Tensor
    ) -> Float[Tensor, "*B D"]:
        """Target token from pooled target-view features; zeros shaped like ``like`` (…, D) when
        there is no target."""
        if pooled is None:
            return torch.zeros_like(like)
        return self.target_proj(self.target_norm(pooled))

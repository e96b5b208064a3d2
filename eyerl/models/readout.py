"""A flat readout of one step's image features: an optional, non-paper input path of a FoRT stream.

Small attention streams (one block at width 64, as in the ``cpu-bcrl`` preset) did not learn to
read *where* the target lies in the image tokens: trained by behaviour cloning, the hand's error
after a target jump stayed at the blind level, with or without learned position embeddings.
Yet the frozen features carry the target: a plain MLP over the flattened tokens of a step reads
it. :class:`FlatReadout` is that MLP, as a switch of :class:`eyerl.models.fort.StreamConfig`
(off by default, so the paper's model is unchanged).

Per step, with L levels of G2 = G * G backbone tokens of C channels and model width D:

1. each token (C,) of the chosen levels is standardised over its channels (a LayerNorm without
   affine parameters: the frozen backbone's scale drops out, nothing to learn);
2. one shared ``Linear(C, token_dim)`` projects every token; the projections are flattened in
   (level, position) order, so every token keeps its own input slots and the MLP sees *where*
   each feature is without any position embedding: (levels * G2 * token_dim,);
3. that is concatenated with the stream's non-image tokens of the step (gaze, proprio and
   target tokens, 3 * D, from the shared tokenisers; the proprio token is the one the stream's
   proprio dropout acts on) and mapped by an MLP ``[Linear, GELU] x depth, Linear`` to (D,).

How the stream uses the (D,) vector is :attr:`FlatReadoutConfig.mode`:

- ``"head"``: it *is* the stream's output (the transformer blocks are skipped): the eye's
  hidden state (logits and value heads read it), or the hand's chunk through a
  ``Linear(D, K * J)`` and tanh. Memoryless: the step's own inputs only.
- ``"token"``: it joins the stream's non-image tokens as one more token (after gaze, proprio,
  target, before any queries), so the stream's attention reads it and, for the eye, keeps it in
  its window of past steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from jaxtyping import Float
from torch import Tensor, nn

ReadoutMode = Literal["head", "token"]


@dataclass(frozen=True)
class FlatReadoutConfig:
    """Args:
    mode: "head" (the readout replaces the stream's transformer output) or "token" (the
        readout is one more non-image token of the stream); see the module docstring.
    levels: pyramid levels read (indices, fovea 0 first); None reads all.
    token_dim: per-token projection size P (each token keeps its own P input slots).
    hidden: MLP hidden width H.
    depth: MLP hidden layers (>= 1).
    """

    mode: ReadoutMode = "head"
    levels: tuple[int, ...] | None = None
    token_dim: int = 8
    hidden: int = 256
    depth: int = 2

    def __post_init__(self) -> None:
        if self.mode not in ("head", "token"):
            raise ValueError(
                f"FlatReadoutConfig: mode must be 'head' or 'token', got {self.mode!r}"
            )
        if self.token_dim < 1 or self.hidden < 1 or self.depth < 1:
            raise ValueError(f"FlatReadoutConfig: token_dim, hidden, depth must be >= 1: {self}")
        if self.levels is not None and (not self.levels or min(self.levels) < 0):
            raise ValueError(f"FlatReadoutConfig: levels must be non-empty indices >= 0: {self}")


class FlatReadout(nn.Module):
    """The readout MLP of :class:`FlatReadoutConfig`.

    Args:
        config: the readout's settings.
        channels: backbone channels C. tokens: tokens per level G2. levels: pyramid levels L.
        width: model width D (of the stream's tokens and of the output). base_tokens: the
            stream's non-image tokens per step the readout also reads (3: gaze, proprio, target).
    """

    def __init__(
        self,
        config: FlatReadoutConfig,
        channels: int,
        tokens: int,
        levels: int,
        width: int,
        base_tokens: int = 3,
    ):
        super().__init__()
        self.config = config
        chosen = tuple(range(levels)) if config.levels is None else config.levels
        if max(chosen) >= levels:
            raise ValueError(
                f"FlatReadout: levels {chosen} out of range for a {levels}-level pyramid"
            )
        self.levels: Tensor
        self.register_buffer("levels", torch.tensor(chosen, dtype=torch.long), persistent=False)
        self.norm = nn.LayerNorm(channels, elementwise_affine=False)
        self.proj = nn.Linear(channels, config.token_dim)
        n_in = len(chosen) * tokens * config.token_dim + base_tokens * width
        layers: list[nn.Module] = []
        for _ in range(config.depth):
            layers += [nn.Linear(n_in, config.hidden), nn.GELU()]
            n_in = config.hidden
        layers.append(nn.Linear(n_in, width))
        self.mlp = nn.Sequential(*layers)

    def forward(
        self, features: Float[Tensor, "n L G2 C"], base: Float[Tensor, "n M D"]
    ) -> Float[Tensor, "n D"]:
        """``features`` the step's raw backbone tokens, ``base`` its M non-image tokens."""
        x = self.proj(self.norm(features.index_select(1, self.levels)))  # (n, L', G2, P)
        return self.mlp(torch.cat((x.flatten(1), base.flatten(1)), -1))

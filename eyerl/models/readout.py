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
2. one shared ``Linear(C, token_dim)`` projects every token. What the MLP reads of them is
   :attr:`FlatReadoutConfig.inputs`:

   - ``"slots"``: the projections flattened in (level, position) order, so every token keeps
     its own input slots and the MLP sees *where in the image* each feature is without any
     position embedding: (levels * G2 * token_dim,);
   - ``"world"``: per level, ``heads`` softmax poolings over the tokens, each giving the world
     direction it attends to (the token rays turned by the gaze), the attended projection and
     its score's log-sum-exp: (levels * heads * (3 + token_dim + 1),). Where a thing is in the
     world then reads the same from every gaze that sees it;
   - ``"similarity"``: the target-vs-view comparison made explicit, for search: per level and
     token, the cosine similarity s between the step's pooled target feature (C,) and the raw
     token (C,), and s minus the level's maximum, laid out by token position:
     (levels * G2 * 2,). Parameter-free, so the MLP starts from *where the view looks like the
     target*, which an attention eye otherwise has to discover from reward alone (steps 1-2 do
     not apply);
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

import math
from dataclasses import dataclass
from typing import Literal

import torch
from jaxtyping import Float
from torch import Tensor, nn

from eyerl.render.geometry import R_world_camera, direction_to_angles

ReadoutMode = Literal["head", "token"]
ReadoutInputs = Literal["slots", "world", "similarity"]


@dataclass(frozen=True)
class FlatReadoutConfig:
    """Args:
    mode: "head" (the readout replaces the stream's transformer output) or "token" (the
        readout is one more non-image token of the stream); see the module docstring.
    levels: pyramid levels read (indices, fovea 0 first); None reads all.
    token_dim: per-token projection size P (each token keeps its own P input slots).
    hidden: MLP hidden width H.
    depth: MLP hidden layers (>= 1).
    inputs: how the step's tokens reach the MLP: "slots" (each token in its own input slots,
        so *where in the image* is explicit), "world" (``heads`` attention poolings per level,
        each giving the world direction it attends to; see :class:`FlatReadout`) or
        "similarity" (each token's cosine similarity to the target, and minus its level's
        maximum; needs a target).
    heads: attention poolings per level with ``inputs="world"``.
    standardise: with ``inputs="similarity"``, standardise each step's similarities over all
        its tokens (zero mean, unit std, then the gap to each level's best): cosines of one
        backbone's tokens spread by ~0.1 around a scene-dependent level, so raw they reach the
        MLP at a tenth of the scale of its other inputs and shift from scene to scene.
    base_tokens: which of the stream's non-image tokens ("gaze", "proprio", "target") the MLP
        reads besides the image features (a search eye may read the comparison and the gaze
        only).
    windows: with ``inputs="similarity"``, window sizes w (2 <= w <= G): each level's tokens
        are also averaged over every w x w window of the G x G grid (stride 1) and each
        average compared to the target the same way. The pooled target covers the whole
        target view (40 degrees in scene search), a token of the wide levels a fraction of
        that; windows compare regions of the target's own size (w = G: the whole level).
    """

    mode: ReadoutMode = "head"
    levels: tuple[int, ...] | None = None
    token_dim: int = 8
    hidden: int = 256
    depth: int = 2
    inputs: ReadoutInputs = "slots"
    heads: int = 4
    standardise: bool = False
    base_tokens: tuple[str, ...] = ("gaze", "proprio", "target")
    windows: tuple[int, ...] = ()

    @property
    def needs_target(self) -> bool:
        """Whether the readout compares the step's tokens with the target (a "similarity"
        readout), so that its stream cannot run without being shown one."""
        return self.inputs == "similarity"

    def __post_init__(self) -> None:
        if self.mode not in ("head", "token"):
            raise ValueError(
                f"FlatReadoutConfig: mode must be 'head' or 'token', got {self.mode!r}"
            )
        if self.inputs not in ("slots", "world", "similarity"):
            raise ValueError(
                f"FlatReadoutConfig: inputs must be 'slots', 'world' or 'similarity', got "
                f"{self.inputs!r}"
            )
        if min(self.token_dim, self.hidden, self.depth, self.heads) < 1:
            raise ValueError(
                f"FlatReadoutConfig: token_dim, hidden, depth, heads must be >= 1: {self}"
            )
        if not set(self.base_tokens) <= {"gaze", "proprio", "target"}:
            raise ValueError(
                f"FlatReadoutConfig: base_tokens must be among 'gaze', 'proprio', 'target': "
                f"{self.base_tokens}"
            )
        if self.windows and (self.inputs != "similarity" or min(self.windows) < 2):
            raise ValueError(
                f"FlatReadoutConfig: windows need inputs='similarity' and sizes >= 2: {self}"
            )
        if self.levels is not None and (not self.levels or min(self.levels) < 0):
            raise ValueError(f"FlatReadoutConfig: levels must be non-empty indices >= 0: {self}")


class FlatReadout(nn.Module):
    """The readout MLP of :class:`FlatReadoutConfig`.

    With ``inputs="slots"`` the MLP reads every projected token in its own slots: it sees where
    in the *image* a feature is, so what it learns about a place in the world holds for one
    gaze only. With ``inputs="world"`` each of ``heads`` scores per level is a softmax over the
    level's tokens, and the MLP reads, per level and head, the world direction the head attends
    to (the attention-weighted token rays, rotated by the gaze), the attended projected
    feature, and the log-sum-exp of the scores (how strongly the head found what it scores):
    ``levels * heads * (3 + token_dim + 1)`` numbers. A target seen from any gaze then reaches
    the MLP as the same direction, so a hand learns where it is from every view that shows it
    (the role of the paper's world-frame token positions), not from one gaze at a time.

    Args:
        config: the readout's settings.
        channels: backbone channels C. tokens: tokens per level G2. levels: pyramid levels L.
        width: model width D (of the stream's tokens and of the output). base_names: the
            stream's non-image tokens per step, in order (``config.base_tokens`` picks the
            ones the MLP reads).
        token_rays: (L, G2, 3) unit camera-frame (OpenCV) ray of every token centre; needed by
            ``inputs="world"``.
    """

    def __init__(
        self,
        config: FlatReadoutConfig,
        channels: int,
        tokens: int,
        levels: int,
        width: int,
        base_names: tuple[str, ...] = ("gaze", "proprio", "target"),
        token_rays: Tensor | None = None,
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
        self.similarity = config.inputs == "similarity"
        # No projection when comparing: an unused parameter would break DDP's gradient hooks.
        self.proj = None if self.similarity else nn.Linear(channels, config.token_dim)
        self.world = config.inputs == "world"
        if self.similarity:
            grid = math.isqrt(tokens)
            if grid * grid != tokens or (config.windows and max(config.windows) > grid):
                raise ValueError(
                    f"FlatReadout: windows {config.windows} need a square grid of at least "
                    f"the largest window; got {tokens} tokens"
                )
            cells = tokens + sum((grid - w + 1) ** 2 for w in config.windows)
            n_img = len(chosen) * cells * 2
        elif self.world:
            if token_rays is None or tuple(token_rays.shape) != (levels, tokens, 3):
                raise ValueError(
                    f"FlatReadout: inputs='world' needs token_rays of shape ({levels}, {tokens}, 3)"
                )
            self.rays: Tensor
            self.register_buffer("rays", token_rays[list(chosen)].float(), persistent=False)
            self.score = nn.Linear(config.token_dim, config.heads)
            n_img = len(chosen) * config.heads * (3 + config.token_dim + 1)
        else:
            n_img = len(chosen) * tokens * config.token_dim
        self.base_index: Tensor
        picked = [base_names.index(name) for name in config.base_tokens]
        self.register_buffer("base_index", torch.tensor(picked, dtype=torch.long), persistent=False)
        n_in = n_img + len(picked) * width
        layers: list[nn.Module] = []
        for _ in range(config.depth):
            layers += [nn.Linear(n_in, config.hidden), nn.GELU()]
            n_in = config.hidden
        layers.append(nn.Linear(n_in, width))
        self.mlp = nn.Sequential(*layers)

    @property
    def precomputable(self) -> bool:
        """True when the MLP's image inputs have no parameters (``inputs="similarity"``): they
        can then be computed once per collected batch (:meth:`image_inputs`) and passed to
        every later forward, instead of looking features up and comparing them again."""
        return self.similarity

    def image_inputs(
        self, features: Float[Tensor, "n L G2 C"], target: Float[Tensor, "n C"] | None
    ) -> Float[Tensor, "n K"]:
        """The parameter-free image inputs of a ``precomputable`` readout: the similarities
        of the chosen levels, flattened (K = levels * G2 * 2)."""
        if not self.similarity:
            raise ValueError("FlatReadout: only inputs='similarity' has parameter-free inputs")
        if target is None:
            raise ValueError("FlatReadout: inputs='similarity' needs a target (target_view)")
        chosen = features.index_select(1, self.levels)
        std = self.config.standardise
        parts = [target_similarity(chosen, target, standardise=std).flatten(1)]
        for w in self.config.windows:
            parts.append(
                target_similarity(window_means(chosen, w), target, standardise=std).flatten(1)
            )
        return torch.cat(parts, -1) if len(parts) > 1 else parts[0]

    def forward(
        self,
        features: Float[Tensor, "n L G2 C"] | None,
        base: Float[Tensor, "n M D"],
        gaze: Float[Tensor, "n 3"] | None = None,
        target: Float[Tensor, "n C"] | None = None,
        image_inputs: Float[Tensor, "n K"] | None = None,
    ) -> Float[Tensor, "n D"]:
        """``features`` the step's raw backbone tokens, ``base`` its M non-image tokens,
        ``gaze`` its unit world gaze direction (needed by ``inputs="world"``), ``target`` its
        pooled target feature (needed by ``inputs="similarity"``); ``image_inputs`` the output
        of :meth:`image_inputs` where already computed (``features`` is then not read)."""
        if self.similarity:
            if image_inputs is None:
                if features is None:
                    raise ValueError("FlatReadout: needs features or precomputed image_inputs")
                image_inputs = self.image_inputs(features, target)
            return self.mlp(torch.cat((image_inputs, self._base(base)), -1))
        if features is None:
            raise ValueError(f"FlatReadout: inputs={self.config.inputs!r} needs the features")
        chosen = features.index_select(1, self.levels)
        assert self.proj is not None
        x = self.proj(self.norm(chosen))  # (n, L', G2, P)
        if self.world:
            if gaze is None:
                raise ValueError("FlatReadout: inputs='world' needs the gaze direction")
            x = self._pool(x, gaze.reshape(-1, 3))
        return self.mlp(torch.cat((x.flatten(1), self._base(base)), -1))

    def _base(self, base: Float[Tensor, "n M D"]) -> Float[Tensor, "n K"]:
        """The picked non-image tokens, flattened."""
        return base.index_select(1, self.base_index).flatten(1)

    def _pool(self, x: Float[Tensor, "n L G2 P"], gaze: Float[Tensor, "n 3"]) -> Tensor:
        """(n, L', heads, 3 + P + 1): attended world direction, feature and score strength."""
        az, el = direction_to_angles(gaze.float())
        R = R_world_camera(az, el)  # (n, 3, 3)
        rays = torch.einsum("nij,lgj->nlgi", R, self.rays)  # (n, L', G2, 3) world frame
        scores = self.score(x)  # (n, L', G2, H)
        attn = scores.softmax(2)
        where = torch.einsum("nlgh,nlgi->nlhi", attn, rays)
        what = torch.einsum("nlgh,nlgp->nlhp", attn, x)
        strength = scores.logsumexp(2).unsqueeze(-1)  # (n, L', H, 1)
        return torch.cat((where, what, strength), -1)


def window_means(features: Float[Tensor, "n L G2 C"], w: int) -> Float[Tensor, "n L W2 C"]:
    """Each level's G x G tokens averaged over every w x w window, stride 1, row-major:
    W2 = (G - w + 1) ** 2 windows."""
    n, lv, g2, c = features.shape
    g = math.isqrt(g2)
    x = features.reshape(n * lv, g, g, c).permute(0, 3, 1, 2)
    x = nn.functional.avg_pool2d(x, w, stride=1)
    return x.flatten(2).transpose(1, 2).reshape(n, lv, -1, c)


def target_similarity(
    features: Float[Tensor, "n L G2 C"], target: Float[Tensor, "n C"], standardise: bool = False
) -> Float[Tensor, "n L G2 2"]:
    """Per token, the cosine similarity s to the target feature, and s minus its level's max
    (``standardise``: s standardised over the step's L * G2 tokens first)."""
    f = nn.functional.normalize(features, dim=-1)
    t = nn.functional.normalize(target.to(f.dtype), dim=-1)
    sim = torch.einsum("nlgc,nc->nlg", f, t)
    if standardise:
        flat = sim.flatten(1)
        mean, std = flat.mean(1), flat.std(1)
        sim = (sim - mean[:, None, None]) / (std[:, None, None] + 1e-6)
    return torch.stack((sim, sim - sim.amax(-1, keepdim=True)), -1)

"""FoRT, the foveal robot transformer: a frozen backbone, shared tokenisers, an eye and a hand.

Per env step the backbone turns the L pyramid crops into N = L * G * G image tokens placed at
their eye-image pixels; each stream (eye, hand) is a small transformer over its own non-image
tokens ``[gaze, proprio, target, queries...]`` that read those image tokens (see
:mod:`eyerl.models.attention`). The eye has one readout query -> categorical logits over the
eye actions and a value; the hand has K queries sharing one embedding, placed at the future
times t .. t+K-1 -> a (K, J) chunk in [-1, 1].

Optionally (``StreamConfig.readout``, off in the paper's presets) a stream also reads the step's
raw backbone tokens through a flat MLP (:mod:`eyerl.models.readout`): as one more non-image
token ("token"), or in place of its transformer ("head": the eye's hidden state, or the hand's
chunk through ``Linear(D, K * J)``).

Two modes, one set of weights:

- :meth:`FoRT.sequence`: a (B, T) batch of whole or partial episodes (training); a window never
  crosses an ``is_init`` step, and t = 0 starts an episode.
- :meth:`FoRT.step`: one env step of a (B,) batch with a :class:`StepState` holding each eye
  layer's inputs of the last W - 1 steps (collection, deployment); rows with ``is_init`` reset.

Both give the same outputs (tested to 1e-5 in fp32). Observation keys read: "pyramid"
(..., L, 3, R, R) in [0, 1] or precomputed "pyramid_features" (..., L, G*G, C); "gaze" (..., 3);
"proprio" (..., 7); optional "target_view" (..., 3, R, R) or its precomputed pooled
"target_features" (..., C), and "is_init" (..., 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from jaxtyping import Float
from tensordict import TensorDictBase
from torch import Tensor, nn

from eyerl.models.attention import Backend, FlexMasks, FoRTBlock, window_valid
from eyerl.models.backbones import BackboneConfig, token_positions, token_rays
from eyerl.models.readout import FlatReadout, FlatReadoutConfig
from eyerl.models.rope import RoPEConfig, rope_tables
from eyerl.models.tokens import Tokenisers
from eyerl.render import PYRAMID_PRESETS, FovealPyramid

#: Non-image tokens every stream starts with, before its queries.
BASE_TOKENS = ("gaze", "proprio", "target")

FeatureFn = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class StreamConfig:
    """Args:
    depth: transformer blocks.
    window: steps of non-image history each step attends to, the current one included.
    proprio_dropout: probability of dropping the proprio token per step in training.
    readout: an optional flat readout of the step's image features
        (:class:`eyerl.models.readout.FlatReadoutConfig`; None in the paper's model): mode
        "head" makes its (D,) output the stream's output (eye: the hidden state the logits and
        value read; hand: a ``Linear(D, K * J)`` + tanh gives the (K, J) chunk), skipping the
        transformer blocks; mode "token" adds it as one more non-image token per step.
    """

    depth: int = 3
    window: int = 10
    proprio_dropout: float = 0.0
    readout: FlatReadoutConfig | None = None

    def __post_init__(self) -> None:
        if self.depth < 1 or self.window < 1 or not 0 <= self.proprio_dropout < 1:
            raise ValueError(
                f"StreamConfig: need depth, window >= 1 and dropout in [0, 1), got {self}"
            )


@dataclass(frozen=True)
class FoRTConfig:
    """The whole model. Presets live in :mod:`eyerl.models.presets`.

    Args:
        backbone: the frozen image backbone.
        pyramid: the env's foveal pyramid (token positions come from its crop sizes).
        width, heads, mlp_ratio: transformer size (width / heads must equal rope.head_dim).
        rope: the (t, x, y) rotary embedding.
        eye: the eye stream (its proprio dropout stays 0 by default so PPO's recomputed
            log-probs match the collected ones). hand: the hand stream (window 1, dropout 0.1).
        n_actions: size of the env's eye action set (9 paper, 25 release).
        chunk: hand action-chunk length K. joints: J (6 arm joints + gripper).
        attention: "auto" (FlexAttention on CUDA, SDPA elsewhere), "sdpa" or "flex".
        image_positions: add a learned embedding of each image token's place in its level to
            the token (off in the paper's model, which has RoPE only).
    """

    backbone: BackboneConfig = BackboneConfig("dinov2_vits14")
    pyramid: FovealPyramid = PYRAMID_PRESETS["paper"]
    width: int = 384
    heads: int = 12
    mlp_ratio: float = 4.0
    rope: RoPEConfig = RoPEConfig()
    eye: StreamConfig = StreamConfig(depth=3, window=10)
    hand: StreamConfig = StreamConfig(depth=3, window=1, proprio_dropout=0.1)
    n_actions: int = 9
    chunk: int = 30
    joints: int = 7
    attention: Backend = "auto"
    image_positions: bool = False

    def __post_init__(self) -> None:
        if self.width % self.heads or self.width // self.heads != self.rope.head_dim:
            raise ValueError(
                f"FoRTConfig: width / heads = {self.width}/{self.heads} must equal the RoPE head dim "
                f"{self.rope.head_dim} (axes {self.rope.axes})"
            )
        if self.n_actions < 1 or self.chunk < 1:
            raise ValueError(f"FoRTConfig: n_actions and chunk must be >= 1, got {self}")

    def setup(self) -> FoRT:
        return FoRT(self)


def readout_inputs_key(stream: str) -> str:
    """The tensordict key of a stream's precomputed readout inputs (:meth:`FoRT.readout_inputs`)."""
    return f"{stream}_readout_inputs"


class Stream(nn.Module):
    """One transformer over M = n_base + Q non-image tokens per step, reading the step's image
    tokens; n_base = 3 (gaze, proprio, target), plus 1 with a "token" readout.

    Args:
        image_pos, centre_pos: (N, 2) image-token and (2,) image-centre positions, in RoPE units.
        query_times: time offset (steps) of each of the Q queries.
        channels, tokens: backbone channels C and tokens per level G2 (for a readout).
    """

    def __init__(
        self,
        cfg: FoRTConfig,
        stream: StreamConfig,
        image_pos: Tensor,
        centre_pos: Tensor,
        query_times: list[int],
        channels: int = 0,
        tokens: int = 0,
        token_rays: Tensor | None = None,
    ):
        super().__init__()
        self.window, self.n_queries = stream.window, len(query_times)
        ro = stream.readout
        self.readout_mode = None if ro is None else ro.mode
        self.readout = (
            None
            if ro is None
            else FlatReadout(
                ro, channels, tokens, cfg.pyramid.levels, cfg.width, BASE_TOKENS, token_rays
            )
        )
        self.n_base = len(BASE_TOKENS) + (self.readout_mode == "token")
        self.blocks = nn.ModuleList(
            FoRTBlock(cfg.width, cfg.heads, cfg.mlp_ratio) for _ in range(stream.depth)
        )
        self.query = nn.Parameter(torch.randn(cfg.width) * 0.02)  # one embedding for all queries
        self.norm = nn.LayerNorm(cfg.width)
        self.backend: Backend = cfg.attention
        self.flex_masks = FlexMasks()
        times = torch.tensor([0] * self.n_base + query_times, dtype=torch.float64)
        slots = torch.arange(stream.window, dtype=torch.float64) - (stream.window - 1)
        win_t = (slots[:, None] + times[None]).reshape(-1, 1)
        pos = {
            "image": torch.cat(
                (torch.zeros(len(image_pos), 1, dtype=torch.float64), image_pos.double()), 1
            ),
            "window": torch.cat((win_t, centre_pos.double().expand(len(win_t), 2)), 1),
            "query": torch.cat((times[:, None], centre_pos.double().expand(len(times), 2)), 1),
        }
        for name, p in pos.items():
            cos, sin = rope_tables(p, cfg.rope)
            self.register_buffer(f"{name}_cos", cos, persistent=False)
            self.register_buffer(f"{name}_sin", sin, persistent=False)

    @property
    def n_tokens(self) -> int:
        return self.n_base + self.n_queries

    @property
    def skips_blocks(self) -> bool:
        """True with a "head" readout: the stream's output is the readout's, no attention."""
        return self.readout_mode == "head"

    def read(
        self,
        features: Float[Tensor, "n L G2 C"] | None,
        base: Float[Tensor, "*B 3 D"],
        gaze: Float[Tensor, "*B 3"] | None = None,
        target: Float[Tensor, "*B C"] | None = None,
        image_inputs: Float[Tensor, "*B K"] | None = None,
    ) -> Float[Tensor, "*B D"]:
        """The readout's (D,) vector per step; n = prod(*B) steps, in ``base``'s order
        (``image_inputs``: the readout's precomputed parameter-free inputs, if any)."""
        assert self.readout is not None
        lead = base.shape[:-2]
        flat_gaze = None if gaze is None else gaze.reshape(-1, 3)
        flat_target = None if target is None else target.reshape(-1, target.shape[-1])
        flat_base = base.reshape(-1, *base.shape[-2:])
        flat_inputs = None if image_inputs is None else image_inputs.reshape(len(flat_base), -1)
        return self.readout(features, flat_base, flat_gaze, flat_target, flat_inputs).view(
            *lead, -1
        )

    @property
    def precomputable(self) -> bool:
        """True when the stream is memoryless and its readout's inputs are parameter-free."""
        return self.skips_blocks and self.readout is not None and self.readout.precomputable

    def inputs(self, base: Float[Tensor, "*B n_base D"]) -> Float[Tensor, "*B M D"]:
        q = self.query.expand(*base.shape[:-2], self.n_queries, -1)
        return torch.cat((base, q), -2)

    def _rope(self) -> dict[str, tuple[Tensor, Tensor]]:
        return {
            n: (getattr(self, f"{n}_cos"), getattr(self, f"{n}_sin"))
            for n in ("image", "window", "query")
        }

    def _block(self, block: nn.Module, window: Tensor, images: Tensor, valid: Tensor) -> Tensor:
        return block(
            window, images, self._rope(), valid, backend=self.backend, flex_masks=self.flex_masks
        )

    def sequence(
        self, x: Float[Tensor, "B T M D"], images: Float[Tensor, "BT N D"], valid: Tensor
    ) -> Float[Tensor, "B T M D"]:
        """All steps at once; ``valid`` (B*T, W) from :func:`window_valid`."""
        b, t, m, d = x.shape
        w = self.window
        for block in self.blocks:
            padded = torch.cat((x.new_zeros(b, w - 1, m, d), x), 1)
            windows = padded.unfold(1, w, 1).permute(0, 1, 4, 2, 3).reshape(b * t, w, m, d)
            x = self._block(block, windows, images, valid).view(b, t, m, d)
        return self.norm(x)

    def step(
        self,
        x: Float[Tensor, "B M D"],
        images: Float[Tensor, "B N D"],
        history: list[Tensor],
        valid: Tensor,
    ) -> tuple[Float[Tensor, "B M D"], list[Tensor]]:
        """One step; ``history[l]`` (B, W-1, M, D) holds block l's inputs at the last W-1 steps,
        ``valid`` (B, W) which slots are in this episode. Returns outputs and the new history."""
        new_history = []
        for block, past in zip(self.blocks, history, strict=True):
            windows = torch.cat((past, x[:, None]), 1)
            new_history.append(windows[:, 1:].detach())
            x = self._block(block, windows, images, valid)
        return self.norm(x), new_history


@dataclass
class StepState:
    """Per-row memory of step mode (held by the module that runs it, e.g. a collector's policy).

    history: per stream, per block, (B, W-1, M, D) block inputs at the last W-1 steps;
    valid: per stream, (B, W-1) which of those steps belong to the current episode;
    target_view / target_pooled: the last target views and their pooled features, reused while
    a row's target view stays the same.
    """

    history: dict[str, list[Tensor]]
    valid: dict[str, Tensor]
    rows: int
    target_view: Tensor | None = None
    target_pooled: Tensor | None = None


class FoRT(nn.Module):
    """Backbone + tokenisers + eye and hand streams + heads; see the module docstring."""

    def __init__(self, config: FoRTConfig):
        super().__init__()
        self.config = cfg = config
        self.backbone = cfg.backbone.setup(cfg.pyramid.resolution)
        g = self.backbone.grid
        cam = cfg.pyramid.camera
        unit = cfg.rope.xy_unit_px or cfg.pyramid.crop_sizes[0] / g
        image_pos = token_positions(cfg.pyramid, g) / unit
        centre = torch.tensor([cam.width / 2, cam.height / 2]) / unit
        self.register_buffer("token_xy", token_positions(cfg.pyramid, g), persistent=False)
        self.tokens = Tokenisers(
            self.backbone.channels, cfg.width, cfg.pyramid.levels, cfg.joints,
            positions=g * g if cfg.image_positions else 0,
        )  # fmt: skip
        c = self.backbone.channels
        rays = token_rays(cfg.pyramid, g)
        self.eye = Stream(cfg, cfg.eye, image_pos, centre, [0], c, g * g, rays)
        self.hand = Stream(cfg, cfg.hand, image_pos, centre, list(range(cfg.chunk)), c, g * g, rays)
        self.eye_logits = nn.Linear(cfg.width, cfg.n_actions)
        self.eye_value = nn.Linear(cfg.width, 1)
        self.hand_head = nn.Linear(cfg.width, cfg.joints)
        #: With a "head" readout the hand's whole chunk comes from its (D,) readout vector.
        self.hand_chunk_head = (
            nn.Linear(cfg.width, cfg.chunk * cfg.joints) if self.hand.skips_blocks else None
        )
        nn.init.normal_(self.eye_logits.weight, std=0.01)
        nn.init.zeros_(self.eye_logits.bias)
        #: Replaceable feature hook: (n, L, 3, R, R) pyramids -> (n, L, G*G, C) backbone tokens.
        #: None runs the backbone; a cache (e.g. per panorama, lattice gaze and level) may stand in.
        self.feature_fn: FeatureFn | None = None

    # -- features and tokens ----------------------------------------------------------------

    def pyramid_features(self, pyramid: Float[Tensor, "n L 3 R R"]) -> Float[Tensor, "n L G2 C"]:
        """Backbone tokens of every crop, all (n * L) crops in one backbone call."""
        if self.feature_fn is not None:
            return self.feature_fn(pyramid)
        n, lv = pyramid.shape[:2]
        return self.backbone(pyramid.flatten(0, 1)).unflatten(0, (n, lv))

    def target_pooled(self, views: Float[Tensor, "n 3 R R"]) -> Float[Tensor, "n C"]:
        return self.backbone(views).mean(1)

    def _features(self, obs: TensorDictBase, n: int) -> Float[Tensor, "n L G2 C"]:
        """The backbone tokens of the n steps in ``obs`` (precomputed, or from the pyramid)."""
        if "pyramid_features" in obs.keys():
            feats = obs.get("pyramid_features")
            feats = feats.reshape(n, *feats.shape[-3:])
        else:
            pyramid = obs.get("pyramid", None)
            if pyramid is None:
                raise ValueError(
                    "FoRT: the observation has neither 'pyramid' nor 'pyramid_features' (a "
                    "lattice env's 'view_index' is read by a trunk built with the env's tables)"
                )
            p = self.config.pyramid
            expected = (p.levels, 3, p.resolution, p.resolution)
            if tuple(pyramid.shape[-4:]) != expected:
                raise ValueError(
                    f"FoRT: 'pyramid' ends in {tuple(pyramid.shape[-4:])}, the config's pyramid "
                    f"needs {expected} (set FoRTConfig.pyramid to the env's pyramid)"
                )
            feats = self.pyramid_features(pyramid.reshape(n, *expected))
        return feats

    def _base(self, obs: TensorDictBase, stream: StreamConfig, target: Tensor | None) -> Tensor:
        gaze = self.tokens.gaze_token(obs.get("gaze"))
        proprio = self.tokens.proprio_token(obs.get("proprio"), stream.proprio_dropout)
        return torch.stack((gaze, proprio, self.tokens.target_token(target, gaze)), -2)

    def _heads(self, name: str, h: Tensor) -> dict[str, Tensor]:
        """Stream outputs -> heads; ``h`` (..., M, D) token outputs, or (..., D) from a "head"
        readout."""
        stream: Stream = getattr(self, name)
        if name == "eye":
            x = h if stream.skips_blocks else h[..., -1, :]
            return {"eye_hidden": x, "logits": self.eye_logits(x), "state_value": self.eye_value(x)}
        if self.hand_chunk_head is not None:
            chunk = self.hand_chunk_head(h).unflatten(-1, (self.config.chunk, self.config.joints))
        else:
            chunk = self.hand_head(h[..., stream.n_base :, :])
        return {"hand_chunk": torch.tanh(chunk)}

    def _stream_base(
        self,
        name: str,
        obs: TensorDictBase,
        target: Tensor | None,
        feats: Tensor | None,
    ) -> Tensor:
        """The stream's non-image tokens (..., n_base, D); with a "head" readout, its output
        (..., D) instead (normalised by the stream's final LayerNorm)."""
        stream: Stream = getattr(self, name)
        base = self._base(obs, getattr(self.config, name), target)
        if stream.readout_mode is None:
            return base
        r = stream.read(
            feats, base, obs.get("gaze"), target, obs.get(readout_inputs_key(name), None)
        )
        if stream.skips_blocks:
            return stream.norm(r)
        return torch.cat((base, r.unsqueeze(-2)), -2)

    def memoryless(self, streams: tuple[str, ...]) -> bool:
        """True when every one of ``streams`` reads only its step's inputs ("head" readouts):
        steps are then independent (flat minibatches, chunked evaluation, no step memory)."""
        return not self._needs_images(streams)

    def _needs_images(self, streams: tuple[str, ...]) -> bool:
        return any(not getattr(self, name).skips_blocks for name in streams)

    def _reads_features(self, obs: TensorDictBase, streams: tuple[str, ...]) -> bool:
        """False only when every stream reads precomputed readout inputs from ``obs``."""
        return self._needs_images(streams) or any(
            readout_inputs_key(name) not in obs.keys() for name in streams
        )

    def readout_inputs(self, obs: TensorDictBase, name: str) -> Float[Tensor, "n K"]:
        """The parameter-free inputs of stream ``name``'s readout for the n steps of ``obs``
        (any batch shape, flattened; the targets from "target_features"), for
        :func:`readout_inputs_key`: steps whose tensordict holds them skip their features (a
        lookup and comparison) on every later pass over them."""
        stream: Stream = getattr(self, name)
        if not stream.precomputable:
            raise ValueError(f"FoRT: the {name} stream's readout inputs are not parameter-free")
        assert stream.readout is not None
        n = obs.numel()
        target = obs.get("target_features", None)
        flat_target = None if target is None else target.reshape(n, -1)
        return stream.readout.image_inputs(self._features(obs, n), flat_target)

    # -- the two modes ------------------------------------------------------------------------

    def sequence(
        self, obs: TensorDictBase, streams: tuple[str, ...] = ("eye", "hand")
    ) -> dict[str, Tensor]:
        """(B, T) observations -> "eye_hidden" (B,T,D), "logits" (B,T,n), "state_value" (B,T,1)
        and/or "hand_chunk" (B,T,K,J)."""
        b, t = obs.get("gaze").shape[:2]
        feats = self._features(obs, b * t) if self._reads_features(obs, streams) else None
        images = (
            None if feats is None or not self._needs_images(streams) else self.tokens.image(feats)
        )
        is_init = (
            obs.get("is_init").reshape(b, t)
            if "is_init" in obs.keys()
            else torch.zeros(b, t, dtype=torch.bool)
        )
        is_init = is_init.to(obs.get("gaze").device)
        target = self._sequence_target(obs, is_init)
        out: dict[str, Tensor] = {}
        for name in streams:
            stream: Stream = getattr(self, name)
            base = self._stream_base(name, obs, target, feats)
            if stream.skips_blocks:
                out.update(self._heads(name, base))
                continue
            assert images is not None
            valid = window_valid(is_init, stream.window).reshape(b * t, stream.window)
            out.update(self._heads(name, stream.sequence(stream.inputs(base), images, valid)))
        return out

    def _sequence_target(self, obs: TensorDictBase, is_init: Tensor) -> Tensor | None:
        """Pooled target features (B, T, C), running the backbone once per run of equal views
        (or read from "target_features" where a feature table gave them)."""
        if "target_features" in obs.keys():
            return obs.get("target_features")
        if "target_view" not in obs.keys():
            return None
        views = obs.get("target_view")
        b, t = views.shape[:2]
        changed = is_init.clone()
        changed[:, 0] = True
        changed[:, 1:] |= (views[:, 1:] != views[:, :-1]).flatten(2).any(-1)
        flat = changed.flatten()
        pooled = self.target_pooled(views.flatten(0, 1)[flat])
        return pooled[flat.long().cumsum(0) - 1].view(b, t, -1)

    def new_state(self, rows: int, device: torch.device | str = "cpu") -> StepState:
        """An empty step-mode memory for ``rows`` envs (every row starts an episode)."""
        history, valid = {}, {}
        for name in ("eye", "hand"):
            s: Stream = getattr(self, name)
            shape = (rows, s.window - 1, s.n_tokens, self.config.width)
            history[name] = [torch.zeros(shape, device=device) for _ in s.blocks]
            valid[name] = torch.zeros(rows, s.window - 1, dtype=torch.bool, device=device)
        return StepState(history, valid, rows)

    def step(
        self,
        obs: TensorDictBase,
        state: StepState | None,
        streams: tuple[str, ...] = ("eye", "hand"),
        rows: Tensor | None = None,
    ) -> tuple[dict[str, Tensor], StepState]:
        """(B,) observations of one step -> the outputs of :meth:`sequence` without T, and the
        updated state. ``state`` None (or of another batch size) starts fresh. ``rows`` (B,)
        bool: only these rows' memory takes the step (e.g. the rows a partial reset restarted);
        the others keep theirs."""
        gaze = obs.get("gaze")
        b, dev = gaze.shape[0], gaze.device
        if state is None or state.rows != b:
            state = self.new_state(b, dev)
        init = torch.zeros(b, dtype=torch.bool, device=dev)
        if "is_init" in obs.keys():
            init = obs.get("is_init").reshape(b).to(dev)
        keep = ~init
        advance = None if rows is None else rows.reshape(b).to(dev)
        target = self._step_target(obs, state, init)
        feats = self._features(obs, b) if self._reads_features(obs, streams) else None
        images = (
            None if feats is None or not self._needs_images(streams) else self.tokens.image(feats)
        )
        out: dict[str, Tensor] = {}
        for name in streams:
            stream: Stream = getattr(self, name)
            base = self._stream_base(name, obs, target, feats)
            if stream.skips_blocks:  # memoryless: no history to keep
                out.update(self._heads(name, base))
                continue
            assert images is not None
            x = stream.inputs(base)
            history = [torch.where(keep[:, None, None, None], h, 0.0) for h in state.history[name]]
            valid = torch.cat((state.valid[name] & keep[:, None], keep.new_ones(b, 1)), 1)
            h, new_history = stream.step(x, images, history, valid)
            new_valid = valid[:, 1:]
            if advance is not None:
                new_history = [
                    torch.where(advance[:, None, None, None], n, old)
                    for n, old in zip(new_history, state.history[name], strict=True)
                ]
                new_valid = torch.where(advance[:, None], new_valid, state.valid[name])
            state.history[name], state.valid[name] = new_history, new_valid
            out.update(self._heads(name, h))
        return out, state

    def _step_target(self, obs: TensorDictBase, state: StepState, init: Tensor) -> Tensor | None:
        if "target_features" in obs.keys():
            return obs.get("target_features")
        if "target_view" not in obs.keys():
            return None
        views = obs.get("target_view")
        if state.target_view is None or state.target_pooled is None:
            redo = torch.ones_like(init)
            state.target_pooled = views.new_zeros(len(views), self.backbone.channels)
        else:
            redo = init | (views != state.target_view).flatten(1).any(-1)
        if redo.any():
            pooled = state.target_pooled.clone()
            pooled[redo] = self.target_pooled(views[redo])
            state.target_pooled = pooled
        state.target_view = views.clone()
        return state.target_pooled

    # -- parameters ---------------------------------------------------------------------------

    def eye_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters only the eye uses (its stream and heads)."""
        return [*self.eye.parameters(), *self.eye_logits.parameters(), *self.eye_value.parameters()]

    def shared_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters both use (the tokenisers); the backbone is frozen."""
        return list(self.tokens.parameters())

    def hand_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters only the hand uses (its stream, readout and heads)."""
        heads = [self.hand_head, *([self.hand_chunk_head] if self.hand_chunk_head else [])]
        return [*self.hand.parameters(), *(p for h in heads for p in h.parameters())]

"""Backbone features as an env transform, cached by crop content.

The frozen backbone is the slowest part of a CPU step (EfficientNet-Lite0: ~40 crops/s at
224 px on two cores). In search tasks on static panoramas the eye revisits the same views (on
a gaze lattice every view repeats exactly, since rendering is deterministic), so features are
cached per crop, keyed by a hash of the crop's pixels. The transform writes
"pyramid_features" (B, L, G*G, C), which FoRT reads instead of running its backbone; the
collector stores it, so PPO's recomputation never runs the backbone either.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

FeatureFn = Callable[[Tensor], Tensor]  # (n, 3, R, R) crops -> (n, G*G, C) tokens


class PyramidFeatures(Transform):
    """Adds "pyramid_features" computed by ``backbone`` from "pyramid", with a content cache.

    Args:
        backbone: crops (n, 3, R, R) -> tokens (n, G*G, C), run under no_grad.
        tokens, channels: G*G and C (for the spec).
        max_entries: cache size in crops (least recently used dropped); 0 disables caching.
        drop_pixels: remove "pyramid" once its features are computed, so collected batches hold
            the (much smaller) features only.
    """

    def __init__(
        self,
        backbone: FeatureFn,
        tokens: int,
        channels: int,
        max_entries: int = 100_000,
        drop_pixels: bool = True,
    ):
        super().__init__(in_keys=["pyramid"], out_keys=["pyramid_features"])
        self._backbone = [
            backbone
        ]  # a list: keep the (trainer-owned) backbone out of the env's modules
        self.tokens, self.channels = tokens, channels
        self.max_entries = max_entries
        self.drop_pixels = drop_pixels
        self._cache: OrderedDict[bytes, Tensor] = OrderedDict()
        self.hits = self.misses = 0

    def features(self, pyramid: Tensor) -> Tensor:
        """(B, L, 3, R, R) -> (B, L, G*G, C), computing only the crops not seen before."""
        b, nl = pyramid.shape[:2]
        crops = pyramid.reshape(b * nl, *pyramid.shape[2:])
        keys = [
            hashlib.blake2b(c.detach().cpu().numpy().tobytes(), digest_size=16).digest()
            for c in crops
        ]
        missing = [i for i, k in enumerate(keys) if k not in self._cache]
        self.misses += len(missing)
        self.hits += len(keys) - len(missing)
        fresh: dict[int, Tensor] = {}
        if missing:
            with torch.no_grad():
                out = self._backbone[0](crops[missing])
            fresh = {i: out[j] for j, i in enumerate(missing)}
        rows = []
        for i, k in enumerate(keys):
            f = fresh.get(i)
            if f is None:
                f = self._cache[k]
                self._cache.move_to_end(k)
            elif self.max_entries > 0:
                self._cache[k] = f
            rows.append(f)
        while len(self._cache) > self.max_entries:
            self._cache.popitem(last=False)
        return torch.stack(rows).reshape(b, nl, self.tokens, self.channels)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict["pyramid_features"] = self.features(next_tensordict["pyramid"])
        if self.drop_pixels:
            del next_tensordict["pyramid"]
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        pyr = observation_spec["pyramid"]
        b, nl = pyr.shape[:-4], pyr.shape[-4]
        observation_spec["pyramid_features"] = Unbounded(
            shape=(*b, nl, self.tokens, self.channels), dtype=torch.float32, device=pyr.device
        )
        if self.drop_pixels:
            del observation_spec["pyramid"]
        return observation_spec

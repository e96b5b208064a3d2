"""FoRT as TorchRL modules: the eye's actor and critic, the hand's chunk predictor.

:class:`FoRTTrunk` picks the mode from the input: a (B,) tensordict (one env step, as a
collector or the real robot passes it) runs step mode with the trunk's own memory, reset per
row where "is_init" is True; a (B, T) tensordict (a replay-buffer sample, GAE's [B, T+1] call)
runs sequence mode. So one module serves collection and PPO's recomputation::

    fort = PRESETS["tiny"].setup()
    eye = make_eye_operator(fort)                  # ActorValueOperator
    policy = eye.get_policy_operator()             # writes "action", "action_log_prob", "logits"
    critic = eye.get_value_operator()              # writes "state_value"
    hand = make_hand_module(fort)                  # writes "hand_chunk" (..., K, 7) in [-1, 1]

Sequence mode assumes each sequence starts an episode (t = 0) unless is_init says otherwise
later on: sample whole, aligned episodes (frames_per_batch = B x episode length).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor
from torchrl.modules import ActorValueOperator, ProbabilisticActor, ValueOperator

from eyerl.models.fort import FoRT, StepState, readout_inputs_key

OBSERVATION_KEYS = ["pyramid", "gaze", "proprio", "target_view", "is_init"]
TABLE_KEYS = ["view_index", "target_index", "gaze", "proprio", "is_init"]
STREAM_KEYS = {"eye": "eye_hidden", "hand": "hand_chunk"}


class FeatureLookup(Protocol):
    """Feature tables an env on the gaze lattice indexes (``eyerl.data.lattice.FeatureTables``)."""

    def lookup_targets(self, target_index: Tensor) -> Tensor:
        """(n,) rows -> pooled target features (n, C), float32."""
        ...

    def lookup_views(self, view_index: Tensor) -> Tensor:
        """(n,) rows -> view tokens (n, L, G2, C), float32."""
        ...


class FoRTTrunk(TensorDictModuleBase):
    """Runs FoRT's streams on a tensordict and writes "eye_hidden" (..., D) / "hand_chunk" (..., K, J).

    Args:
        fort: the model (shared by every trunk built on it).
        streams: which of "eye" and "hand" to run; the image tokens are computed once for all.

    "target_view", "is_init" and "pyramid_features" are optional inputs; ``read_target=False``
    ignores the target (a zero target token, as BC-RL's eye has: e.g. an object search that
    trains the eye to find the task's one kind of object unprompted). With ``tables`` the
    trunk reads an env's lattice indices ("view_index", "target_index") and looks the features
    up, so collected batches hold indices, not features. A memoryless trunk (every stream a
    "head" readout) runs any batch shape as independent steps, ``chunk`` steps per call (GAE's
    [B, T + 1] call then never holds every step's tokens at once).
    """

    def __init__(
        self,
        fort: FoRT,
        streams: tuple[str, ...] = ("eye",),
        *,
        precomputed_features: bool = False,
        tables: FeatureLookup | None = None,
        chunk: int = 4096,
        read_target: bool = True,
    ):
        super().__init__()
        if not streams or set(streams) - set(STREAM_KEYS):
            raise ValueError(
                f"FoRTTrunk: streams must be a non-empty subset of {tuple(STREAM_KEYS)}"
            )
        self.fort, self.streams = fort, streams
        self.tables, self.chunk, self.read_target = tables, chunk, read_target
        for name in streams:
            readout = getattr(fort.config, name).readout
            if not read_target and readout is not None and readout.needs_target:
                raise ValueError(
                    f"FoRTTrunk: the {name} stream compares tokens with the target "
                    "(a similarity readout); it cannot run with read_target=False"
                )
        self.memoryless = fort.memoryless(streams)
        # With precomputed features (an env transform writes "pyramid_features"), the trunk reads
        # those instead of the raw pyramid: callers that select in_keys (GAE) then pass them on.
        keys = list(OBSERVATION_KEYS)
        if tables is not None:  # an eye that does not read the target needs no target row
            self.in_keys = [k for k in TABLE_KEYS if read_target or k != "target_index"]
        else:
            self.in_keys = ["pyramid_features", *keys[1:]] if precomputed_features else keys
        # Memoryless streams with parameter-free readout inputs (the "similarity" eye) take
        # them precomputed where a batch holds them (:meth:`prepare`); GAE selects in_keys.
        self.precomputable = self.memoryless and all(
            getattr(fort, s).precomputable for s in streams
        )
        if self.precomputable:
            self.in_keys = [*self.in_keys, *(readout_inputs_key(s) for s in streams)]
        self.out_keys = [STREAM_KEYS[s] for s in streams]
        self.state: StepState | None = None

    def reset(self) -> None:
        """Forget the step-mode memory (the next step starts fresh in every row)."""
        self.state = None

    def observe(self, tensordict: TensorDictBase, rows: Tensor | None = None) -> None:
        """Take one (B,) step into the step-mode memory without writing outputs: e.g. a reset's
        observation, which a reward's step-mode module must see as the sequence mode does.
        ``rows`` (B,) bool: only these rows take it (the rest keep their memory). A no-op for
        memoryless streams."""
        if self.memoryless:
            return
        _, self.state = self.fort.step(
            self._inputs(tensordict), self.state, self.streams, rows=rows
        )

    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """Write the streams' parameter-free readout inputs into a collected ``batch`` and its
        "next" (in place; a no-op unless :attr:`precomputable`), so that GAE's value pass and
        every PPO epoch read them instead of looking up and comparing features again."""
        if not self.precomputable:
            return batch
        for part in (batch, batch.get("next")):
            chunks: dict[str, list[Tensor]] = {s: [] for s in self.streams}
            with torch.no_grad():
                for obs in self._flat_chunks(part):
                    for name in self.streams:
                        chunks[name].append(self.fort.readout_inputs(obs, name))
            for name, parts in chunks.items():
                value = torch.cat(parts)
                part.set(readout_inputs_key(name), value.reshape(*part.batch_size, -1))
        return batch

    def _lookup(self, tensordict: TensorDictBase) -> TensorDictBase:
        """A shallow copy with "pyramid_features" and "target_features" from the tables (the
        caller's tensordict, e.g. a collected batch, never stores them): the views' unless the
        readout inputs are precomputed, the targets' only where the target is read."""
        assert self.tables is not None
        obs = tensordict.copy()
        lead = tensordict.batch_size
        if not (
            self.precomputable
            and all(readout_inputs_key(s) in tensordict.keys() for s in self.streams)
        ):
            feats = self.tables.lookup_views(tensordict.get("view_index").reshape(-1))
            obs.set("pyramid_features", feats.reshape(*lead, *feats.shape[1:]))
        if self.read_target:
            target = self.tables.lookup_targets(tensordict.get("target_index").reshape(-1))
            obs.set("target_features", target.reshape(*lead, target.shape[-1]))
        return obs

    def _inputs(self, tensordict: TensorDictBase) -> TensorDictBase:
        """What the streams read: table features looked up, the target left out unless read."""
        if self.tables is not None:
            return self._lookup(tensordict)
        if self.read_target:
            return tensordict
        return tensordict.exclude("target_view", "target_features")

    def _flat_chunks(self, tensordict: TensorDictBase) -> Iterator[TensorDictBase]:
        """The steps of ``tensordict`` flattened, ``chunk`` at a time (at least one chunk),
        with their table features looked up."""
        flat = tensordict.reshape(-1)
        for start in range(0, max(flat.shape[0], 1), self.chunk):
            yield self._inputs(flat[start : start + self.chunk])

    def _independent_steps(self, tensordict: TensorDictBase) -> dict:
        """Memoryless streams: every step on its own, in chunks of ``chunk`` steps."""
        lead = tensordict.batch_size
        parts: dict[str, list] = {k: [] for k in self.out_keys}
        for obs in self._flat_chunks(tensordict):
            out, _ = self.fort.step(obs, None, self.streams)
            for key in self.out_keys:
                parts[key].append(out[key])
        return {k: torch.cat(v).reshape(*lead, *v[0].shape[1:]) for k, v in parts.items()}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.memoryless:
            out = self._independent_steps(tensordict)
        else:
            out = self._run(self._inputs(tensordict))
        for key, value in out.items():
            tensordict.set(key, value)
        return tensordict

    def _run(self, tensordict: TensorDictBase) -> dict:
        ndim = tensordict.get("gaze").ndim
        if ndim == 2:
            out, self.state = self.fort.step(tensordict, self.state, self.streams)
        elif ndim == 3:
            out = self.fort.sequence(tensordict, self.streams)
        else:
            raise ValueError(
                f"FoRTTrunk: expected (B, 3) or (B, T, 3) 'gaze', got {tuple(tensordict.get('gaze').shape)}"
            )
        return {key: out[key] for key in self.out_keys}


def make_eye_operator(
    fort: FoRT,
    *,
    with_hand: bool = False,
    precomputed_features: bool = False,
    tables: FeatureLookup | None = None,
    read_target: bool = True,
) -> ActorValueOperator:
    """The eye as an ActorValueOperator: shared trunk, Categorical actor over the eye actions
    ("logits" -> "action" (...,) int64 and "action_log_prob"), value head ("state_value" (..., 1)).

    ``with_hand`` also runs the hand in the trunk (deployment: one backbone pass for both).
    ``precomputed_features`` reads "pyramid_features" (written by an env transform such as
    ``eyerl.train.features.PyramidFeatures``) instead of running the backbone on "pyramid".
    ``tables`` reads a lattice env's "view_index" and "target_index" instead (the env's
    ``tables``: ``EyeGym(..., tables=TableBuilder(...))``). ``read_target=False``: the eye is
    not shown the target (a zero target token, as in BC-RL).
    """
    streams = ("eye", "hand") if with_hand else ("eye",)
    trunk = FoRTTrunk(
        fort, streams, precomputed_features=precomputed_features, tables=tables,
        read_target=read_target,
    )  # fmt: skip
    logits = TensorDictModule(fort.eye_logits, in_keys=["eye_hidden"], out_keys=["logits"])
    actor = ProbabilisticActor(
        logits,
        in_keys=["logits"],
        out_keys=["action"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )
    value = ValueOperator(fort.eye_value, in_keys=["eye_hidden"])
    return ActorValueOperator(trunk, actor, value)


def make_hand_module(fort: FoRT, *, tables: FeatureLookup | None = None) -> FoRTTrunk:
    """The hand: observations -> "hand_chunk" (..., K, J), normalised joints in [-1, 1].
    ``tables`` reads a lattice env's "view_index" (the hand reads no target)."""
    return FoRTTrunk(fort, ("hand",), tables=tables, read_target=tables is None)

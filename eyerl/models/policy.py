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

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.modules import ActorValueOperator, ProbabilisticActor, ValueOperator

from eyerl.models.fort import FoRT, StepState

OBSERVATION_KEYS = ["pyramid", "gaze", "proprio", "target_view", "is_init"]
STREAM_KEYS = {"eye": "eye_hidden", "hand": "hand_chunk"}


class FoRTTrunk(TensorDictModuleBase):
    """Runs FoRT's streams on a tensordict and writes "eye_hidden" (..., D) / "hand_chunk" (..., K, J).

    Args:
        fort: the model (shared by every trunk built on it).
        streams: which of "eye" and "hand" to run; the image tokens are computed once for all.

    "target_view", "is_init" and "pyramid_features" are optional inputs.
    """

    def __init__(
        self, fort: FoRT, streams: tuple[str, ...] = ("eye",), *, precomputed_features: bool = False
    ):
        super().__init__()
        if not streams or set(streams) - set(STREAM_KEYS):
            raise ValueError(
                f"FoRTTrunk: streams must be a non-empty subset of {tuple(STREAM_KEYS)}"
            )
        self.fort, self.streams = fort, streams
        # With precomputed features (an env transform writes "pyramid_features"), the trunk reads
        # those instead of the raw pyramid: callers that select in_keys (GAE) then pass them on.
        keys = list(OBSERVATION_KEYS)
        self.in_keys = ["pyramid_features", *keys[1:]] if precomputed_features else keys
        self.out_keys = [STREAM_KEYS[s] for s in streams]
        self.state: StepState | None = None

    def reset(self) -> None:
        """Forget the step-mode memory (the next step starts fresh in every row)."""
        self.state = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        ndim = tensordict.get("gaze").ndim
        if ndim == 2:
            out, self.state = self.fort.step(tensordict, self.state, self.streams)
        elif ndim == 3:
            out = self.fort.sequence(tensordict, self.streams)
        else:
            raise ValueError(
                f"FoRTTrunk: expected (B, 3) or (B, T, 3) 'gaze', got {tuple(tensordict.get('gaze').shape)}"
            )
        for key in self.out_keys:
            tensordict.set(key, out[key])
        return tensordict


def make_eye_operator(
    fort: FoRT, *, with_hand: bool = False, precomputed_features: bool = False
) -> ActorValueOperator:
    """The eye as an ActorValueOperator: shared trunk, Categorical actor over the eye actions
    ("logits" -> "action" (...,) int64 and "action_log_prob"), value head ("state_value" (..., 1)).

    ``with_hand`` also runs the hand in the trunk (deployment: one backbone pass for both).
    ``precomputed_features`` reads "pyramid_features" (written by an env transform such as
    ``eyerl.train.features.PyramidFeatures``) instead of running the backbone on "pyramid".
    """
    trunk = FoRTTrunk(
        fort, ("eye", "hand") if with_hand else ("eye",), precomputed_features=precomputed_features
    )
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


def make_hand_module(fort: FoRT) -> FoRTTrunk:
    """The hand: observations -> "hand_chunk" (..., K, J), normalised joints in [-1, 1]."""
    return FoRTTrunk(fort, ("hand",))

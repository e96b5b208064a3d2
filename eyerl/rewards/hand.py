"""The BC-RL hand reward: the eye is paid when the hand, seeing what the eye sees, predicts the
demonstrated actions well.

After each env step the transform runs the *current* hand policy (no grad) on the new
observation, decodes its chunk and the demonstrated "demo_chunk" to joint angles, turns both into
tool paths with batched UR5e forward kinematics, and writes

    reward = -distance(predicted tool path, demonstrated tool path)   (metres)

with the discrete Fréchet distance (the paper) or the one-sided Chamfer mean (the released code).
Chunk rows past the demo's end ("demo_chunk_valid" False) are left out of both paths; the reward
is 0 on paused steps and where no row is valid.

The hand stays the trainer's: the transform keeps it in a plain list, so its weights are neither
in the env's ``state_dict`` nor moved by ``env.to``. A hand with step-mode memory (window > 1)
also takes each reset's observation (:meth:`HandReward._reset`), so it sees an episode from its
first observation on, as the sequence-mode hand of BC and of the evaluation does.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Literal

import torch
from jaxtyping import Bool, Float
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.envs import Transform

from eyerl.data.stats import ChunkCodec
from eyerl.kinematics import UR5e, frechet_distance, pairwise_distances

PathDistance = Literal["frechet", "chamfer"]
HandFn = Callable[[TensorDictBase], TensorDictBase]


@contextlib.contextmanager
def eval_mode(*modules: object, recurse: bool = True) -> Iterator[None]:
    """Every ``nn.Module`` among ``modules`` (and its children, unless ``recurse=False``: the
    caller passes them all, e.g. a list it keeps) in eval mode for the block, each restored to
    its own mode after; anything else is left alone."""
    every = (
        [m for x in modules if isinstance(x, nn.Module) for m in x.modules()]
        if recurse
        else [m for m in modules if isinstance(m, nn.Module)]
    )
    mods = [m for m in every if m.training]  # only these change, and are put back
    for m in mods:
        m.training = False
    try:
        yield
    finally:
        for m in mods:
            m.training = True


def masked_path_distance(
    pred: Float[Tensor, "*B K 3"],
    demo: Float[Tensor, "*B K 3"],
    valid: Bool[Tensor, "*B K"],
    kind: PathDistance = "frechet",
) -> Float[Tensor, " *B"]:
    """Distance (m) between two K-point paths using only their first ``valid`` points.

    ``valid`` must be a prefix mask (True, ..., True, False, ...), as "demo_chunk_valid" is.
    Fréchet: both paths are padded by repeating their last valid point, which leaves the
    distance unchanged (the end points are coupled anyway). Chamfer: the mean over valid demo
    points of the distance to the nearest valid predicted point. Rows with no valid point give 0.
    """
    n = valid.sum(-1)
    if kind == "frechet":
        k = pred.shape[-2]
        last = (n - 1).clamp_min(0).unsqueeze(-1)
        idx = torch.minimum(torch.arange(k, device=pred.device), last)  # (*B, K)
        gather = idx.unsqueeze(-1).expand(*idx.shape, 3)
        d = frechet_distance(pred.gather(-2, gather), demo.gather(-2, gather))
    elif kind == "chamfer":
        pair = pairwise_distances(pred, demo)  # (*B, K_pred, K_demo)
        pair = pair.masked_fill(~valid.unsqueeze(-1), float("inf"))
        nearest = pair.amin(-2).masked_fill(~valid, 0.0)
        d = nearest.sum(-1) / n.clamp_min(1)
    else:
        raise ValueError(f"masked_path_distance: kind must be 'frechet' or 'chamfer', got {kind!r}")
    return torch.where(n > 0, d, torch.zeros_like(d))


class ChunkPaths:
    """Normalised action chunks -> tool0 paths (m, in the arm's base frame), batched.

    Args:
        codec: the dataset's chunk codec (normalisation and absolute/relative actions).
        arm: the kinematics (default: a float32 UR5e on CPU).
    """

    def __init__(self, codec: ChunkCodec, arm: UR5e | None = None):
        self.codec = codec
        self.arm = arm or UR5e()

    def __call__(
        self, chunk: Float[Tensor, "*B K 7"], joints: Float[Tensor, "*B 7"]
    ) -> Float[Tensor, "*B K 3"]:
        """``chunk`` normalised actions, ``joints`` the current (unnormalised) demo state."""
        q = self.codec.decode(chunk.to(self.arm.dtype), joints.to(self.arm.dtype))[..., :6]
        return self.arm.tool_position(q.to(self.arm.device)).to(chunk.device)


class HandReward(Transform):
    """Writes "reward" (B, 1) = -distance between the hand's and the demo's tool paths.

    Args:
        hand: the trainer's hand module: a tensordict of one step (B,) in, "hand_chunk"
            (B, K, 7) in [-1, 1] out (e.g. :func:`eyerl.models.make_hand_module`). Run under
            no_grad and in eval mode (no proprio dropout), then put back in its mode.
        codec: the dataset's :class:`ChunkCodec` (the env's ``demos.codec``).
        distance: "frechet" (paper) or "chamfer" (released code).
        arm: kinematics for the tool paths (default UR5e, float32, CPU).

    Reads "demo_chunk", "demo_chunk_valid", "demo_joints" and "paused" of the new observation,
    plus whatever the hand reads; writes "reward" (its spec is the env's).
    """

    def __init__(
        self,
        hand: HandFn,
        codec: ChunkCodec,
        *,
        distance: PathDistance = "frechet",
        arm: UR5e | None = None,
    ):
        super().__init__(
            in_keys=["demo_chunk", "demo_chunk_valid", "demo_joints", "paused"],
            out_keys=["reward"],
        )
        if distance not in ("frechet", "chamfer"):
            raise ValueError(
                f"HandReward: distance must be 'frechet' or 'chamfer', got {distance!r}"
            )
        self._hand = [hand]  # a list: the trainer owns the hand; keep it out of the env's modules
        # Its modules, listed once: eval mode is set around the hand at every env step.
        self._hand_modules = list(hand.modules()) if isinstance(hand, nn.Module) else []
        self.paths = ChunkPaths(codec, arm)
        self.distance: PathDistance = distance

    @property
    def hand(self) -> HandFn:
        return self._hand[0]

    def predict(self, obs: TensorDictBase) -> Tensor:
        """The hand's chunk (B, K, 7) for one step's observations, no grad, eval mode."""
        with torch.no_grad(), eval_mode(*self._hand_modules, recurse=False):
            return self.hand(obs.copy())["hand_chunk"]

    def distances(self, obs: TensorDictBase, chunk: Tensor) -> Tensor:
        """(B,) path distance (m) of ``chunk`` against the observation's demonstrated chunk."""
        joints = obs["demo_joints"]
        both = torch.stack((chunk.to(joints.dtype), obs["demo_chunk"]))
        pred, demo = self.paths(both, joints.expand(2, *joints.shape)).unbind(0)
        return masked_path_distance(pred, demo, obs["demo_chunk_valid"], self.distance)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        """A hand with step-mode memory (a window > 1) takes the reset observation of the rows
        that restart ("is_init"; every row without it), as the sequence-mode hand of BC and of
        the evaluation sees an episode from its first observation on; it also forgets the
        previous episode there. Memoryless hands and plain functions have nothing to do."""
        observe = getattr(self.hand, "observe", None)
        if observe is None:
            return tensordict_reset
        obs = tensordict_reset.copy()
        b = obs.batch_size
        rows = (
            obs.get("is_init").reshape(b).clone()
            if "is_init" in obs.keys()
            else torch.ones(b, dtype=torch.bool, device=obs.device)
        )
        obs.set("is_init", rows.reshape(*b, 1))
        with torch.no_grad(), eval_mode(*self._hand_modules, recurse=False):
            observe(obs, rows)
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        d = self.distances(next_tensordict, self.predict(next_tensordict))
        live = ~next_tensordict["paused"].reshape(d.shape) & next_tensordict[
            "demo_chunk_valid"
        ].any(-1)
        reward = torch.where(live, -d, torch.zeros_like(d))
        next_tensordict["reward"] = reward.to(torch.float32).unsqueeze(-1)
        return next_tensordict

"""PPO for the eye, from torchrl's parts: GAE, ClipPPOLoss, a replay buffer of whole episodes.

The learner takes one collected batch of whole, aligned episodes ([B, T], as a ``Collector``
with ``frames_per_batch = B x episode length`` returns them), computes advantages once, then
runs ``epochs`` passes of minibatches of whole episodes ([k, T]: windowed attention needs the
episode's past), with one AdamW optimiser on a cosine schedule. A memoryless eye (one that
reads only its step) trains on flat minibatches of single steps instead
(``PPOConfig.minibatch_frames``): many more, smaller, decorrelated gradient steps per batch.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.modules import ActorValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

GradientHook = Callable[[Sequence[torch.nn.Parameter]], None]


def episode_minibatches(batch: TensorDictBase, episodes: int) -> ReplayBuffer:
    """A buffer over the B whole episodes of a [B, T] batch that yields one pass of [k, T]
    minibatches (k = ``episodes``, the last one possibly smaller) per iteration."""
    n = batch.shape[0]
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(n, ndim=1, device=batch.device or "cpu"),
        sampler=SamplerWithoutReplacement(drop_last=False),
        batch_size=min(episodes, n),
    )
    buffer.extend(batch)
    return buffer


def frame_minibatches(batch: TensorDictBase, frames: int) -> ReplayBuffer:
    """A buffer over the B * T steps of a [B, T] batch yielding one pass of flat [k] minibatches
    (k = ``frames``) per iteration: for memoryless policies, whose steps are independent."""
    flat = batch.reshape(-1)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(flat.shape[0], ndim=1, device=batch.device or "cpu"),
        sampler=SamplerWithoutReplacement(drop_last=False),
        batch_size=min(frames, flat.shape[0]),
    )
    buffer.extend(flat)
    return buffer


def gradient_step(
    optimizer: torch.optim.Optimizer,
    loss: torch.Tensor,
    params: Sequence[torch.nn.Parameter],
    max_grad_norm: float,
    reduce_gradients: GradientHook | None = None,
) -> float:
    """zero_grad, backward, ``reduce_gradients`` (DDP), clip to ``max_grad_norm``, step;
    returns the gradient norm before clipping."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if reduce_gradients is not None:
        reduce_gradients(params)
    norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
    return float(norm)


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (defaults: the released code's AVP settings).

    Args:
        gamma, lmbda: discount and GAE lambda.
        clip_epsilon: PPO ratio clip.
        entropy_coeff: entropy bonus weight (released AVP 0.02; paper BC-RL 0.01).
        critic_coeff: value-loss weight.
        epochs: passes over each batch.
        minibatch_episodes: whole episodes per minibatch.
        minibatch_frames: 0 (default): minibatches of whole episodes. N > 0: flat minibatches of
            N single steps (only for memoryless policies; a windowed eye needs its episode).
        lr: AdamW learning rate, decayed by a cosine to ``lr * final_lr_ratio``.
        betas, weight_decay: AdamW settings (paper: beta2 = 0.95).
        max_grad_norm: gradient-norm clip.
        normalize_advantage: normalise advantages per minibatch.
        loss_mask_key: optional bool key (e.g. "eye_valid") that masks steps out of the losses.
        guide_coeff: weight of a guide loss, the negative log-likelihood of the batch's
            ``guide_key`` actions (a privileged teacher's, e.g. :class:`eyerl.rewards.GuideAction`:
            the move toward the target) under the policy, added to PPO's (0: PPO alone).
        guide_key: the batch key holding the teacher's actions.
        guide_weight_key: where the batch holds this key (e.g. GuideAction's "guide_weight":
            1 where the target is in sight), the guide loss is the weighted mean over steps.
    """

    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.02
    critic_coeff: float = 0.5
    epochs: int = 10
    minibatch_episodes: int = 4
    minibatch_frames: int = 0
    lr: float = 1e-4
    final_lr_ratio: float = 0.1
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    normalize_advantage: bool = True
    loss_mask_key: str | None = None
    guide_coeff: float = 0.0
    guide_key: str = "guide_action"
    guide_weight_key: str = "guide_weight"

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.minibatch_episodes < 1 or self.minibatch_frames < 0:
            raise ValueError(
                f"PPOConfig: epochs and minibatch_episodes must be >= 1 and minibatch_frames "
                f">= 0, got {self}"
            )
        if not 0 < self.final_lr_ratio <= 1:
            raise ValueError(
                f"PPOConfig: final_lr_ratio must lie in (0, 1], got {self.final_lr_ratio}"
            )


class PPOLearner:
    """One optimiser, one loss, one schedule: ``update(batch)`` per collected batch.

    Args:
        actor: a probabilistic actor writing "action" and "action_log_prob".
        critic: a value module writing "state_value".
        config: :class:`PPOConfig`.
        total_iterations: length of the cosine schedule, in ``update`` calls.
        reduce_gradients: called with the parameters after each backward, before clipping
            (multi-process training averages their gradients across ranks here).
        trunk: a module shared by actor and critic, run once per minibatch (with grad) before
            the loss; ``actor`` and ``critic`` are then the heads reading its output. Without
            it, an actor and critic that share a trunk each run it, doubling the cost of the
            update. :meth:`shared` builds this from an ``ActorValueOperator``. A trunk with a
            ``prepare(batch)`` method (:class:`eyerl.models.policy.FoRTTrunk`) has it called
            once per batch, before GAE, to compute inputs that no parameter changes.
    """

    def __init__(
        self,
        actor: TensorDictModule,
        critic: TensorDictModule,
        config: PPOConfig,
        total_iterations: int,
        reduce_gradients: Callable[[Sequence[torch.nn.Parameter]], None] | None = None,
        *,
        trunk: TensorDictModule | None = None,
    ):
        self.config = cfg = config
        self.trunk = trunk
        value_network = critic if trunk is None else TensorDictSequential(trunk, critic)
        self.loss = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=cfg.clip_epsilon,
            entropy_coeff=cfg.entropy_coeff,
            critic_coeff=cfg.critic_coeff,
            normalize_advantage=cfg.normalize_advantage,
        )
        if cfg.loss_mask_key is not None:
            self.loss.loss_mask_key = cfg.loss_mask_key
        # One critic call over [B, T + 1] (no vmap: it does not mix with FlexAttention).
        self.advantage = GAE(
            gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=value_network, shifted=True
        )
        modules = [self.loss] if trunk is None else [self.loss, trunk]
        # Each parameter once: heads may live inside the trunk's model (FoRT holds its heads).
        unique = {id(p): p for m in modules for p in m.parameters() if p.requires_grad}
        params = list(unique.values())
        self.optimizer = torch.optim.AdamW(
            params,
            lr=cfg.lr,
            betas=cfg.betas,
            weight_decay=cfg.weight_decay,
            foreach=True,  # one fused update of every tensor: also on CPU, where it is not the default
        )
        self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
            self.optimizer, T_max=max(1, total_iterations), eta_min=cfg.lr * cfg.final_lr_ratio
        )
        self._params = params
        self._reduce_gradients = reduce_gradients

    @classmethod
    def shared(
        cls,
        operator: ActorValueOperator,
        config: PPOConfig,
        total_iterations: int,
        reduce_gradients: Callable[[Sequence[torch.nn.Parameter]], None] | None = None,
    ) -> PPOLearner:
        """A learner that runs ``operator``'s common trunk once per minibatch for both heads."""
        return cls(
            operator.get_policy_head(), operator.get_value_head(), config, total_iterations,
            reduce_gradients, trunk=operator.module[0],
        )  # fmt: skip

    def update(self, batch: TensorDictBase, *, critic_only: bool = False) -> dict[str, float]:
        """PPO on a [B, T] batch of whole episodes; returns mean losses and diagnostics.

        ``critic_only``: fit the value head alone (with a ``trunk``, as :meth:`shared` builds:
        the trunk runs without grad and only the value loss is minimised, so the trunk and the
        actor stay as they are), e.g. while a pretrained actor collects under a new reward, so
        that PPO's first advantages come from a critic of that reward, not of the one it was
        pretrained on."""
        cfg = self.config
        if batch.ndim != 2:
            raise ValueError(
                f"PPOLearner.update: expected a [B, T] batch, got batch_size {tuple(batch.batch_size)}"
            )
        prepare = getattr(self.trunk, "prepare", None)
        if prepare is not None:  # per-batch constant inputs, computed once (FoRTTrunk.prepare)
            prepare(batch)
        with torch.no_grad():
            self.advantage(batch)
        if cfg.minibatch_frames:
            buffer = frame_minibatches(batch, cfg.minibatch_frames)
        else:
            buffer = episode_minibatches(batch, cfg.minibatch_episodes)
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg.epochs):
            for minibatch in buffer:
                if self.trunk is not None:
                    with torch.no_grad() if critic_only else contextlib.nullcontext():
                        minibatch = self.trunk(minibatch)
                losses = self.loss(minibatch)
                total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
                if critic_only:
                    total = losses["loss_critic"]
                elif cfg.guide_coeff:
                    guide = self._guide_loss(minibatch)
                    total = total + cfg.guide_coeff * guide
                    sums["loss_guide"] = sums.get("loss_guide", 0.0) + float(guide.detach())
                grad_norm = gradient_step(
                    self.optimizer, total, self._params, cfg.max_grad_norm, self._reduce_gradients
                )
                for key in (
                    "loss_objective",
                    "loss_critic",
                    "loss_entropy",
                    "entropy",
                    "clip_fraction",
                    "kl_approx",
                ):
                    if key in losses.keys():
                        sums[key] = sums.get(key, 0.0) + float(losses[key].detach().mean())
                sums["grad_norm"] = sums.get("grad_norm", 0.0) + float(grad_norm)
                steps += 1
        self.scheduler.step()
        metrics = {k: v / max(steps, 1) for k, v in sums.items()}
        metrics["lr"] = self.optimizer.param_groups[0]["lr"]
        return metrics

    def _guide_loss(self, minibatch: TensorDictBase) -> torch.Tensor:
        """Mean negative log-likelihood of the teacher's actions under the current policy."""
        actor = self.loss.actor_network
        params = self.loss.actor_network_params
        with params.to_module(actor) if self.loss.functional else contextlib.nullcontext():
            dist = actor.get_dist(minibatch)
        nll = -dist.log_prob(minibatch.get(self.config.guide_key))
        weight = minibatch.get(self.config.guide_weight_key, None)
        if weight is None:
            return nll.mean()
        weight = weight.reshape(nll.shape).to(nll.dtype)
        return (weight * nll).sum() / weight.sum().clamp_min(1.0)

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])

"""Training: PPO for the eye (and, later, the BC-RL loop), checkpoints and logging."""

from eyerl.train.checkpoint import GeneratorState, make_checkpoint, restore
from eyerl.train.ppo import PPOConfig, PPOLearner

__all__ = ["GeneratorState", "PPOConfig", "PPOLearner", "make_checkpoint", "restore"]

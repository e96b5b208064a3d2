"""Rewards as TorchRL transforms, kept out of the environments so that training can swap them."""

from eyerl.rewards.search import AngleReward, TruncatedDistanceReward

__all__ = ["AngleReward", "TruncatedDistanceReward"]

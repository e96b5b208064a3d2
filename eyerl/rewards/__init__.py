"""Rewards as TorchRL transforms, kept out of the environments so that training can swap them."""

from eyerl.rewards.hand import ChunkPaths, HandReward, masked_path_distance
from eyerl.rewards.search import (
    AngleReward,
    ExactMatchBonus,
    GuideAction,
    TruncatedDistanceReward,
)

__all__ = [
    "AngleReward",
    "ChunkPaths",
    "ExactMatchBonus",
    "GuideAction",
    "HandReward",
    "TruncatedDistanceReward",
    "masked_path_distance",
]

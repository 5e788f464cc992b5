"""Reward models."""

from torch_irl.rewards.models import LinearReward, MLPReward

__all__ = ["LinearReward", "MLPReward"]

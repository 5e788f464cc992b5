"""Reward models."""

from torch_irl.rewards.models import LinearReward, MLPReward, check_reward_model

__all__ = ["LinearReward", "MLPReward", "check_reward_model"]

"""Demonstrations and rollouts."""

from torch_irl.data.demonstrations import FORMAT_VERSION, Demonstrations
from torch_irl.data.rollout import rollout

__all__ = ["FORMAT_VERSION", "Demonstrations", "rollout"]

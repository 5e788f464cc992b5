"""Worlds: gridworld, objectworld, drone delivery, the bus-engine replacement model,
Gymnasium toy-text, random MDPs."""

from torch_irl.envs.bus_engine import bus_engine
from torch_irl.envs.drone import drone_world
from torch_irl.envs.gridworld import gridworld
from torch_irl.envs.gym import from_gymnasium
from torch_irl.envs.objectworld import objectworld
from torch_irl.envs.random import random_mdp
from torch_irl.envs.world import World

__all__ = [
    "World",
    "bus_engine",
    "drone_world",
    "from_gymnasium",
    "gridworld",
    "objectworld",
    "random_mdp",
]

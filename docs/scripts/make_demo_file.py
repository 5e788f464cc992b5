"""Write configs/data/gridworld_demos.npz, the demonstrations of gridworld_demos_file.yaml:
100 trajectories of the soft-optimal (τ = 0.02) expert of gridworld_maxent.yaml's world.

    python docs/scripts/make_demo_file.py
"""

from __future__ import annotations

from pathlib import Path

import torch

from torch_irl import rollout, soft_value_iteration
from torch_irl.config import load_config
from torch_irl.experiment import build

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    config = load_config(ROOT / "configs" / "gridworld_maxent.yaml")
    world = build(config).world
    policy = soft_value_iteration(world.mdp, world.true_reward, temperature=0.02).policy
    demos = rollout(
        world.mdp, policy, 100, max_length=60, generator=torch.Generator().manual_seed(42)
    )
    demos.save(ROOT / "configs" / "data" / "gridworld_demos.npz")


if __name__ == "__main__":
    main()

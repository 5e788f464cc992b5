"""Write the world pictures used by docs/worlds/*.md into docs/images/.

python docs/scripts/make_figures.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import torch

from torch_irl import policy_iteration, soft_value_iteration, value_iteration
from torch_irl.data import rollout
from torch_irl.envs import drone_world, gridworld, objectworld
from torch_irl.envs.render import render_world

OUT = Path(__file__).resolve().parents[1] / "images"


def main() -> None:
    OUT.mkdir(exist_ok=True)
    grid = gridworld(layout=["S....", ".##..", "...#.", ".#...", "....G"], slip=0.1, step_cost=0.05)
    vi = value_iteration(grid.mdp, grid.true_reward)
    demos = rollout(
        grid.mdp, vi.policy, 5, max_length=30, generator=torch.Generator().manual_seed(0)
    )
    image = render_world(
        grid,
        values=vi.values,
        policy=vi.policy,
        trajectories=demos,
        title="gridworld: optimal values, policy and 5 rollouts",
    )
    matplotlib.image.imsave(OUT / "gridworld.png", image)

    world = objectworld(16, generator=torch.Generator().manual_seed(0))
    soft = soft_value_iteration(world.mdp, world.true_reward)
    image = render_world(
        world,
        values=world.true_reward,
        policy=soft.policy,
        title="objectworld 16x16: true reward, soft-optimal policy",
    )
    matplotlib.image.imsave(OUT / "objectworld.png", image)

    drone = drone_world()
    pi = policy_iteration(drone.mdp, drone.true_reward)
    for carrying in (0, 1):
        image = render_world(
            drone,
            values=pi.values,
            policy=pi.policy,
            carrying=carrying,
            title=f"drone world, carrying={carrying}: optimal value (minus cost-to-go), policy",
        )
        matplotlib.image.imsave(OUT / f"drone_carrying{carrying}.png", image)


if __name__ == "__main__":
    main()

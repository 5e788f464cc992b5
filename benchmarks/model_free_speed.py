"""Environment steps per second of the batched SARSA / Q-learning trainers.

Times ``fit()`` calls of SARSA and Q-learning (ε = 0.1, α = 0.25, episodes of at most
200 steps, about 200,000 environment steps each) on the default drone world (560 states) and
on random MDPs of 10⁵ and 10⁶ states (5 actions, 5 successors), for several numbers of
parallel episodes, and reports environment steps per second.

    python benchmarks/model_free_speed.py                    # ~3 minutes on 2 cores
    python benchmarks/model_free_speed.py --threads 1 --lanes 1 64 1024
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from torch_irl import SARSA, QLearning, TDConfig
from torch_irl.envs import World, drone_world, random_mdp


def rate(cls: type, world: World, lanes: int, steps: int) -> tuple[float, int]:
    """(environment steps per second, steps) of a ``fit()`` of about ``steps`` steps, in
    episodes of at most 200 steps (the trainer's construction is not timed)."""
    mdp = world.mdp if world.mdp.discount < 1 else world.mdp.replace(discount=0.99)
    config = TDConfig(
        epsilon=0.1,
        alpha=0.25,
        n_episodes=max(lanes, steps // 200),
        max_episode_steps=200,
        n_parallel=lanes,
    )
    trainer = cls(mdp, world.true_reward, config=config)  # not timed: O(S·A·K) set-up
    start = time.perf_counter()
    result = trainer.fit()
    return result.env_steps / (time.perf_counter() - start), result.env_steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lanes", type=int, nargs="+", default=[1, 16, 64, 256, 1024, 4096])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    worlds = {
        "drone (560 states)": drone_world(),
        "random 10^5 states": random_mdp(100_000, 5, 5, features="gaussian"),
        "random 10^6 states": random_mdp(1_000_000, 5, 5, features="gaussian"),
    }
    rows = []
    for name, world in worlds.items():
        for lanes in args.lanes:
            for cls in (SARSA, QLearning):
                per_second, steps = rate(cls, world, lanes, min(args.steps, 2_000 * lanes))
                row = {
                    "world": name,
                    "trainer": cls.__name__,
                    "lanes": lanes,
                    "env_steps": steps,
                    "steps_per_second": per_second,
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    print("| world | lanes | SARSA steps/s | Q-learning steps/s |")
    print("|---|---:|---:|---:|")
    for name in worlds:
        for lanes in args.lanes:
            got = {
                r["trainer"]: r["steps_per_second"]
                for r in rows
                if (r["world"], r["lanes"]) == (name, lanes)
            }
            print(f"| {name} | {lanes} | {got['SARSA']:,.0f} | {got['QLearning']:,.0f} |")


if __name__ == "__main__":
    main()

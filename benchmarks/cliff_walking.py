"""Sutton & Barto's cliff walking (Example 6.6, Figure 6.4): SARSA against Q-learning.

Gymnasium's CliffWalking (4×12, −1 a step, −100 and back to the start for the cliff, γ = 1),
ε = 0.1, α = 0.5, 500 episodes, one at a time (``n_parallel=1``, the sequential algorithms),
over several seeds: the return per episode during learning, and the return of the greedy
policy learned. Writes docs/images/cliff_walking.png and docs/cliff_walking.json.

    python benchmarks/cliff_walking.py --seeds 20              # ~2 minutes
    python benchmarks/cliff_walking.py --seeds 20 --lanes 10   # ten episodes side by side
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from torch_irl import SARSA, QLearning, TDConfig, rollout
from torch_irl.envs import from_gymnasium

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--lanes", type=int, default=1, help="parallel episodes (1: sequential)")
    args = parser.parse_args()
    world = from_gymnasium(gym.make("CliffWalking-v1"), discount=1.0)
    config = TDConfig(
        epsilon=0.1, alpha=0.5, n_episodes=500, max_episode_steps=10_000, n_parallel=args.lanes
    )
    curves, greedy = {}, {}
    for cls in (SARSA, QLearning):
        runs, walks = [], []
        for seed in range(args.seeds):
            result = cls(
                world.mdp,
                world.true_reward,
                config=config,
                generator=torch.Generator().manual_seed(seed),
            ).fit()
            runs.append(result.episode_returns.numpy())
            walk = rollout(
                world.mdp,
                result.policy,
                1,
                max_length=100,
                generator=torch.Generator().manual_seed(0),
            )
            s, a = walk.pairs()
            walks.append(
                float(world.true_reward[s, a].sum())
                if bool(world.mdp.terminal[walk.final_states()].all())
                else None
            )
        curves[cls.__name__] = np.mean(runs, axis=0)
        greedy[cls.__name__] = walks
        late = np.mean([r[100:].mean() for r in runs])
        print(f"{cls.__name__}: online return (episodes 100-500) {late:.1f}; greedy {walks}")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    kernel = np.ones(10) / 10
    for name, curve in curves.items():
        ax.plot(np.arange(10, 501), np.convolve(curve, kernel, mode="valid"), label=name)
    ax.set_ylim(-100, 0)
    ax.set_xlabel("episode")
    ax.set_ylabel("sum of rewards during the episode")
    ax.set_title(
        f"cliff walking, ε = 0.1, α = 0.5 (mean of {args.seeds} runs, 10-episode window)",
        fontsize=9,
    )
    ax.legend()
    fig.tight_layout()
    suffix = "" if args.lanes == 1 else f"_lanes{args.lanes}"
    fig.savefig(ROOT / "docs" / "images" / f"cliff_walking{suffix}.png")
    out = {
        "lanes": args.lanes,
        "online_return_100_500": {k: float(np.mean(v[100:])) for k, v in curves.items()},
        "greedy_returns": greedy,
    }
    (ROOT / "docs" / f"cliff_walking{suffix}.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""Steps per second of `MaxEntIRL.fit` on a small problem, where per-step overheads
(Python, validation, logging, metrics) rather than the planner's arithmetic set the pace.

A 5 × 5 gridworld (slip 0.1, a seeded normal reward per cell) with one-hot features, exact
expert visitation of the optimal soft policy, Adam, a fixed number of steps (tol = 0);
discounted (γ = 0.9, soft planner, warm starts) and finite horizon (H = 20), both taking
the compiled step of docs/algorithms/maxent.md#the-compiled-step. Both with the
compiled kernels and with the torch reference (`TORCH_IRL_KERNELS=torch`). The steps run
in `--repeats` chunks; the best chunk's rate and the median are reported (a shared machine's
noise only ever slows a chunk down). Prints a Markdown table and writes JSON.

    python benchmarks/maxent_overhead.py --steps 500
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch

from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, soft_value_iteration
from torch_irl.envs import gridworld
from torch_irl.planning.visitation import state_visitation
from torch_irl.trainers.maxent import ExpertVisitation


def steps_per_second(horizon: int | None, steps: int, repeats: int) -> tuple[float, float]:
    cells = torch.randn(5, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    world = gridworld(
        5,
        slip=0.1,
        cell_rewards=cells,
        discount=0.9 if horizon is None else 1.0,
        horizon=horizon,
    )
    mdp = world.mdp
    expert = soft_value_iteration(mdp, world.true_reward).policy
    demos = ExpertVisitation(visitation=state_visitation(mdp, expert), start=mdp.initial)
    cfg = MaxEntConfig(optimizer="adam", lr=0.05, max_steps=steps, tol=0.0)
    trainer = MaxEntIRL(mdp, world.features, LinearReward(mdp.n_states), demos, config=cfg)
    trainer.fit(steps=5)  # warm up (compilation, first allocations)
    chunk = (steps - 5) // repeats
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        trainer.fit(steps=chunk)
        rates.append(chunk / (time.perf_counter() - start))
    return max(rates), statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=5, help="chunks of the steps timed")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, float64, {args.steps} steps")
    print("| problem | kernels steps/s (best, median) | torch reference steps/s (best, median) |")
    print("|---|---:|---:|")
    rows = []
    for name, horizon in (("5×5 gridworld, γ = 0.9", None), ("5×5 gridworld, H = 20", 20)):
        fast = steps_per_second(horizon, args.steps, args.repeats)
        os.environ["TORCH_IRL_KERNELS"] = "torch"
        try:
            slow = steps_per_second(horizon, args.steps, args.repeats)
        finally:
            del os.environ["TORCH_IRL_KERNELS"]
        rows.append(
            {
                "problem": name,
                "kernels": fast[0],
                "kernels_median": fast[1],
                "torch": slow[0],
                "torch_median": slow[1],
            }
        )
        print(
            f"| {name} | {fast[0]:.0f} ({fast[1]:.0f}) | {slow[0]:.0f} ({slow[1]:.0f}) |",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "repeats": args.repeats, "rows": rows}, f)


if __name__ == "__main__":
    main()

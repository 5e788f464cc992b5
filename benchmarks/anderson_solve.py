"""An Anderson-accelerated soft solve and its gradient on mid-sized problems, where each
sweep is short and the work around it (the accelerated step, the stopping rule, the calls)
counts.

For each problem, a seeded reward (N(0, 0.5²) per state, 10 of them) and
`soft_value_iteration(mdp, r, solver="sweeps")` (Anderson acceleration, the default tol)
followed by the gradient of p₀·V (the adjoint solve, accelerated the same way), float64,
torch's default threads:

- the drone-delivery world (560 states, 5 actions, 6 successors) at γ = 0.98, the
  discount that `configs/drone_maxent.yaml` plans with;
- a 30 × 30 grid world with slip 0.2 and no terminal state at γ = 0.98;
- `random_mdp(2000, 4, 5)` at γ = 0.98.

It prints, per problem, the best of --rounds rounds (each the mean over the 10 rewards) of
the solve + gradient, the forward sweeps, and one plain soft sweep (`ops.soft_sweep`, the
median of 2,000) for scale. To compare two checkouts, run the script from each with
``PYTHONPATH`` set to the checkout, alternating. Writes JSON (--json).

    python benchmarks/anderson_solve.py --json docs/anderson_solve.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

import torch
from timing import median_seconds

import torch_irl
from torch_irl import ops, soft_value_iteration
from torch_irl.envs import drone_world, gridworld, random_mdp
from torch_irl.mdp import TabularMDP


def problems() -> dict[str, TabularMDP]:
    gen = torch.Generator().manual_seed(0)
    return {
        "drone world, 560 states": drone_world().mdp.replace(discount=0.98),
        "30 × 30 grid, slip 0.2": gridworld(30, slip=0.2, discount=0.98, goal_terminal=False).mdp,
        "random, 2,000 states": random_mdp(2000, 4, 5, discount=0.98, generator=gen).mdp,
    }


def measure(mdp: TabularMDP, rounds: int) -> dict[str, Any]:
    gen = torch.Generator().manual_seed(1)
    rewards = [
        0.5 * torch.randn(mdp.n_states, generator=gen, dtype=torch.float64) for _ in range(10)
    ]
    sweeps = []

    def solve_all() -> None:
        sweeps.clear()
        for reward in rewards:
            r = reward.clone().requires_grad_()
            result = soft_value_iteration(mdp, r, solver="sweeps")
            (result.values * mdp.initial).sum().backward()
            sweeps.append(result.n_iters)

    solve_all()  # (compilation)
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        solve_all()
        best = min(best, (time.perf_counter() - start) / len(rewards))
    r = mdp.check_reward(rewards[0]).contiguous()
    v = torch.zeros(mdp.n_states, dtype=torch.float64)
    out = torch.empty_like(v)
    sweep = median_seconds(lambda: ops.soft_sweep(mdp, r, v, 1.0, out), 2000)
    return {
        "states": mdp.n_states,
        "entries": mdp.next_state.numel(),
        "solve_and_gradient_s": best,
        "forward_sweeps": sum(sweeps) / len(sweeps),
        "plain_sweep_s": sweep,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    results = {name: measure(mdp, args.rounds) for name, mdp in problems().items()}
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor()}")
    print("| problem | entries | solve + gradient | forward sweeps | one plain sweep |")
    print("|---|---:|---:|---:|---:|")
    for name, row in results.items():
        print(
            f"| {name} | {row['entries']:,} | {row['solve_and_gradient_s'] * 1e3:.1f} ms "
            f"| {row['forward_sweeps']:.0f} | {row['plain_sweep_s'] * 1e6:.0f} µs |"
        )
    if args.json:
        meta = {"torch": torch.__version__, "threads": torch.get_num_threads()}
        meta["torch_irl"] = torch_irl.__version__
        tmp = f"{args.json}.tmp"  # (written whole, then moved into place)
        with open(tmp, "w") as f:
            json.dump({"meta": meta, "results": results}, f, indent=2)
        os.replace(tmp, args.json)


if __name__ == "__main__":
    main()

"""End to end: plan on Sutton & Barto's 5×5 gridworld (Example 3.5) with every planner.

Run with ``.venv/bin/python examples/plan_gridworld.py``. Prints the optimal values
from value iteration and policy iteration, the soft values and policy, and checks the
gradient identity ∂(p₀·V_soft)/∂r = state-action visitation of the soft-optimal policy.
"""

from __future__ import annotations

import time

import torch

import torch_irl

ARROWS = "↑↓→←"


def sutton_barto_gridworld() -> tuple[torch_irl.TabularMDP, torch.Tensor]:
    """5×5 grid; every move from A=(0,1) jumps to (4,1) with +10, from B=(0,3) to (2,3) with
    +5; a move off the grid stays with −1; γ = 0.9."""
    n, moves = 5, [(-1, 0), (1, 0), (0, 1), (0, -1)]
    rows, cols = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    rows, cols = rows.reshape(-1, 1), cols.reshape(-1, 1)
    dr = torch.tensor([m[0] for m in moves])
    dc = torch.tensor([m[1] for m in moves])
    r2, c2 = rows + dr, cols + dc
    inside = (r2 >= 0) & (r2 < n) & (c2 >= 0) & (c2 < n)
    here = (rows * n + cols).expand(-1, 4)
    nxt = torch.where(inside, r2 * n + c2, here)
    reward = torch.where(inside, 0.0, -1.0).to(torch.float64)
    nxt[1], reward[1] = 4 * n + 1, 10.0  # A → A'
    nxt[3], reward[3] = 2 * n + 3, 5.0  # B → B'
    prob = torch.ones(n * n, 4, 1, dtype=torch.float64)
    start = torch.full((n * n,), 1.0 / (n * n), dtype=torch.float64)
    return torch_irl.TabularMDP(nxt[..., None], prob, start, discount=0.9), reward


def show(title: str, values: torch.Tensor) -> None:
    print(title)
    for row in values.reshape(5, 5).tolist():
        print("  " + " ".join(f"{v:6.1f}" for v in row))


def main() -> None:
    mdp, reward = sutton_barto_gridworld()
    print(mdp)
    vi = torch_irl.value_iteration(mdp, reward)
    pi = torch_irl.policy_iteration(mdp, reward)
    show(f"value iteration ({vi.n_iters} sweeps), optimal V:", vi.values)
    print(
        f"policy iteration: {pi.n_iters} improvements, "
        f"max |V_VI - V_PI| = {float((vi.values - pi.values).abs().max()):.2e}"
    )
    arrows = [ARROWS[a] for a in pi.policy.argmax(-1).tolist()]
    print(
        "greedy policy:\n" + "\n".join("  " + " ".join(arrows[i : i + 5]) for i in range(0, 25, 5))
    )

    r = reward.clone().requires_grad_()
    start = time.perf_counter()
    soft = torch_irl.soft_value_iteration(mdp, r, temperature=1.0)
    (mdp.initial @ soft.values).backward()
    elapsed = time.perf_counter() - start
    show(f"soft value iteration (τ = 1, {soft.n_iters} sweeps), V_soft:", soft.values.detach())
    visitation = torch_irl.state_visitation(mdp, soft.policy.detach(), state_action=True)
    gap = float((r.grad - visitation).abs().max())
    print(
        f"gradient identity: max |dV/dr - visitation| = {gap:.2e} "
        f"(forward + backward {1e3 * elapsed:.1f} ms)"
    )
    if gap > 1e-8:
        raise SystemExit("gradient identity failed")


if __name__ == "__main__":
    main()

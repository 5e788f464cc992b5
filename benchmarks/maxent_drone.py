"""MaxEnt IRL on the drone-delivery world: does a linear reward over the documented drone
features recover a policy that delivers as often as the expert?

The expert is the optimal policy of policy iteration (as in the case study); 500
demonstrations from uniform random starts (about as many samples as the study's 9000). The
learner plans on the same world with discount 0.98 (soft value iteration of a shortest path
diverges for rewards that pay for wandering; a discount keeps it finite); success is measured
on the original world, from uniform random starts, within 200 steps.

    python benchmarks/maxent_drone.py --seeds 3
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, policy_iteration, rollout
from torch_irl.envs import drone_world
from torch_irl.metrics import SuccessStats, policy_agreement, success_rate


def run(seed: int, n_demos: int, steps: int, temperature: float) -> dict[str, float]:
    world = drone_world(generator=torch.Generator().manual_seed(seed))
    expert = policy_iteration(world.mdp, world.true_reward).policy
    gen = torch.Generator().manual_seed(100 + seed)
    demos = rollout(world.mdp, expert, n_demos, max_length=400, generator=gen)
    learn = world.mdp.replace(discount=0.98)
    model = LinearReward(world.features.shape[1], bias=True)
    cfg = MaxEntConfig(
        temperature=temperature, optimizer="adam", lr=0.05, max_steps=steps, tol=1e-3
    )
    start = time.perf_counter()
    result = MaxEntIRL(learn, world.features, model, demos, config=cfg).fit()
    seconds = time.perf_counter() - start

    def rate(policy: torch.Tensor) -> SuccessStats:
        return success_rate(
            world.mdp,
            policy,
            n_episodes=2000,
            max_length=200,
            generator=torch.Generator().manual_seed(7),
            failure=world.info["failure"],
        )

    ex, le = rate(expert), rate(result.policy)
    return {
        "seed": seed,
        "expert_success": ex.success_rate,
        "learned_success": le.success_rate,
        "expert_length": ex.mean_length,
        "learned_length": le.mean_length,
        "expert_failures": ex.mean_failures,
        "learned_failures": le.mean_failures,
        "agreement": policy_agreement(result.policy, expert, mdp=world.mdp),
        "samples": float(demos.lengths.sum()),
        "steps": float(result.n_steps),
        "seconds": seconds,
        "theta": [round(float(x), 3) for x in model.weight.detach()]
        + [round(float(model.bias.detach()), 3)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--demos", type=int, default=500)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--temperature", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [run(s, args.demos, args.steps, args.temperature) for s in range(args.seeds)]
    for row in rows:
        print(json.dumps(row))
    print(
        "| map seed | success (expert / MaxEnt) | steps per episode | crashes + hits per episode "
        "| action agreement | demo samples |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['seed']} | {100 * r['expert_success']:.1f}% / {100 * r['learned_success']:.1f}% "
            f"| {r['expert_length']:.1f} / {r['learned_length']:.1f} "
            f"| {r['expert_failures']:.3f} / {r['learned_failures']:.3f} "
            f"| {100 * r['agreement']:.1f}% | {int(r['samples'])} |"
        )


if __name__ == "__main__":
    main()

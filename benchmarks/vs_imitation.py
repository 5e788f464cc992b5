"""torch_irl against imitation's tabular MCE IRL, on the same MDP with the same answer.

imitation (https://github.com/HumanCompatibleAI/imitation, `imitation.algorithms.mce_irl`)
plans on a dense (S, A, S) NumPy table with a finite horizon. Both sides get a slippery
gridworld (slip 0.2, 5 actions, no terminal state, γ = 1, horizon H = 50) and a state
reward, in float64:

1. Soft value iteration + visitation: `soft_value_iteration` + `state_visitation` against
   `mce_partition_fh` + `mce_occupancy_measures`. The values V_0 and the visitation must
   agree to 1e-6 (imitation's cumulative occupancy also counts the distribution after the
   last decision, D_H, which torch_irl's visitation, a count of decisions, leaves out; it
   is subtracted before comparing).
2. A MaxEnt IRL fit: `MaxEntIRL` (soft planner, one-hot linear reward, Adam) against
   `MCEIRL` (a linear reward net on one-hot observations, Adam), the same number of steps,
   each given the exact expert occupancy in its own convention; time per step (each fit in
   a process of its own, the two alternating over --rounds rounds; each side's median
   round counts), and each side's final visitation gap.

imitation is not a dependency of torch_irl: install it in a separate environment, as
benchmarks/requirements-imitation.txt says, then

    python benchmarks/vs_imitation.py --sides 64 128 --fit-side 32 --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from importlib.metadata import version
from typing import Any

import numpy as np
import torch
from imitation.algorithms import mce_irl
from imitation.rewards import reward_nets
from seals import base_envs

from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, soft_value_iteration
from torch_irl.envs import gridworld
from torch_irl.planning.visitation import state_visitation
from torch_irl.trainers.maxent import ExpertVisitation

HORIZON = 50


def world(side: int):
    return gridworld(side, slip=0.2, discount=1.0, horizon=HORIZON, goal_terminal=False)


def peer_env(mdp) -> base_envs.TabularModelPOMDP:
    n = mdp.n_states
    return base_envs.TabularModelPOMDP(
        transition_matrix=mdp.to_dense().numpy(),
        observation_matrix=np.eye(n),
        reward_matrix=np.zeros(n),
        horizon=HORIZON,
        initial_state_dist=mdp.initial.numpy(),
    )


def planner(side: int, repeats: int) -> dict[str, float]:
    mdp = world(side).mdp
    reward = torch.randn(mdp.n_states, generator=torch.Generator().manual_seed(0)).double()

    def ours() -> tuple[torch.Tensor, torch.Tensor]:
        res = soft_value_iteration(mdp, reward)
        return res.values[0], state_visitation(mdp, res.policy)

    ours()  # warm up (compilation)
    start = time.perf_counter()
    for _ in range(repeats):
        values, visitation = ours()
    ours_s = (time.perf_counter() - start) / repeats

    env = peer_env(mdp)
    r = reward.numpy()
    start = time.perf_counter()
    peer_v, _, pi = mce_irl.mce_partition_fh(env, reward=r)
    per_t, cumulative = mce_irl.mce_occupancy_measures(env, reward=r, pi=pi)
    peer_s = time.perf_counter() - start
    v_err = float(np.abs(values.numpy() - peer_v[0]).max())
    d_err = float(np.abs(visitation.numpy() - (cumulative - per_t[HORIZON])).max())
    assert v_err <= 1e-6 and d_err <= 1e-6, (v_err, d_err)
    return {
        "side": side,
        "states": mdp.n_states,
        "torch_irl_s": ours_s,
        "imitation_s": peer_s,
        "speedup": peer_s / ours_s,
        "max_value_difference": v_err,
        "max_visitation_difference": d_err,
    }


def one_fit(side: int, steps: int, lr: float, who: str) -> dict[str, float]:
    """One side's fit of ``steps`` steps: seconds per step (torch_irl's first two steps,
    which compile, untimed; imitation's train() plans once more as it returns, about 1% of
    its time), and the final visitation gap."""
    w = world(side)
    mdp = w.mdp
    true = torch.randn(mdp.n_states, generator=torch.Generator().manual_seed(1)).double()
    if who == "torch_irl":
        expert = soft_value_iteration(mdp, true).policy
        mu = state_visitation(mdp, expert)
        cfg = MaxEntConfig(optimizer="adam", lr=lr, max_steps=steps, tol=0.0)
        demos = ExpertVisitation(visitation=mu, start=mdp.initial)
        trainer = MaxEntIRL(mdp, w.features, LinearReward(mdp.n_states), demos, config=cfg)
        trainer.fit(steps=2)  # warm up (compilation); the other steps are timed
        start = time.perf_counter()
        result = trainer.fit()
        seconds = (time.perf_counter() - start) / (steps - 2)
        return {"step_s": seconds, "final_gap_linf": result.history[-1]["irl/visitation_gap_linf"]}
    env = peer_env(mdp)
    _, peer_mu = mce_irl.mce_occupancy_measures(env, reward=true.numpy())
    torch.manual_seed(0)
    net = reward_nets.BasicRewardNet(
        env.observation_space, env.action_space, use_action=False, hid_sizes=[]
    ).double()
    peer = mce_irl.MCEIRL(
        peer_mu,
        env,
        net,
        rng=np.random.default_rng(0),
        optimizer_kwargs={"lr": lr},
        linf_eps=0.0,
        grad_l2_eps=0.0,
        log_interval=None,
    )
    start = time.perf_counter()
    visitation = peer.train(max_iter=steps)
    seconds = (time.perf_counter() - start) / steps
    return {"step_s": seconds, "final_gap_linf": float(np.abs(visitation - peer_mu).max())}


def fit(side: int, steps: int, lr: float, rounds: int, threads: int) -> dict[str, Any]:
    """Both fits in ``rounds`` alternating rounds, each fit in a process of its own (as a
    user runs it, and so that one side's idle thread pools never slow the other); the time
    per step is each side's median over the rounds."""
    runs: dict[str, list[dict[str, float]]] = {"torch_irl": [], "imitation": []}
    for _ in range(rounds):
        for who in runs:
            command = [sys.executable, __file__, "--one-fit", who, "--fit-side", str(side)]
            command += ["--steps", str(steps), "--lr", str(lr), "--threads", str(threads)]
            out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
            runs[who].append(json.loads(out.strip().splitlines()[-1]))
    ours = [r["step_s"] for r in runs["torch_irl"]]
    peer = [r["step_s"] for r in runs["imitation"]]
    ours_step, peer_step = float(np.median(ours)), float(np.median(peer))
    return {
        "side": side,
        "states": side * side,
        "steps": steps,
        "rounds": rounds,
        "torch_irl_step_s": ours_step,
        "imitation_step_s": peer_step,
        "torch_irl_round_step_s": ours,
        "imitation_round_step_s": peer,
        "speedup": peer_step / ours_step,
        "round_speedups": [p / o for p, o in zip(peer, ours, strict=True)],
        "torch_irl_final_gap_linf": runs["torch_irl"][-1]["final_gap_linf"],
        "imitation_final_gap_linf": runs["imitation"][-1]["final_gap_linf"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sides", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--fit-side", type=int, default=32)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of the fits")
    parser.add_argument("--one-fit", choices=["torch_irl", "imitation"], help=argparse.SUPPRESS)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.one_fit:  # a child process: one side's fit
        print(json.dumps(one_fit(args.fit_side, args.steps, args.lr, args.one_fit)))
        return
    versions = {p: version(p) for p in ("torch", "imitation", "seals", "numpy")}
    print(", ".join(f"{p} {v}" for p, v in versions.items()), f"{args.threads} threads")
    print(f"| grid | S | torch_irl s | imitation s | speed-up | max diff V, D | (H = {HORIZON})")
    print("|---|---:|---:|---:|---:|---|")
    plans = []
    for side in args.sides:
        row = planner(side, args.repeats)
        plans.append(row)
        print(
            f"| {side}×{side} | {row['states']:,} | {row['torch_irl_s']:.4f} | "
            f"{row['imitation_s']:.2f} | {row['speedup']:.0f}× | "
            f"{row['max_value_difference']:.1e}, {row['max_visitation_difference']:.1e} |",
            flush=True,
        )
    row = fit(args.fit_side, args.steps, args.lr, args.rounds, args.threads)
    print(f"\nMaxEnt fit, {args.fit_side}×{args.fit_side}, {args.steps} Adam steps (lr {args.lr})")
    print("| | s/step | final visitation gap (L∞) |")
    print("|---|---:|---:|")
    print(f"| torch_irl | {row['torch_irl_step_s']:.4f} | {row['torch_irl_final_gap_linf']:.2e} |")
    print(f"| imitation | {row['imitation_step_s']:.4f} | {row['imitation_final_gap_linf']:.2e} |")
    spread = ", ".join(f"{x:.0f}" for x in row["round_speedups"])
    print(f"speed-up per step: {row['speedup']:.0f}× (rounds: {spread})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"versions": versions, "planner": plans, "fit": row}, f)


if __name__ == "__main__":
    main()

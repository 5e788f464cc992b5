"""A complete MaxEnt IRL fit against the number of states, up to a 1000 × 1000 gridworld.

Each size is a slippery gridworld (slip 0.2, 5 actions, up to 5 successors, discount 0.95)
with 16 macro-cell features (a 4 × 4 partition of the grid). The expert's visitation is
exact: the soft-optimal policy of a reward linear in the features (seeded weights), its
discounted occupancy from the uniform start. The learner is `MaxEntIRL` with a linear reward
on the same features, Adam (lr 0.05), 100 steps, planner tolerance 1e-6, warm starts on,
float64. Each size runs in its own process, so that its peak memory (maximum resident set
size) is its own. Prints a Markdown table and writes JSON (and, with --figure, a plot of
the time per step against S).

    python benchmarks/maxent_scale.py --sides 32 100 316 1000 --json out.json --figure t.png
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time

import torch

from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, soft_value_iteration
from torch_irl.envs import gridworld
from torch_irl.planning.visitation import state_visitation
from torch_irl.trainers.maxent import ExpertVisitation


def fit(side: int, steps: int, threads: int) -> dict[str, float]:
    torch.set_num_threads(threads)
    start = time.perf_counter()
    world = gridworld(side, slip=0.2, discount=0.95, macro_cells=4, dtype=torch.float64)
    mdp, features = world.mdp, world.features
    weights = torch.randn(16, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    expert = soft_value_iteration(mdp, features @ weights, tol=1e-10).policy
    mu = state_visitation(mdp, expert, method="iterative", tol=1e-10)
    demos = ExpertVisitation(visitation=mu, start=mdp.initial)
    setup = time.perf_counter() - start

    cfg = MaxEntConfig(optimizer="adam", lr=0.05, max_steps=steps, tol=0.0, planner_tol=1e-6)
    model = LinearReward(16)
    trainer = MaxEntIRL(mdp, features, model, demos, config=cfg)
    start = time.perf_counter()
    result = trainer.fit()
    seconds = time.perf_counter() - start
    history = result.history
    forward = [h["planner/n_iters"] for h in history]
    adjoint = [h["planner/adjoint_iters"] for h in history]
    return {
        "side": side,
        "states": mdp.n_states,
        "entries": mdp.n_states * mdp.n_actions * mdp.n_successors,
        "steps": len(history),
        "setup_seconds": setup,
        "fit_seconds": seconds,
        "seconds_per_step": seconds / len(history),
        "forward_sweeps_first": forward[0],
        "forward_sweeps_mean": sum(forward) / len(forward),
        "adjoint_sweeps_first": adjoint[0],
        "adjoint_sweeps_mean": sum(adjoint) / len(adjoint),
        "gap_first": history[0]["irl/visitation_gap_l1"],
        "gap_last": history[-1]["irl/visitation_gap_l1"],
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sides", type=int, nargs="+", default=[32, 100, 316, 1000])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--figure", help="write the time-per-step plot here (PNG)")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # a child process
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(fit(args.one, args.steps, args.threads)))
        return

    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} threads, float64, {args.steps} steps"
    )
    print(
        "| S | s/step | fit s | sweeps/step fwd (first) | adjoint (first) | gap L1 first → last "
        "| peak GiB |"
    )
    print("|---:|---:|---:|---:|---:|---|---:|")
    rows = []
    for side in args.sides:
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(side), "--steps", str(args.steps),
             "--threads", str(args.threads)],
            check=True, capture_output=True, text=True,
        ).stdout  # fmt: skip
        row = json.loads(out.strip().splitlines()[-1])
        rows.append(row)
        print(
            f"| {row['states']:,} | {row['seconds_per_step']:.3f} | {row['fit_seconds']:.1f} | "
            f"{row['forward_sweeps_mean']:.0f} ({row['forward_sweeps_first']:.0f}) | "
            f"{row['adjoint_sweeps_mean']:.0f} ({row['adjoint_sweeps_first']:.0f}) | "
            f"{row['gap_first']:.3f} → {row['gap_last']:.4f} | {row['peak_rss_gib']:.2f} |",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "torch": torch.__version__, "rows": rows}, f)
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        s = [r["states"] for r in rows]
        ax.loglog(s, [r["seconds_per_step"] for r in rows], "o-", label="measured")
        per_entry_sweep = rows[-1]["seconds_per_step"] / (
            rows[-1]["entries"]
            * (rows[-1]["forward_sweeps_mean"] + rows[-1]["adjoint_sweeps_mean"])
        )
        ax.loglog(
            s,
            [per_entry_sweep * r["entries"] * (r["forward_sweeps_mean"] + r["adjoint_sweeps_mean"])
             for r in rows],
            "--", color="grey", label="∝ S·A·K × sweeps",
        )  # fmt: skip
        ax.set_xlabel("states S")
        ax.set_ylabel("seconds per MaxEnt step")
        ax.set_title(f"MaxEnt step time, slippery gridworld, {args.threads} threads")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)


if __name__ == "__main__":
    main()

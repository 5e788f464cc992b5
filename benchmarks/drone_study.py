"""The drone-delivery study (EC503 case study), with the numbers the original left out.

On drone maps drawn with seeds 0 (the default world), 1 and 2, each method runs from its
shipped config (the same code as ``python train.py CONFIG``, built around the map):

- policy iteration on the true model (the expert);
- SARSA with the study's hyper-parameters (γ = 0.75), and with γ = 1;
- SARSA from expert (N = 100 expert trajectories);
- the RBF logistic apprenticeship learner from 500 expert trajectories, on coordinates, and
  on raw state indices with the study's kernel width (the encoding its code also uses,
  docs/drone_study.md#the-studys-text-its-code-and-this-library);
- MaxEnt IRL from the same 500 trajectories.

Each learned policy is measured exactly on the true model, from uniform random starts: the
probability of delivering within 200 steps, of delivering within 200 steps without a crash
or a hit, the expected cost of the 200-step episode against the optimal policy's, and the
share of states where its most likely action is the expert's (all, and weighted by the
expert's visitation); with the wall time of learning and the samples or environment steps
it used. Then the apprenticeship learner's success and agreement as the number of expert
trajectories grows. Results go to docs/drone_study.json and the figures to docs/images/:
each policy on the first map, SARSA's learning curve and the apprenticeship learner's
validation curve there, and the learner's scaling.

    python benchmarks/drone_study.py                  # the whole study (~40 min, 2 cores)
    python benchmarks/drone_study.py --maps 0 --scaling 10 100 --scaling-seeds 1   # a taste
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from torch_irl import policy_evaluation, policy_iteration, state_visitation
from torch_irl.config import load_config
from torch_irl.envs import World, drone_world
from torch_irl.envs.render import render_world
from torch_irl.experiment import build
from torch_irl.experiment.evaluate import acting_policy
from torch_irl.metrics import expected_return, policy_agreement, success_probability
from torch_irl.plots import save_png

ROOT = Path(__file__).resolve().parents[1]
LIMIT = 200
#: Methods whose trainer figures are kept (from the first map), and the file prefix.
FIGURES = {
    "SARSA (γ = 0.75, the study's)": "sarsa",
    "apprenticeship, coordinates": "apprenticeship",
}
ALL_DEMOS = ["expert.n_demos=500", "expert.validation_fraction=0"]
METHODS = {
    "SARSA (γ = 0.75, the study's)": ("drone_sarsa", []),
    "SARSA (γ = 1)": ("drone_sarsa", ["learner.discount=1.0"]),
    "SARSA from expert (N = 100)": (
        "drone_sarsa_from_expert",
        ["expert.n_demos=100", "expert.validation_fraction=0"],
    ),
    "apprenticeship, coordinates": ("drone_apprenticeship", ALL_DEMOS),
    "apprenticeship, state indices (the study's c)": (
        "drone_apprenticeship",
        # Its features cannot express the policy (the training loss stalls at 1.38 against
        # 1.56 for θ = 0, for any regulariser); 50 Newton steps a point say as much.
        [*ALL_DEMOS, "features.encoding=index", "trainer.max_iters=50"],
    ),
    "MaxEnt IRL": ("drone_maxent", ALL_DEMOS),
}


def measure(world: World, policy: torch.Tensor, expert: torch.Tensor) -> dict[str, float]:
    """Exact success, crash-free success, capped cost and agreement with the expert."""
    mdp = world.mdp
    capped = mdp.replace(horizon=LIMIT)
    return {
        "success": success_probability(mdp, policy, max_length=LIMIT),
        "crash_free": success_probability(
            mdp,
            policy,
            max_length=LIMIT,
            failure=world.info["failure"],
            failure_state=world.info["failure_state"],
        ),
        "cost": -expected_return(capped, world.true_reward, policy),
        "agreement": policy_agreement(policy, expert, mdp=mdp),
        "agreement_visited": policy_agreement(
            policy, expert, mdp=mdp, weights=state_visitation(mdp, expert)
        ),
    }


def learn(
    config: str, overrides: list[str], world: World
) -> tuple[torch.Tensor, dict, dict[str, np.ndarray]]:
    """Run one shipped config around ``world``: the acting policy, what it used, and the
    trainer's figures."""
    setup = build(load_config(ROOT / "configs" / f"{config}.yaml", overrides), world=world)
    start = time.perf_counter()
    result = setup.trainer.fit()
    seconds = time.perf_counter() - start
    env_steps = getattr(result, "env_steps", None)
    used = (
        {"env_steps": env_steps}
        if env_steps is not None
        else {"samples": int(setup.train_demos.lengths.sum())}
    )
    return acting_policy(setup, result), {"seconds": seconds, **used}, setup.trainer.figures()


def picture(world: World, policy: torch.Tensor, title: str, path: Path) -> None:
    """The policy's most likely actions over its expected cost to deliver (200-step cap)."""
    from matplotlib.figure import Figure

    capped = world.mdp.replace(horizon=LIMIT)
    cost = -policy_evaluation(capped, world.true_reward, policy).values[0]
    fig = Figure(figsize=(11, 4.2), dpi=100)
    for layer in (0, 1):
        ax = fig.add_subplot(1, 2, layer + 1)
        ax.imshow(render_world(world, values=cost, policy=policy, carrying=layer))
        ax.set_axis_off()
        package = "with" if layer else "without"
        ax.set_title(f"{title}: {package} the package (cost to deliver)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def scaling_figure(rows: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    ns = sorted({r["n_demos"] for r in rows})
    fig = Figure(figsize=(6.4, 3.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    for key, label in (
        ("success", "delivers within 200 steps"),
        ("crash_free", "delivers without a crash"),
        ("agreement", "agrees with the expert (all states)"),
        ("agreement_visited", "agrees with the expert (visited states)"),
    ):
        mean = [np.mean([r[key] for r in rows if r["n_demos"] == n]) for n in ns]
        err = [np.std([r[key] for r in rows if r["n_demos"] == n]) for n in ns]
        ax.errorbar(ns, mean, yerr=err, marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_xlabel("expert trajectories")
    ax.set_ylim(0, 1.02)
    ax.set_title("apprenticeship learner on the default drone map", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--maps", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--scaling", type=int, nargs="*", default=[10, 20, 50, 100, 200, 500, 1000])
    parser.add_argument("--scaling-seeds", type=int, default=3)
    parser.add_argument(
        "--methods",
        nargs="*",
        help="re-run only the methods whose names contain one of these words (e.g. "
        "apprenticeship); the other rows of --out are kept as they are",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "drone_study.json")
    parser.add_argument("--figures", type=Path, default=ROOT / "docs" / "images")
    args = parser.parse_args()
    torch.set_num_threads(1)
    table, scaling = [], []
    for seed in args.maps:
        world = drone_world(generator=torch.Generator().manual_seed(seed))
        start = time.perf_counter()
        expert = policy_iteration(world.mdp, world.true_reward).policy
        seconds = time.perf_counter() - start
        rows = [("policy iteration (expert)", expert, {"seconds": seconds})]
        for name, (config, overrides) in METHODS.items():
            if args.methods and not any(word in name for word in args.methods):
                continue
            policy, used, figures = learn(config, [*overrides, f"seed={seed}"], world)
            rows.append((name, policy, used))
            if seed == args.maps[0] and name in FIGURES:  # the study's Figs. 4.2 and 4.5
                for tag, image in figures.items():
                    save_png(args.figures / f"{FIGURES[name]}_{tag}.png", image)
        for name, policy, used in rows:
            row = {"map": seed, "method": name, **measure(world, policy, expert), **used}
            table.append(row)
            print(json.dumps(row), flush=True)
            if seed == args.maps[0]:
                slug = name.split(" (")[0].split(",")[0].replace(" ", "_").lower()
                slug += "_index" if "indices" in name else ""
                slug += "_gamma1" if "γ = 1" in name else ""
                picture(world, policy, name, args.figures / f"drone_{slug}.png")
    world = drone_world(generator=torch.Generator().manual_seed(args.maps[0]))
    expert = policy_iteration(world.mdp, world.true_reward).policy
    for n in args.scaling:
        for rep in range(args.scaling_seeds):
            overrides = [f"expert.n_demos={n}", "expert.validation_fraction=0", f"seed={rep}"]
            policy, used, _ = learn("drone_apprenticeship", overrides, world)
            row = {"n_demos": n, "rep": rep, **measure(world, policy, expert), **used}
            scaling.append(row)
            print(json.dumps(row), flush=True)
    if scaling:
        scaling_figure(scaling, args.figures / "apprenticeship_scaling.png")
    if args.methods and args.out.is_file():  # keep the rows of the methods not re-run
        earlier = json.loads(args.out.read_text())
        rerun = {(r["map"], r["method"]) for r in table}
        known = {*METHODS, "policy iteration (expert)"}  # rows of renamed methods go
        kept = [
            r
            for r in earlier["table"]
            if (r["map"], r["method"]) not in rerun and r["method"] in known
        ]
        table = sorted(
            kept + table,
            key=lambda r: (
                r["map"],
                [*METHODS, r["method"]].index(r["method"])
                if not r["method"].startswith("policy")
                else -1,
            ),
        )
        scaling = scaling or earlier["scaling"]
    args.out.write_text(json.dumps({"table": table, "scaling": scaling}, indent=1) + "\n")
    header = "| map | method | success | crash-free | cost (optimal) | agreement (visited) | time |"
    print(header + " used |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    optimal = {r["map"]: r["cost"] for r in table if r["method"].startswith("policy")}
    for r in table:
        used = (
            f"{r['env_steps']:,} steps" if "env_steps" in r else f"{r.get('samples', 0):,} samples"
        )
        if r["method"].startswith("policy"):
            used = "the model"
        print(
            f"| {r['map']} | {r['method']} | {100 * r['success']:.1f}% | "
            f"{100 * r['crash_free']:.1f}% | {r['cost']:.1f} ({optimal[r['map']]:.1f}) | "
            f"{100 * r['agreement']:.1f}% ({100 * r['agreement_visited']:.1f}%) | "
            f"{r['seconds']:.1f} s | {used} |"
        )


if __name__ == "__main__":
    main()

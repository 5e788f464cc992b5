"""The evaluation's reach metrics: the share of states from which the learned policy gets to
the goal, its trap states in the run directory, and the exact success and crash-free rates,
against a dense backward recursion written here."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch
import yaml
from conftest import as_numpy

from torch_irl import PlanningWarning
from torch_irl.config import config_to_dict, parse_config
from torch_irl.experiment import build, evaluate, train_main

LAYOUT = ["P..S", ".T.D", "B..."]


def _config(wind=0.2, **evaluation):
    return parse_config(
        {
            "world": {"kind": "drone", "layout": LAYOUT, "wind": wind},
            "expert": {"policy": "optimal", "n_demos": 10, "max_length": 40},
            "features": {"kind": "kernel", "waypoint_every": 1},
            "trainer": {"name": "apprenticeship", "bounds": [0.0, 1.0]},
            "evaluation": {"n_episodes": 50, "max_length": 30, **evaluation},
        }
    )


@dataclass(frozen=True)
class _Fixed:
    """A result with a given policy (what any trainer hands the evaluation)."""

    policy: torch.Tensor
    reward: torch.Tensor | None = None
    converged: bool = True
    n_steps: int = 0
    metrics: dict = field(default_factory=dict)
    status: str = ""
    warnings: tuple = ()


def _reach(dense, pi, terminal, limit, fail=None, fail_state=0):
    clean = dense.copy()
    if fail is not None:
        clean[:, :, fail_state] -= fail
    h = terminal.astype(float)
    for _ in range(limit):
        h = np.where(terminal, 1.0, np.einsum("sa,sat,t->s", pi, clean, h))
    return h


def test_reach_share_trap_states_and_exact_rates_against_a_dense_recursion():
    setup = build(_config())
    world, mdp = setup.world, setup.world.mdp
    # The expert everywhere, except that with the package the drone hovers: from every
    # carrying state but the drop-off it never arrives.
    policy = setup.expert_policy.clone()
    carrying = world.coords[:, 2] == 1
    policy[carrying] = 0.0
    policy[carrying, 4] = 1.0
    evaluation = evaluate(setup, _Fixed(policy))
    dense, pi, terminal = as_numpy(mdp.to_dense()), as_numpy(policy), as_numpy(mdp.terminal)
    reach = _reach(dense, pi, terminal, 30)
    live = ~terminal
    trapped = live & (reach < 0.5)
    assert trapped.sum() > 0
    m = evaluation.metrics
    assert m["eval/trap_states"] == trapped.sum()
    assert m["eval/reach_share"] == pytest.approx(1 - trapped.sum() / live.sum())
    assert m["eval/success_probability"] == pytest.approx(as_numpy(mdp.initial) @ reach, abs=1e-12)
    fail = as_numpy(world.info["failure"])
    clean = _reach(dense, pi, terminal, 30, fail, world.info["failure_state"])
    assert m["eval/crash_free_rate"] == pytest.approx(as_numpy(mdp.initial) @ clean, abs=1e-12)
    assert m["eval/expert_reach_share"] == 1.0  # the optimal expert arrives from everywhere
    listed = {r["state"] for r in evaluation.trap_states}
    assert listed == set(np.flatnonzero(trapped).tolist())
    for record in evaluation.trap_states:
        assert record["reach_probability"] == pytest.approx(reach[record["state"]], abs=1e-12)
        assert record["coords"] == world.coords[record["state"]].tolist()
    assert any("trap_states.json" in w for w in evaluation.warnings)
    # A stricter threshold counts more states as traps, never fewer.
    strict = evaluate(build(_config(reach_threshold=0.999)), _Fixed(policy)).metrics
    assert strict["eval/trap_states"] >= m["eval/trap_states"]


def test_a_run_writes_its_trap_states_and_warnings(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({**config_to_dict(_config()), "name": "t"}))
    run = tmp_path / "run"
    assert train_main([str(path), "--run-dir", str(run), "--set", "logging.progress=false"]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    traps = json.loads((run / "trap_states.json").read_text())
    assert traps["reach_threshold"] == 0.5 and traps["max_length"] == 30
    assert len(traps["states"]) == metrics["eval/trap_states"]
    assert isinstance(metrics["warnings"], list)
    assert "eval/crash_free_rate" in metrics and "eval/expert_crash_free_rate" in metrics


def test_a_world_without_terminal_states_skips_the_reach_metrics():
    config = parse_config(
        {
            "world": {"kind": "gridworld", "layout": ["S..", "..G"], "goal_terminal": False},
            "expert": {"n_demos": 5, "max_length": 10},
            "trainer": {"name": "maxent", "max_steps": 1},
            "evaluation": {"n_episodes": 5, "max_length": 10},
        }
    )
    setup = build(config)
    evaluation = evaluate(setup, setup.trainer.fit())
    assert "eval/reach_share" not in evaluation.metrics
    assert "terminal" in evaluation.skipped["eval/reach_share"]
    assert evaluation.trap_states == []


def test_a_learned_reward_whose_optimal_policy_never_arrives_skips_its_evd():
    setup = build(_config(wind=0.0))  # no wind: a hovering drone stays where it is
    mdp = setup.world.mdp
    reward = torch.full((mdp.n_states, mdp.n_actions), -1.0, dtype=torch.float64)
    reward[:, 4] = 0.0  # hovering is free: its optimal policy hovers for ever
    result = _Fixed(setup.expert_policy, reward=reward)
    evaluation = evaluate(setup, result)
    assert "eval/evd" not in evaluation.metrics
    assert "cannot be evaluated" in evaluation.skipped["eval/evd"]
    assert np.isfinite(evaluation.metrics["eval/reward_correlation"])


def test_a_planner_that_runs_out_of_sweeps_in_the_evaluation_is_a_run_warning(monkeypatch):
    # A reward learned at γ = 0.98 planned greedily on the γ = 1 world: paying 1 a step, a
    # drone that never lands collects without bound, so value iteration cannot converge.
    # (Its budget cut to 300 sweeps, from 10,000, for the test's time.)
    from torch_irl.planning import exact

    monkeypatch.setitem(exact.value_iteration.__wrapped__.__kwdefaults__, "max_iters", 300)
    config = _config()
    config = parse_config(
        {**config_to_dict(config), "learner": {"discount": 0.98}, "trainer": {"name": "maxent"}}
    )
    setup = build(config)
    assert setup.learner_mdp is not setup.world.mdp and setup.world.mdp.discount == 1
    mdp = setup.world.mdp
    paying = torch.ones(mdp.n_states, dtype=mdp.dtype)
    uniform = mdp.allowed.to(mdp.dtype) / mdp.allowed.sum(-1, keepdim=True).clamp(min=1)
    fixed = _Fixed(policy=uniform, reward=paying)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlanningWarning)  # collected by the final evaluation
        ev = evaluate(setup, fixed)
    said = [w for w in ev.warnings if w.startswith("evaluation: value iteration: max_iters")]
    assert len(said) == 1 and "max_iters = 300 reached" in said[0]
    assert "values are unbounded where a policy that never terminates" in said[0]
    # An evaluation during training (collect=False) warns them as they come instead.
    with pytest.warns(PlanningWarning, match="value iteration: max_iters = 300 reached"):
        during = evaluate(setup, fixed, collect=False)
    assert not any(w.startswith("evaluation: ") for w in during.warnings)

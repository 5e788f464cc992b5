"""MaxEnt IRL: the gradient against an independent computation, exact visitation matching,
determinism, exact resume, and bad input."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import as_numpy, dense_of
from oracles import discounted_occupancy

from torch_irl import (
    Demonstrations,
    ExpertVisitation,
    LinearReward,
    MaxEntConfig,
    MaxEntIRL,
    MLPReward,
    rollout,
    soft_value_iteration,
    state_visitation,
    value_iteration,
)
from torch_irl.config import load_config
from torch_irl.envs import gridworld, random_mdp
from torch_irl.experiment import train_main
from torch_irl.trainers import TrainingDiverged

GRID = Path(__file__).resolve().parents[2] / "configs" / "gridworld_maxent.yaml"


def _demos(mdp, n=40, seed=0):
    policy = torch.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions, dtype=mdp.dtype)
    return rollout(mdp, policy, n, max_length=15, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("state_action", [False, True])
def test_one_sgd_step_is_the_feature_expectation_difference(state_action):
    world = random_mdp(8, 3, 3, discount=0.8)
    mdp = world.mdp
    gen = torch.Generator().manual_seed(4)
    shape = (8, 3, 4) if state_action else (8, 4)
    features = torch.rand(*shape, generator=gen, dtype=torch.float64)
    demos = _demos(mdp)
    # θ₀ = 0, one SGD step: θ₁ = α (f̃ − Σ D f) / Z.
    alpha = 0.5
    cfg = MaxEntConfig(optimizer="sgd", lr=alpha, max_steps=1, tol=0.0)
    trainer = MaxEntIRL(mdp, features, LinearReward(4), demos, config=cfg)
    trainer.fit()
    theta = trainer.model.weight.detach().numpy()
    # Independently: f̃ by loops over the trajectories; D by a linear solve for the uniform
    # policy (the soft-optimal policy of θ = 0), from the demos' start distribution.
    f = features.numpy()
    f_tilde = np.zeros(4)
    for i in range(demos.n_trajectories):
        for t in range(int(demos.lengths[i])):
            s, a = int(demos.states[i, t]), int(demos.actions[i, t])
            f_tilde += mdp.discount**t * (f[s, a] if state_action else f[s])
    f_tilde /= demos.n_trajectories
    p0 = np.bincount(demos.states[:, 0].numpy(), minlength=8) / demos.n_trajectories
    m = dense_of(mdp, torch.zeros(8, dtype=torch.float64))
    uniform = np.full((8, 3), 1 / 3)
    d = discounted_occupancy(m, uniform, p0)
    expected_f = np.einsum("sa,saf->f", d[:, None] * uniform, f) if state_action else d @ f
    scale = float(demos.visitation(mdp).sum())
    np.testing.assert_allclose(theta, alpha * (f_tilde - expected_f) / scale, atol=1e-9)


def test_classic_mode_step_uses_the_greedy_policy_visitation():
    world = gridworld(layout=["...", "..G"], step_cost=0.1, discount=0.9)
    mdp = world.mdp
    demos = Demonstrations.from_lists([[0, 1, 2, 5], [3, 4, 5]], [[2, 2, 1], [2, 2]])
    features = torch.eye(6, dtype=torch.float64)
    model = LinearReward(6, init_scale=0.5, generator=torch.Generator().manual_seed(0))
    theta0 = model.weight.detach().clone()
    cfg = MaxEntConfig(planner="value_iteration", optimizer="sgd", lr=1.0, max_steps=1, tol=0.0)
    trainer = MaxEntIRL(mdp, features, model, demos, config=cfg)
    trainer.fit()
    p0 = torch.tensor([0.5, 0, 0, 0.5, 0, 0], dtype=torch.float64)
    greedy = value_iteration(mdp.replace(initial=p0), theta0).policy
    m = dense_of(mdp, theta0)
    d = discounted_occupancy(m, as_numpy(greedy), as_numpy(p0))
    mu = as_numpy(demos.visitation(mdp))
    step = as_numpy(trainer.model.weight.detach() - theta0)
    np.testing.assert_allclose(step, (mu - d) / mu.sum(), atol=1e-12)


def _expert(mdp, true_reward, temperature=1.0):
    res = soft_value_iteration(mdp, true_reward, temperature=temperature)
    sa = true_reward.ndim == 2
    return res.policy, ExpertVisitation(
        state_visitation(mdp, res.policy, state_action=sa), mdp.initial
    )


@pytest.mark.parametrize("horizon", [None, 8])
@pytest.mark.parametrize("model_kind", ["linear", "mlp"])
def test_exact_expert_visitation_is_matched_on_a_random_mdp(horizon, model_kind):
    world = random_mdp(10, 3, 3, discount=0.9 if horizon is None else 1.0, horizon=horizon)
    mdp = world.mdp
    _, expert = _expert(mdp, world.true_reward)
    if model_kind == "linear":
        model = LinearReward(10)
        cfg = MaxEntConfig(optimizer="lbfgs", lr=1.0, max_steps=50, tol=1e-4)
    else:
        model = MLPReward(10, (16,), generator=torch.Generator().manual_seed(0))
        cfg = MaxEntConfig(optimizer="adam", lr=0.05, max_steps=3000, tol=1e-4)
    result = MaxEntIRL(mdp, world.features, model, expert, config=cfg).fit()
    assert result.converged
    learned = state_visitation(mdp, result.policy)
    assert float((learned - expert.visitation).abs().max()) <= 1e-3


@pytest.mark.parametrize("model_kind", ["linear", "mlp"])
def test_exact_expert_visitation_is_matched_on_a_gridworld(model_kind):
    world = gridworld(5, slip=0.1, step_cost=0.05, discount=0.9)
    mdp = world.mdp
    _, expert = _expert(mdp, world.true_reward)  # a state-action reward: (S, A) visitation
    features = torch.eye(25 * 5, dtype=torch.float64).reshape(25, 5, -1)
    if model_kind == "linear":
        model = LinearReward(125)
        cfg = MaxEntConfig(optimizer="lbfgs", lr=1.0, max_steps=50, tol=1e-4)
    else:
        model = MLPReward(125, (32,), generator=torch.Generator().manual_seed(1))
        cfg = MaxEntConfig(optimizer="adam", lr=0.02, max_steps=3000, tol=1e-4)
    result = MaxEntIRL(mdp, features, model, expert, config=cfg).fit()
    assert result.converged and result.reward.shape == (25, 5)
    learned = state_visitation(mdp, result.policy, state_action=True)
    assert float((learned - expert.visitation).abs().max()) <= 1e-3


def _fit(max_steps, state=None):
    world = random_mdp(12, 3, 3, discount=0.9)
    demos = _demos(world.mdp, n=30, seed=2)
    model = MLPReward(12, (8, 8), generator=torch.Generator().manual_seed(7))
    cfg = MaxEntConfig(optimizer="adam", lr=0.05, max_steps=max_steps, tol=0.0)
    trainer = MaxEntIRL(world.mdp, world.features, model, demos, config=cfg)
    if state is not None:
        trainer.load_state_dict(state)
    trainer.fit()
    return trainer


def test_two_fits_with_the_same_seed_are_identical():
    a, b = _fit(15), _fit(15)
    for pa, pb in zip(a.model.parameters(), b.model.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_resume_gives_exactly_the_uninterrupted_parameters():
    full = _fit(12)
    first = _fit(5)
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    resumed = _fit(12, state=torch.load(buffer, weights_only=True))
    assert resumed.step == full.step == 12 and len(resumed.history) == 12
    for pa, pb in zip(full.model.parameters(), resumed.model.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_bad_input_is_a_clear_error():
    world = random_mdp(6, 2, 2)
    mdp, demos = world.mdp, _demos(world.mdp)
    with pytest.raises(ValueError, match=r"features must be \(S, F\) or \(S, A, F\) with S = 6"):
        MaxEntIRL(mdp, torch.eye(5, dtype=torch.float64), LinearReward(5), demos)
    with pytest.raises(TypeError, match=r"dtype torch\.float32"):
        MaxEntIRL(mdp, torch.eye(6), LinearReward(6), demos)
    bad = Demonstrations.from_lists([[0, 9]], [[0]])
    with pytest.raises(ValueError, match="trajectory 0, step 1: state 9 is out of range"):
        MaxEntIRL(mdp, world.features, LinearReward(6), bad)
    bad = Demonstrations.from_lists([[0, 1]], [[5]])
    with pytest.raises(ValueError, match="action 5 is out of range"):
        MaxEntIRL(mdp, world.features, LinearReward(6), bad)
    with pytest.raises(ValueError, match="empty"):
        MaxEntIRL(mdp, world.features, LinearReward(6), Demonstrations.from_lists([], []))
    with pytest.raises(ValueError, match=r"unknown optimizer 'sgdd' \(did you mean 'sgd'\?\)"):
        MaxEntConfig(optimizer="sgdd")
    with pytest.raises(ValueError, match="lr must be a positive number"):
        MaxEntConfig(lr=-1.0)
    with pytest.raises(ValueError, match="trajectory 0 has 15 decisions, more than the horizon 4"):
        MaxEntIRL(mdp.replace(horizon=4), world.features, LinearReward(6), demos)


def test_disallowed_demo_action_is_an_error():
    world = gridworld(layout=["..", ".G"])
    demos = Demonstrations.from_lists([[0, 0]], [[3]])  # west off the grid stays: allowed
    MaxEntIRL(world.mdp, world.features, LinearReward(4), demos)
    from torch_irl.envs import drone_world

    drone = drone_world(layout=["P.S", ".TD", "B.."])
    index = {tuple(c): i for i, c in enumerate(drone.coords.tolist())}
    s = index[(0, 1, 0)]
    demos = Demonstrations.from_lists([[s, s]], [[1]])  # south is a tree
    with pytest.raises(ValueError, match="disallowed action"):
        MaxEntIRL(drone.mdp, drone.features, LinearReward(5), demos)


class _Exploding(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(6, dtype=torch.float64))
        self.calls = 0

    def forward(self, features):
        self.calls += 1
        out = features @ self.weight
        return out * float("nan") if self.calls > 3 else out


def test_non_finite_loss_stops_with_the_last_good_parameters():
    world = random_mdp(6, 2, 2)
    model = _Exploding()
    cfg = MaxEntConfig(optimizer="sgd", lr=0.1, max_steps=10, tol=0.0)
    trainer = MaxEntIRL(world.mdp, world.features, model, _demos(world.mdp), config=cfg)
    with pytest.raises(TrainingDiverged, match="step 3") as info:
        trainer.fit()
    assert "irl/visitation_gap_linf" in str(info.value)
    assert trainer.step == 3 and torch.isfinite(model.weight).all()


def test_a_step_to_non_finite_parameters_is_undone():
    world = random_mdp(6, 2, 2)
    cfg = MaxEntConfig(optimizer="sgd", lr=0.1, max_steps=5, tol=0.0)
    trainer = MaxEntIRL(world.mdp, world.features, LinearReward(6), _demos(world.mdp), config=cfg)
    trainer.fit(steps=2)
    good = trainer.model.weight.detach().clone()
    step = trainer.optimizer.step

    def overshoot(closure):  # what LBFGS can do: move after its last evaluation
        step(closure)
        with torch.no_grad():
            trainer.model.weight[0] = float("inf")

    trainer.optimizer.step = overshoot
    with pytest.raises(TrainingDiverged, match="step 2: the optimiser stepped to non-finite"):
        trainer.fit()
    assert torch.equal(trainer.model.weight.detach(), good) and trainer.step == 2


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["trainer.lr=1.0e+6"], "the reward's range"),
        (["trainer.optimizer=sgd", "trainer.lr=1.0e+300"], "the reward's range"),
        (
            ["trainer.optimizer=sgd", "trainer.lr=100.0", "trainer.reward_limit=null"],
            "has stayed above 2× its best",
        ),
    ],
)
def test_divergence_that_stays_finite_ends_the_run(tmp_path, capsys, overrides, message):
    run_dir = tmp_path / "run"
    args = [str(GRID), "--run-dir", str(run_dir), "--set", "trainer.max_steps=400"]
    for o in [*overrides, "trainer.tol=0", "logging.checkpoint_every=50"]:
        args += ["--set", o]
    assert train_main(args) == 1
    err = capsys.readouterr().err
    assert message in err and "the parameters are those of step" in err
    step = int(err.split("the parameters are those of step ")[1].split(",")[0])
    # The saved parameters are the best step's: its gap is the smallest seen.
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)["trainer"]
    saved = torch.load(run_dir / "parameters.pt")
    config = load_config(GRID, [*overrides, "trainer.tol=0"])
    from torch_irl.experiment import build

    setup = build(config)
    setup.trainer.model.load_state_dict({k: v for k, v in saved.items()})
    visitation, _, _ = setup.trainer._visitation(setup.trainer.reward())
    gap = float((setup.trainer.expert.visitation - visitation).abs().sum())
    best = float(err.split("whose gap ")[1].split(" ")[0])
    assert gap == pytest.approx(best, rel=5e-3)  # (printed to 3 digits)
    # The last checkpoint's history (steps up to its own) has no smaller gap.
    gaps = [h["irl/visitation_gap_l1"] for h in state["history"]]
    assert gap <= min(gaps[: step + 1] or [gap]) * (1 + 1e-9)


def test_the_divergence_rules_leave_the_shipped_configs_alone():
    # Normal runs: the gap falls steadily, the reward stays O(1).
    from torch_irl.experiment import build

    setup = build(load_config(GRID, ["trainer.max_steps=120", "trainer.tol=0"]))
    result = setup.trainer.fit()
    assert result.n_steps == 120


@pytest.mark.parametrize("floor", [0.01, 0.0])
def test_a_converged_run_wandering_about_its_optimum_has_not_diverged(floor):
    # Adam's constant step: with an exact expert and tol 0 the gap falls from 7.7 to about
    # 1.6e-6 near step 4,500, then wanders between 1e-4 and 0.03, thousands of times its best
    # but a fraction of a percent of its first. Without the floor (0) the gap rule stops it.
    cells = torch.randn(5, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    world = gridworld(5, slip=0.1, cell_rewards=cells, discount=0.9)
    expert = soft_value_iteration(world.mdp, world.true_reward).policy
    demos = ExpertVisitation(state_visitation(world.mdp, expert), world.mdp.initial)
    cfg = MaxEntConfig(lr=0.05, max_steps=6000, tol=0.0, divergence_floor=floor)
    trainer = MaxEntIRL(world.mdp, world.features, LinearReward(25), demos, config=cfg)
    if floor:
        trainer.fit()
        gaps = [h["irl/visitation_gap_l1"] for h in trainer.history]
        assert trainer.step == 6000 and min(gaps) < 1e-4 < max(gaps[-500:]) < 0.02 * gaps[0]
    else:
        with pytest.raises(TrainingDiverged, match="has stayed above 2× its best"):
            trainer.fit()
        assert trainer.step < 6000


def test_max_steps_is_not_truncated():
    with pytest.raises(TypeError, match=r"max_steps must be int, got 2\.5"):
        MaxEntConfig(max_steps=2.5)


def test_bad_data_is_named():
    world = gridworld(layout=["S..", "..G"])
    with pytest.raises(ValueError, match="no decisions"):
        MaxEntIRL(
            world.mdp,
            world.features,
            LinearReward(6),
            Demonstrations.from_lists([[0], [1]], [[], []]),
        )
    features = world.features.clone()
    features[2, 3] = math.nan
    with pytest.raises(ValueError, match=r"features\[2, 3\] is not finite"):
        MaxEntIRL(
            world.mdp,
            features,
            LinearReward(6),
            Demonstrations.from_lists([[0, 1]], [[2]]),
        )

"""SARSA and Q-learning: Sutton & Barto's cliff walking (Example 6.6) built here from the
book's description, convergence to Q* on a deterministic world, the batched update against
a hand computation, ε-greedy, the expert initialisation, exact resume, bad input."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from torch_irl import Demonstrations, TabularMDP, value_iteration
from torch_irl.envs import gridworld
from torch_irl.trainers import SARSA, QLearning, TDConfig
from torch_irl.trainers.model_free import epsilon_greedy, expert_initial_q

ROWS, COLS = 4, 12
START, GOAL = 3 * COLS, 3 * COLS + COLS - 1
MOVES = [(-1, 0), (0, 1), (1, 0), (0, -1)]  # up, right, down, left


def _cliff_walking() -> tuple[TabularMDP, torch.Tensor]:
    """Example 6.6: −1 per step, −100 and back to the start for stepping into the cliff
    (the bottom row between start and goal), the goal terminal, γ = 1."""
    n = ROWS * COLS
    dense = torch.zeros(n, 4, n, dtype=torch.float64)
    reward = torch.zeros(n, 4, dtype=torch.float64)
    for s in range(n):
        r, c = divmod(s, COLS)
        for a, (dr, dc) in enumerate(MOVES):
            r2, c2 = min(max(r + dr, 0), ROWS - 1), min(max(c + dc, 0), COLS - 1)
            if r2 == ROWS - 1 and 0 < c2 < COLS - 1:
                dense[s, a, START], reward[s, a] = 1.0, -100.0
            else:
                dense[s, a, r2 * COLS + c2], reward[s, a] = 1.0, -1.0
    initial = torch.zeros(n, dtype=torch.float64)
    initial[START] = 1.0
    terminal = torch.zeros(n, dtype=torch.bool)
    terminal[GOAL] = True
    return TabularMDP.from_dense(dense, initial, discount=1.0, terminal=terminal), reward


def _greedy_walk(policy: torch.Tensor, mdp: TabularMDP, reward: torch.Tensor) -> tuple[int, float]:
    """Steps and return of the greedy policy from the start (deterministic dynamics)."""
    s, total = START, 0.0
    for t in range(200):
        if bool(mdp.terminal[s]):
            return t, total
        a = int(policy[s].argmax())
        total += float(reward[s, a])
        s = int(mdp.next_state[s, a, 0])
    return 200, total


@pytest.mark.slow  # two learning runs: in CI's slow phase
def test_sarsa_learns_the_safe_path_and_q_learning_the_optimal_one():
    mdp, reward = _cliff_walking()
    config = TDConfig(
        epsilon=0.1, alpha=0.5, n_episodes=500, max_episode_steps=10_000, n_parallel=1
    )
    online = {}
    for cls in (SARSA, QLearning):
        means, walks = [], []
        for seed in range(3):
            result = cls(
                mdp, reward, config=config, generator=torch.Generator().manual_seed(seed)
            ).fit()
            assert len(result.episode_returns) == 500 and bool(result.episode_success.all())
            assert result.env_steps == int(result.episode_lengths.sum())
            means.append(float(result.episode_returns[100:].mean()))
            walks.append(_greedy_walk(result.policy, mdp, reward))
        online[cls.__name__] = np.mean(means)
        if cls is QLearning:  # the optimal path along the cliff edge
            assert walks == [(13, -13.0)] * 3
        else:  # a safer, longer path, away from the edge
            assert all(-25 <= ret < -13 and steps == -ret for steps, ret in walks)
    # Sutton & Barto Figure 6.4: about −25 for SARSA against −50 for Q-learning online.
    assert online["SARSA"] > online["QLearning"] + 10
    assert -35 < online["SARSA"] < -15 and -70 < online["QLearning"] < -35


def test_the_gymnasium_cliff_walking_world_is_the_same_table():
    gym = pytest.importorskip("gymnasium")
    from torch_irl.envs import from_gymnasium

    try:
        env = gym.make("CliffWalking-v1")
    except gym.error.Error:
        env = gym.make("CliffWalking-v0")
    world = from_gymnasium(env, discount=1.0)
    mdp, reward = _cliff_walking()
    live = [
        s for s in range(ROWS * COLS) if not (s // COLS == ROWS - 1 and 0 < s % COLS < COLS - 1)
    ]
    live = [s for s in live if s != GOAL]
    assert torch.equal(world.mdp.to_dense()[live], mdp.to_dense()[live])
    assert torch.equal(world.true_reward[live], reward[live])


def test_q_learning_converges_to_q_star_on_a_deterministic_world():
    world = gridworld(layout=["S...", ".#..", "...G"], slip=0.0, step_cost=0.1, discount=0.9)
    config = TDConfig(epsilon=1.0, alpha=0.5, n_episodes=3000, max_episode_steps=50, n_parallel=16)
    result = QLearning(world.mdp, world.true_reward, config=config).fit()
    q_star = value_iteration(world.mdp, world.true_reward).q_values
    live = world.mdp.decides
    torch.testing.assert_close(result.q_values[live], q_star[live], rtol=0, atol=1e-6)
    torch.testing.assert_close(result.policy, value_iteration(world.mdp, world.true_reward).policy)


def test_one_batched_step_is_the_averaged_td_update():
    # Two states, one decision state s = 0 with two actions; action 0 loops back to 0,
    # action 1 reaches the terminal state 1. Four lanes all start in state 0.
    dense = torch.zeros(2, 2, 2, dtype=torch.float64)
    dense[0, 0, 0], dense[0, 1, 1], dense[1, :, 1] = 1.0, 1.0, 1.0
    terminal = torch.tensor([False, True])
    mdp = TabularMDP.from_dense(
        dense, torch.tensor([1.0, 0.0], dtype=torch.float64), discount=0.5, terminal=terminal
    )
    reward = torch.tensor([[1.0, 3.0], [0.0, 0.0]], dtype=torch.float64)
    for cls in (SARSA, QLearning):
        config = TDConfig(
            epsilon=1.0, alpha=0.4, n_episodes=4, max_episode_steps=1, n_parallel=4, q_init=2.0
        )
        trainer = cls(mdp, reward, config=config, generator=torch.Generator().manual_seed(0))
        trainer._start(torch.arange(4))
        actions = trainer.lane_action.clone()
        before = trainer.generator.get_state()
        trainer._batched_step()
        if cls is QLearning:  # Q-learning draws its actions at the step; replay them
            check = cls(mdp, reward, config=config, generator=torch.Generator())
            check.generator.set_state(before)
            actions = check._act(torch.zeros(4, dtype=torch.int64))
        q = trainer.q
        for a in (0, 1):
            lanes = (actions == a).nonzero().flatten()
            if len(lanes) == 0:
                assert q[0, a] == 2.0
                continue
            # target: r + γ·Q(s', ·) with Q(0, ·) = 2 before the update, 0 at the terminal
            target = reward[0, a] + (0.5 * 2.0 if a == 0 else 0.0)
            assert float(q[0, a]) == pytest.approx(2.0 + 0.4 * (target - 2.0))
        assert len(trainer.returns) == 4  # each episode had one step


def test_epsilon_greedy_frequencies():
    gen = torch.Generator().manual_seed(0)
    q = torch.tensor([[1.0, 5.0, 5.0, 0.0]], dtype=torch.float64).expand(20_000, -1)
    allowed = torch.tensor([[True, True, True, False]]).expand(20_000, -1)
    greedy = epsilon_greedy(q, allowed, 0.0, gen)
    counts = torch.bincount(greedy, minlength=4).double() / 20_000
    assert counts[0] == 0 and counts[3] == 0 and abs(float(counts[1]) - 0.5) < 0.02  # ties
    mixed = epsilon_greedy(q, allowed, 0.3, gen)
    counts = torch.bincount(mixed, minlength=4).double() / 20_000
    assert counts[3] == 0  # never a disallowed action
    assert float(counts[0]) == pytest.approx(0.3 / 3, abs=0.01)
    assert float(counts[1]) == pytest.approx(0.7 / 2 + 0.1, abs=0.015)


def test_expert_initialisation_and_its_errors():
    world = gridworld(layout=["S..", "..G"], slip=0.0)
    demos = Demonstrations.from_lists([[0, 1, 2, 5]], [[2, 2, 1]])
    q = expert_initial_q(world.mdp, demos, q_init=-5.0, expert_q=1.0)
    expected = torch.full((6, 5), -5.0, dtype=torch.float64)
    expected[0, 2] = expected[1, 2] = expected[2, 1] = 1.0
    torch.testing.assert_close(q, expected)
    with pytest.raises(ValueError, match="expert_q needs the expert's demonstrations"):
        SARSA(world.mdp, world.true_reward, config=TDConfig(expert_q=1.0))
    for kwargs, match in (
        ({"epsilon": 1.5}, "epsilon must lie in \\[0, 1\\]"),
        ({"epsilon": -0.1}, "epsilon must lie in \\[0, 1\\]"),
        ({"alpha": 0.0}, "alpha must lie in \\(0, 1\\]"),
        ({"alpha": 2.0}, "alpha must lie in \\(0, 1\\]"),
        ({"n_parallel": 0}, "n_parallel must be >= 1"),
    ):
        with pytest.raises(ValueError, match=match):
            TDConfig(**kwargs)


def test_no_logged_step_is_without_episodes():
    # One-step episodes on 8 lanes, 3 episodes a step: one batched step completes 8, and
    # the two steps after it had none to report (their means were NaN; 40 of 66 steps).
    # A start distribution with a terminal state does it on one lane. Each step now takes
    # every episode its batched steps complete; the run resumes from any step exactly.
    P = np.zeros((2, 2, 2))
    P[0, 0, 1] = P[0, 1, 0] = 1.0
    P[1, :, 1] = 1.0
    reward = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=torch.float64)
    for start, lanes, per_step in (([1.0, 0.0], 8, 3), ([0.5, 0.5], 1, None)):
        mdp = TabularMDP.from_dense(
            torch.tensor(P),
            torch.tensor(start, dtype=torch.float64),
            discount=0.9,
            terminal=torch.tensor([False, True]),
        )
        config = TDConfig(
            epsilon=0.1,
            alpha=0.5,
            n_episodes=200,
            max_episode_steps=10,
            n_parallel=lanes,
            episodes_per_step=per_step,
        )

        def make(config=config, mdp=mdp, logged=None):
            return QLearning(
                mdp,
                reward,
                config=config,
                generator=torch.Generator().manual_seed(0),
                logger=None if logged is None else lambda n, x, into=logged: into.append((n, x)),
            )

        logged: list[tuple[int, dict[str, float]]] = []
        result = make(logged=logged).fit()
        counts = [0] + [int(m["train/episodes"]) for _, m in logged]
        returns = result.episode_returns.tolist()
        for (_, metrics), before, after in zip(logged, counts[:-1], counts[1:], strict=True):
            assert after - before >= min(per_step or lanes, 200 - before)
            assert metrics["train/episode_return"] == pytest.approx(np.mean(returns[before:after]))
        assert [k for k, _ in logged] == list(range(1, len(logged) + 1))
        assert counts[-1] == 200 and result.n_steps == len(logged) <= make().total_steps
        first = make()
        first.fit(steps=5)
        second = make()
        second.load_state_dict(first.state_dict())
        resumed = second.fit()
        assert torch.equal(resumed.q_values, result.q_values) and resumed.n_steps == result.n_steps


@pytest.mark.parametrize("cls", [SARSA, QLearning])
def test_resume_mid_episode_is_exact(cls):
    world = gridworld(layout=["S...", ".#..", "...G"], slip=0.2, step_cost=0.1)
    config = TDConfig(n_episodes=60, max_episode_steps=30, n_parallel=8, episodes_per_step=10)

    def make():
        return cls(
            world.mdp, world.true_reward, config=config, generator=torch.Generator().manual_seed(1)
        )

    full = make().fit()
    first = make()
    first.fit(steps=2)
    assert first.step == 2 and bool(first.lane_active.any())  # lanes are mid-episode
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    second = make()
    second.load_state_dict(torch.load(buffer, weights_only=True))
    resumed = second.fit()
    assert torch.equal(resumed.q_values, full.q_values)
    assert torch.equal(resumed.episode_returns, full.episode_returns)
    assert resumed.history[-1]["train/env_steps"] == full.history[-1]["train/env_steps"]
    assert full.n_steps == 6 and len(full.episode_returns) == 60

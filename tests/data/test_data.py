"""Demonstrations: rollouts against the visitation, statistics, the file format and errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torch_irl import Demonstrations, TabularMDP, rollout, soft_value_iteration, state_visitation
from torch_irl.envs import gridworld, random_mdp


def _monte_carlo_check(mdp, policy, demos, exact):
    """Per-state mean of Σ_t γ^t 1[s_t = s] over trajectories within 5 standard errors."""
    n = demos.n_trajectories
    per = torch.zeros(n, mdp.n_states, dtype=torch.float64)
    w = torch.where(demos.mask, mdp.discount ** torch.arange(demos.max_length).double(), 0.0)
    per.scatter_add_(1, demos.states[:, :-1], w)
    mean, se = per.mean(0), per.std(0) / n**0.5
    torch.testing.assert_close(mean, demos.visitation(mdp))  # the same statistic
    assert torch.all((mean - exact).abs() <= 5 * se + 1e-9), (mean - exact).abs().max()


def test_rollouts_converge_to_discounted_visitation():
    world = gridworld(layout=["S...", ".#..", "...G"], slip=0.2, step_cost=0.1, discount=0.8)
    mdp = world.mdp
    policy = soft_value_iteration(mdp, world.true_reward, temperature=0.3).policy
    demos = rollout(mdp, policy, 4000, max_length=150, generator=torch.Generator().manual_seed(0))
    ended = demos.lengths < 150  # truncation at 150 costs γ^150 < 1e-14 of visitation
    assert bool(ended.any()) and bool(mdp.terminal[demos.final_states()[ended]].all())
    _monte_carlo_check(mdp, policy, demos, state_visitation(mdp, policy))


def test_rollouts_with_time_indexed_policy_match_finite_visitation():
    world = random_mdp(12, 3, 3, discount=1.0, horizon=6)
    mdp = world.mdp
    res = soft_value_iteration(mdp, world.true_reward, temperature=0.5)
    assert res.policy.ndim == 3
    demos = rollout(mdp, res.policy, 5000, generator=torch.Generator().manual_seed(1))
    assert demos.max_length == 6 and bool((demos.lengths == 6).all())
    _monte_carlo_check(mdp, res.policy, demos, state_visitation(mdp, res.policy))
    sa = demos.visitation(mdp, state_action=True)
    assert float(sa.sum()) == pytest.approx(6.0) and torch.allclose(
        sa.sum(1), demos.visitation(mdp)
    )


def test_rollout_start_states_and_terminal_starts():
    world = gridworld(layout=["..G"])
    policy = torch.zeros(3, 5, dtype=torch.float64)
    policy[:, 2] = 1.0  # east
    start = torch.tensor([0, 1, 2])
    demos = rollout(world.mdp, policy, 3, max_length=10, generator=torch.Generator(), start=start)
    assert demos.lengths.tolist() == [2, 1, 0]
    assert demos.states[0, :3].tolist() == [0, 1, 2] and demos.actions[0, :2].tolist() == [2, 2]
    with pytest.raises(ValueError, match="max_length is required"):
        rollout(world.mdp, policy, 3, generator=torch.Generator())


def test_statistics_on_hand_made_demos():
    world = gridworld(layout=["...", "..G"], discount=0.5)
    mdp = world.mdp
    demos = Demonstrations.from_lists([[0, 1, 2, 5], [3, 4]], [[2, 2, 1], [2]])
    mu = demos.visitation(mdp)
    expected = torch.zeros(6, dtype=torch.float64)
    expected[[0, 1, 2]] = torch.tensor([1.0, 0.5, 0.25], dtype=torch.float64) / 2
    expected[3] = 1.0 / 2
    torch.testing.assert_close(mu, expected)
    torch.testing.assert_close(demos.feature_expectations(mdp, world.features), expected)
    sa = demos.visitation(mdp, state_action=True)
    assert float(sa[2, 1]) == pytest.approx(0.125) and float(sa[3, 2]) == pytest.approx(0.5)
    assert demos.start_distribution(6).tolist() == [0.5, 0, 0, 0.5, 0, 0]
    s, a = demos.pairs()
    assert s.tolist() == [0, 1, 2, 3] and a.tolist() == [2, 2, 1, 2]
    assert demos.final_states().tolist() == [5, 4]
    demos.validate(mdp)


def test_split_is_seeded_and_disjoint():
    world = random_mdp(10, 2, 2)
    policy = torch.full((10, 2), 0.5, dtype=torch.float64)
    demos = rollout(world.mdp, policy, 20, max_length=5, generator=torch.Generator().manual_seed(0))
    a_train, a_val = demos.split(0.3, generator=torch.Generator().manual_seed(1))
    b_train, b_val = demos.split(0.3, generator=torch.Generator().manual_seed(1))
    assert a_val.n_trajectories == 6 and a_train.n_trajectories == 14
    assert torch.equal(a_val.states, b_val.states) and torch.equal(a_train.states, b_train.states)
    with pytest.raises(ValueError, match="leaves one side empty"):
        demos.split(0.01, generator=torch.Generator())


def test_save_load_round_trip(tmp_path):
    world = random_mdp(10, 3, 2)
    policy = torch.full((10, 3), 1 / 3, dtype=torch.float64)
    demos = rollout(world.mdp, policy, 7, max_length=4, generator=torch.Generator().manual_seed(0))
    path = tmp_path / "demos.npz"
    demos.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["demos.npz"]  # no temp file left
    loaded = Demonstrations.load(path, mdp=world.mdp)
    for name in ("states", "actions", "lengths"):
        assert torch.equal(getattr(loaded, name), getattr(demos, name))
    with np.load(path) as data:
        assert sorted(data.files) == ["actions", "format_version", "lengths", "states"]


def _write(path, **arrays):
    base = dict(
        format_version=np.int64(1),
        states=np.array([[0, 1, 2]]),
        actions=np.array([[2, 2]]),
        lengths=np.array([2]),
    )
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})


@pytest.mark.parametrize(
    "arrays, match",
    [
        (dict(lengths=None), "missing key"),
        (dict(format_version=np.int64(9)), "format_version 9"),
        (dict(states=np.array([[0, 1]])), r"states must be \(1, 3\)"),
        (dict(lengths=np.array([5])), "trajectory 0 has length 5"),
        (dict(states=np.array([[0, 1, 9]])), "trajectory 0, step 2: state 9 is out of range"),
        (dict(actions=np.array([[2, 7]])), "trajectory 0, step 1: action 7 is out of range"),
        (dict(actions=np.array([[2, 0]])), "probability 0"),
        (dict(states=np.array([[0.0, 1.0, 2.0]])), "states must be integers"),
        # (the cast to int64 wrapped it to −1, before the check of the integers' range)
        (
            dict(states=np.array([[0, 2**64 - 1, 2]], dtype=np.uint64)),
            r"states\[0, 1\] is 18446744073709551615, beyond int64",
        ),
    ],
)
def test_bad_demo_files(tmp_path, arrays, match):
    world = gridworld(layout=["...", "..G"])
    path = tmp_path / "bad.npz"
    _write(path, **arrays)
    with pytest.raises(ValueError, match=match) as info:
        Demonstrations.load(path, mdp=world.mdp)
    assert "bad.npz" in str(info.value)


def test_a_demo_file_of_another_byte_order_reads_as_its_values(tmp_path):
    # (big-endian integers are integers: they were refused by torch's from_numpy)
    path = tmp_path / "big.npz"
    _write(path, states=np.array([[0, 1, 2]], dtype=">i8"), actions=np.array([[2, 2]], dtype=">i4"))
    demos = Demonstrations.load(path, mdp=gridworld(layout=["...", "..G"]).mdp)
    assert demos.states.tolist() == [[0, 1, 2]] and demos.actions.tolist() == [[2, 2]]


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no demonstration file"):
        Demonstrations.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(ValueError, match=r"junk\.npz: not a readable"):
        Demonstrations.load(junk)


def test_disallowed_and_terminal_decisions_are_errors():
    mdp = TabularMDP(
        torch.tensor([[[1], [0]], [[1], [1]]]),
        torch.ones(2, 2, 1, dtype=torch.float64),
        torch.tensor([1.0, 0.0], dtype=torch.float64),
        discount=0.9,
        terminal=torch.tensor([False, True]),
        allowed=torch.tensor([[True, False], [True, True]]),
    )
    with pytest.raises(ValueError, match="trajectory 0, step 0 uses a disallowed action"):
        Demonstrations.from_lists([[0, 0]], [[1]]).validate(mdp)
    with pytest.raises(ValueError, match="trajectory 1, step 1 is a decision in terminal"):
        Demonstrations.from_lists([[0], [0, 1, 1]], [[], [0, 0]]).validate(mdp)
    with pytest.raises(ValueError, match="empty"):
        Demonstrations.from_lists([], []).validate(mdp)
    with pytest.raises(ValueError, match="trajectory 0 has 1 states and 1 actions"):
        Demonstrations.from_lists([[0]], [[0]])


def test_demonstrations_are_not_clamped_into_the_mdp():
    world = gridworld(layout=["S..", "..G"])
    demos = Demonstrations.from_lists([[0, 50, 1]], [[2, 2]])
    with pytest.raises(ValueError, match="state 50 is out of range"):
        demos.visitation(world.mdp)
    with pytest.raises(ValueError, match="state 50 is out of range"):
        demos.feature_expectations(world.mdp, world.features)
    with pytest.raises(ValueError, match="action 7 is out of range"):
        Demonstrations.from_lists([[0, 1]], [[7]]).visitation(world.mdp, state_action=True)


def test_rollout_start_states_are_not_truncated():
    world = gridworld(layout=["S..", "..G"])
    with pytest.raises(TypeError, match="start must be integer state indices"):
        rollout(
            world.mdp,
            torch.full((6, 5), 0.2, dtype=torch.float64),
            2,
            max_length=3,
            start=torch.tensor([0.7, 1.9]),
            generator=torch.Generator(),
        )


def test_a_bad_format_version_is_named(tmp_path):
    path = tmp_path / "demos.npz"
    np.savez(
        path,
        format_version=np.array("one"),
        states=np.zeros((1, 2), dtype=np.int64),
        actions=np.zeros((1, 1), dtype=np.int64),
        lengths=np.ones(1, dtype=np.int64),
    )
    with pytest.raises(ValueError, match=r"demos\.npz: format_version must be an integer"):
        Demonstrations.load(path)

"""Worlds against hand-computed tables and loop oracles; features; pictures."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torch_irl import policy_iteration, value_iteration
from torch_irl.envs import drone_world, from_gymnasium, gridworld, objectworld, random_mdp
from torch_irl.envs.file import load_world, save_world
from torch_irl.envs.render import ascii_world, render_world
from torch_irl.features import (
    coordinate_features,
    grid_waypoints,
    most_likely_successor,
    rbf_features,
    state_action_features,
    successor_kernel_features,
)

MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, 1), 3: (0, -1), 4: (0, 0)}


def _check_rows_and_neighbours(world):
    mdp = world.mdp
    dense = mdp.to_dense()
    live = mdp.decides
    sums = dense.sum(-1)
    torch.testing.assert_close(sums[live], torch.ones_like(sums[live]), rtol=0, atol=1e-12)
    return dense


def test_gridworld_slip_walls_and_rewards_by_hand():
    world = gridworld(layout=["S.#", "..G"], slip=0.2, step_cost=0.1, goal_reward=1.0)
    mdp, coords = world.mdp, world.coords
    assert mdp.n_states == 5 and mdp.n_actions == 5
    index = {tuple(c): i for i, c in enumerate(coords.tolist())}
    dense = _check_rows_and_neighbours(world)
    s = index[(0, 1)]
    # east hits the wall: stays with 0.8; other moves 0.05 each: north (edge) stays,
    # south → (1, 1), west → (0, 0), stay stays.
    row = dense[s, 2]
    assert float(row[s]) == pytest.approx(0.8 + 0.05 + 0.05)
    assert float(row[index[(1, 1)]]) == pytest.approx(0.05)
    assert float(row[index[(0, 0)]]) == pytest.approx(0.05)
    # From (1, 1) east enters the goal with 0.8: r = 0.8·1 − 0.1.
    assert float(world.true_reward[index[(1, 1)], 2]) == pytest.approx(0.8 - 0.1)
    assert bool(mdp.terminal[index[(1, 2)]]) and int(mdp.terminal.sum()) == 1
    assert mdp.initial.tolist() == [1.0, 0, 0, 0, 0]
    for s in range(5):
        for a in range(5):
            for s2 in dense[s, a].nonzero().flatten().tolist():
                dr, dc = (coords[s2] - coords[s]).abs().tolist()
                assert dr + dc <= 1


def test_gridworld_from_size_and_cell_rewards():
    world = gridworld(5, slip=0.1)
    assert world.mdp.n_states == 25 and bool(world.mdp.terminal[24])
    _check_rows_and_neighbours(world)
    cell = torch.zeros(2, 2, dtype=torch.float64)
    cell[0, 1] = 3.0
    w = gridworld(layout=["..", ".."], cell_rewards=cell, goal_terminal=False)
    assert w.true_reward.tolist() == [0.0, 3.0, 0.0, 0.0]


@pytest.mark.parametrize(
    "layout, match",
    [
        (["..", ".x"], r"unknown character 'x' at row 1, column 1"),
        (["...", ".."], "row 1 has 2 characters"),
        ([], "empty"),
        (["GG"], "no cell to start from"),
    ],
)
def test_gridworld_bad_maps(layout, match):
    with pytest.raises(ValueError, match=match):
        gridworld(layout=layout)


def test_rewards_and_costs_that_are_not_finite_are_named():
    # (they surfaced as "reward[0, 0] is not finite" deep in the first planner call)
    nan, inf = float("nan"), float("inf")
    cells = torch.zeros(2, 2, dtype=torch.float64)
    cells[1, 0] = nan
    for kwargs, said in (
        ({"goal_reward": nan}, "goal_reward must be finite, got nan"),
        ({"step_cost": inf}, "step_cost must be finite, got inf"),
        ({"cell_rewards": cells}, r"cell_rewards\[1, 0\] is not finite: nan"),
        (
            {"macro_cells": 1, "macro_rewards": [-inf]},
            r"macro_rewards\[0\] must be finite, got -inf",
        ),
    ):
        with pytest.raises(ValueError, match=said):
            gridworld(layout=["..", ".G"], **kwargs)
    with pytest.raises(ValueError, match="crash_cost must be finite, got nan"):
        drone_world(layout=DRONE_MAP, crash_cost=nan)


def test_gridworld_needs_exactly_one_of_size_and_layout():
    with pytest.raises(ValueError, match="exactly one"):
        gridworld()


DRONE_MAP = ["P.S", ".TD", "B.."]


def _drone_oracle(layout, wind=0.1, rng=2, strength=0.2):
    """Transition table by direct application of the rules, with loops."""
    rows, cols = len(layout), len(layout[0])
    free = [(r, c) for r in range(rows) for c in range(cols) if layout[r][c] != "T"]
    find = {ch: (r, c) for r in range(rows) for c in range(cols) for ch in layout[r][c]}
    shooters = [(r, c) for r in range(rows) for c in range(cols) if layout[r][c] == "S"]

    def open_cell(r, c):
        return 0 <= r < rows and 0 <= c < cols and layout[r][c] != "T"

    def hit(r, c):
        survive = 1.0
        for sr, sc in shooters:
            d = abs(r - sr) + abs(c - sc)
            if d <= rng:
                survive *= 1 - strength / (d + 1)
        return 1 - survive

    table = {}
    for r, c in free:
        for carrying in (0, 1):
            for a in range(5):
                dr, dc = MOVES[a]
                r1, c1 = r + dr, c + dc
                if not open_cell(r1, c1):
                    continue
                out: dict = {}
                fail = 0.0
                for w, pw in [(None, 1 - wind)] + [(k, wind / 4) for k in range(4)]:
                    r2, c2 = (r1, c1) if w is None else (r1 + MOVES[w][0], c1 + MOVES[w][1])
                    if not open_cell(r2, c2):
                        fail += pw
                        continue
                    h = hit(r2, c2)
                    fail += pw * h
                    load = 1 if carrying or (r2, c2) == find["P"] else 0
                    key = (r2, c2, load)
                    out[key] = out.get(key, 0.0) + pw * (1 - h)
                base = (*find["B"], 0)
                out[base] = out.get(base, 0.0) + fail
                table[(r, c, carrying, a)] = (out, -(1 + 9 * fail))
    return table


def test_drone_world_matches_hand_computed_table():
    world = drone_world(layout=DRONE_MAP)
    mdp = world.mdp
    assert mdp.n_states == 16 and mdp.n_successors <= 6
    index = {tuple(c): i for i, c in enumerate(world.coords.tolist())}
    dense = _check_rows_and_neighbours(world)
    # Two entries by hand (see docs/worlds/drone.md for the rules).
    s = index[(0, 1, 0)]
    assert float(world.true_reward[s, 2]) == pytest.approx(-(1 + 9 * 0.235))
    assert float(dense[s, 2, index[(0, 2, 0)]]) == pytest.approx(0.72)
    assert float(dense[s, 2, index[(2, 0, 0)]]) == pytest.approx(0.235)
    assert float(dense[s, 3, index[(0, 0, 1)]]) == pytest.approx(0.9 * (1 - 0.2 / 3))
    assert not bool(mdp.allowed[s, 1])  # south is a tree
    # The whole table by the loop oracle.
    table = _drone_oracle(DRONE_MAP)
    for (r, c, carrying), s in index.items():
        if mdp.terminal[s]:
            assert (r, c, carrying) == (1, 2, 1)
            continue
        for a in range(5):
            if (r, c, carrying, a) not in table:
                assert not bool(mdp.allowed[s, a])
                continue
            out, reward = table[(r, c, carrying, a)]
            expected = torch.zeros(16, dtype=torch.float64)
            for key, p in out.items():
                expected[index[key]] += p
            torch.testing.assert_close(dense[s, a], expected, rtol=0, atol=1e-12)
            assert float(world.true_reward[s, a]) == pytest.approx(reward, abs=1e-12)


def test_generated_drone_world_counts_and_reachability():
    world = drone_world(generator=torch.Generator().manual_seed(3))
    layout = world.layout
    free = sum(ch != "T" for row in layout for ch in row)
    assert len(layout) == 15 and len(layout[0]) == 20
    assert sum(row.count("T") for row in layout) == 20
    assert sum(row.count("S") for row in layout) == 3
    assert world.mdp.n_states == 2 * free and world.mdp.n_successors <= 6
    _check_rows_and_neighbours(world)
    vi = value_iteration(world.mdp, world.true_reward)
    pi = policy_iteration(world.mdp, world.true_reward)
    assert vi.converged and pi.converged and torch.isfinite(vi.values).all()
    torch.testing.assert_close(vi.values, pi.values, rtol=0, atol=1e-6)


def test_drone_map_errors():
    with pytest.raises(ValueError, match=r"unknown character 'x' at row 0, column 1"):
        drone_world(layout=["Px", "BD"])
    with pytest.raises(ValueError, match="exactly one pick-up"):
        drone_world(layout=["..", "BD"])
    with pytest.raises(ValueError, match="not reachable"):
        drone_world(layout=["PTB", "TT.", "D.."])


def test_worlds_are_seeded_and_reproducible():
    for build in (drone_world, objectworld):
        a = build(generator=torch.Generator().manual_seed(5))
        b = build(generator=torch.Generator().manual_seed(5))
        c = build(generator=torch.Generator().manual_seed(6))
        assert a.layout == b.layout and a.layout != c.layout
        assert torch.equal(a.mdp.prob, b.mdp.prob) and torch.equal(a.true_reward, b.true_reward)
    a = random_mdp(30, 3, 4, generator=torch.Generator().manual_seed(1))
    b = random_mdp(30, 3, 4, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a.mdp.next_state, b.mdp.next_state) and a.mdp.n_successors <= 4


def test_objectworld_hand_placed_features_and_reward():
    objects = torch.tensor([[1, 1, 0, 0], [1, 3, 1, 1]])
    world = objectworld(6, objects=objects, discrete=False)
    index = {tuple(c): i for i, c in enumerate(world.coords.tolist())}
    f = world.info["continuous_features"]
    s = index[(1, 2)]
    assert f[s].tolist() == [1.0, 1.0, 1.0, 1.0]  # outer 0, outer 1, inner 0, inner 1
    assert float(world.true_reward[s]) == 5.0
    s = index[(3, 1)]
    assert float(f[s, 1]) == pytest.approx(math.sqrt(8))
    assert float(world.true_reward[s]) == -10.0  # d0 = 2 < 3 but d1 ≥ 2
    assert float(world.true_reward[index[(4, 1)]]) == 0.0  # d0 = 3
    disc = world.info["discrete_features"]
    assert disc.shape == (36, 4 * 5)
    assert disc[index[(3, 1)], :5].tolist() == [0, 0, 1, 1, 1]  # d0 = 2 < k for k = 3, 4, 5
    # No object of a colour: √2·N.
    lonely = objectworld(6, objects=torch.tensor([[0, 0, 0, 0]]), discrete=False)
    assert float(lonely.features[0, 1]) == pytest.approx(math.sqrt(2) * 6)
    # Transitions: intended 0.7, each other outcome 0.075, off-grid outcomes stay.
    dense = _check_rows_and_neighbours(world)
    corner = index[(0, 0)]
    assert float(dense[corner, 2, index[(0, 1)]]) == pytest.approx(0.7)
    assert float(dense[corner, 2, corner]) == pytest.approx(3 * 0.075)


def test_random_mdp_is_valid():
    world = random_mdp(50, 4, 3, discount=0.95)
    _check_rows_and_neighbours(world)
    assert world.true_reward.shape == (50,) and world.features.shape == (50, 50)
    with pytest.raises(ValueError, match="branching must be >= 1"):
        random_mdp(5, 2, 0)


def _gym_values_by_loops(env, gamma, sweeps=3000):
    P = env.unwrapped.P
    n_s, n_a = env.observation_space.n, env.action_space.n
    V = np.zeros(n_s)
    for _ in range(sweeps):
        new = np.array(
            [
                max(
                    sum(p * (r + (0.0 if done else gamma * V[s2])) for p, s2, r, done in P[s][a])
                    for a in range(n_a)
                )
                for s in range(n_s)
            ]
        )
        if np.abs(new - V).max() < 1e-12:
            break
        V = new
    return V


@pytest.mark.parametrize(
    "name, kwargs",
    [
        ("FrozenLake-v1", dict(map_name="4x4", is_slippery=True)),
        ("FrozenLake-v1", dict(map_name="8x8", is_slippery=True)),
        ("CliffWalking-v1", {}),
        ("Taxi-v3", {}),
    ],
)
def test_gymnasium_adapter_values_match_a_loop_over_p(name, kwargs):
    gym = pytest.importorskip("gymnasium")
    try:
        env = gym.make(name, **kwargs)
    except gym.error.Error:  # newer releases renumber versions (Taxi-v4, CliffWalking-v0)
        base, version = name.rsplit("-v", 1)
        alternatives = [f"{base}-v{int(version) + 1}", f"{base}-v{int(version) - 1}"]
        for alt in alternatives:
            try:
                env = gym.make(alt, **kwargs)
                break
            except gym.error.Error:
                continue
        else:
            raise
    gamma = 0.95
    world = from_gymnasium(env, discount=gamma)
    vi = value_iteration(world.mdp, world.true_reward, tol=1e-13)
    expected = _gym_values_by_loops(env, gamma)
    # Compare where decisions happen: states reachable from the start without terminating
    # (toy-text models also list moves out of terminal and unreachable states).
    P = env.unwrapped.P
    start = [int(s) for s in np.nonzero(env.unwrapped.initial_state_distrib)[0]]
    seen, stack = set(start), list(start)
    while stack:
        s = stack.pop()
        for a in P[s]:
            for p, s2, _, done in P[s][a]:
                if p > 0 and not done and int(s2) not in seen:
                    seen.add(int(s2))
                    stack.append(int(s2))
    live = sorted(seen)
    assert not bool(world.mdp.terminal[live].any())
    np.testing.assert_allclose(vi.values.numpy()[live], expected[live], atol=1e-8)


def test_features():
    coords = torch.tensor([[0, 0], [2, 4], [1, 2]])
    np.testing.assert_allclose(coordinate_features(coords).numpy(), [[0, 0], [1, 1], [0.5, 0.5]])
    centres = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    phi = rbf_features(coords, centres, width=2.0)
    assert phi.shape == (3, 2)
    assert float(phi[1, 1]) == pytest.approx(math.exp(-(1 + 9) / 8))
    world = gridworld(layout=["...", "..G"])
    y = most_likely_successor(world.mdp)
    east = y[0, 2]
    assert world.coords[east].tolist() == [0, 1]
    sa = state_action_features(world.mdp, world.features)
    assert sa.shape == (6, 5, 6) and torch.equal(sa[0, 2], world.features[east])
    with pytest.raises(ValueError, match="width must be positive"):
        rbf_features(coords, centres, width=0.0)


def test_grid_waypoints_by_hand():
    world = drone_world(layout=DRONE_MAP)  # 3x3 with one tree: 8 cells, 16 states
    coords = world.coords
    w = grid_waypoints(coords, every=2, include=[3, 0])
    picked = [tuple(coords[s].tolist()) for s in w.tolist()]
    # included first, in their order, then cells with odd row and odd column, both layers
    assert w[:2].tolist() == [3, 0]
    assert all(r % 2 == 1 and c % 2 == 1 for r, c, _ in picked[2:])
    grid = [s for s in range(16) if coords[s, 0] % 2 == 1 and coords[s, 1] % 2 == 1]
    assert sorted(w[2:].tolist()) == sorted(set(grid) - {3, 0})
    everything = grid_waypoints(coords, every=1)
    assert everything.tolist() == list(range(16))
    with pytest.raises(ValueError, match="include: state 16 is outside"):
        grid_waypoints(coords, include=[16])
    with pytest.raises(ValueError, match="offset must lie in"):
        grid_waypoints(coords, every=2, offset=2)


def test_successor_kernel_features_match_a_loop_over_the_model():
    world = drone_world(layout=["P..S", ".T.D", "B..."], wind=0.2)
    mdp, coords = world.mdp, world.coords
    dense = mdp.to_dense().numpy()
    waypoints = [0, 5, 9, int(mdp.terminal.nonzero())]
    c, gap = 0.3, 2.5
    phi = successor_kernel_features(mdp, waypoints, coords=coords, c=c, layer_gap=gap)
    index = successor_kernel_features(mdp, waypoints, encoding="index")
    assert phi.shape == index.shape == (mdp.n_states, mdp.n_actions, 4)

    def point(s):
        r, col, layer = coords[s].tolist()
        return np.array([r, col, gap * layer], dtype=float)

    for s in range(mdp.n_states):
        for a in range(mdp.n_actions):
            if bool(mdp.terminal[s]) or not bool(mdp.allowed[s, a]):
                y = s
            else:
                y = int(np.flatnonzero(dense[s, a] == dense[s, a].max())[0])  # lowest tie
            for i, w in enumerate(waypoints):
                k = math.exp(-c * float(((point(y) - point(w)) ** 2).sum()))
                assert float(phi[s, a, i]) == pytest.approx(k if k >= 1e-12 else 0.0, abs=1e-15)
                k = math.exp(-1e-4 * (y - w) ** 2)
                assert float(index[s, a, i]) == pytest.approx(k, abs=1e-15)
    # The default layer gap (rows + columns = 7 cells here) keeps the layers apart: a
    # successor without the package barely sees the drop-off waypoint in the other layer.
    apart = successor_kernel_features(mdp, waypoints, coords=coords, c=c)
    y = torch.where(mdp.decides, most_likely_successor(mdp), torch.arange(mdp.n_states)[:, None])
    empty = coords[y, 2] == 0
    assert float(apart[..., 3][empty].max()) <= math.exp(-c * 7**2)
    assert float(apart[..., 3][~empty].max()) > 0.01


def test_gymnasium_grid_envs_get_coordinates():
    gym = pytest.importorskip("gymnasium")
    world = from_gymnasium(gym.make("FrozenLake-v1", map_name="4x4"), discount=0.9)
    assert world.layout == ["SFFF", "FHFH", "FFFH", "HFFG"]
    assert world.coords is not None and world.coords[6].tolist() == [1, 2]
    # FrozenLake's action 2 is east: from (0, 0) its most likely successor is (0, 1).
    assert world.action_names[2] == "east"
    slip_free = from_gymnasium(gym.make("FrozenLake-v1", is_slippery=False), discount=0.9)
    assert int(most_likely_successor(slip_free.mdp)[0, 2]) == 1


def test_pictures():
    world = drone_world(layout=DRONE_MAP)
    pi = policy_iteration(world.mdp, world.true_reward)
    img = render_world(world, values=pi.values, policy=pi.policy, carrying=1)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 10  # not a blank canvas
    text = ascii_world(world, policy=pi.policy, carrying=1)
    assert text.splitlines()[1][1] == "T" and len(text.splitlines()) == 3
    with pytest.raises(ValueError, match="no grid"):
        render_world(random_mdp(4, 2, 2))


def test_each_state_gets_an_arrow_in_its_own_cell_pointing_its_way():
    # Black ink on white (no values): in each cell the ink is the arrow of the state's most
    # likely action, the head (0.2 wide) on the side it points to and the shaft (0.05) on
    # the other, or a dot for "stay". The cells are found from the axes' frame.
    world = gridworld(5)
    n, names = world.mdp.n_states, world.action_names
    rows, cols = world.coords[:, 0], world.coords[:, 1]
    choice = (rows + 2 * cols) % len(names)  # differs along rows and along columns
    policy = torch.nn.functional.one_hot(choice, len(names)).double()
    policy[:, 0] += 0.01  # a most likely action, not a tie
    policy[torch.arange(n), choice] += 0.5
    ink = render_world(world, policy=policy).astype(float).mean(-1) < 100
    frame_cols = np.flatnonzero(ink.mean(0) > 0.5)
    frame_rows = np.flatnonzero(ink.mean(1) > 0.5)
    x0, x1, y0, y1 = frame_cols[0], frame_cols[-1], frame_rows[0], frame_rows[-1]
    cell_w, cell_h = (x1 - x0) / 5, (y1 - y0) / 5
    for s, (r, c) in enumerate(world.coords.tolist()):
        cx, cy = x0 + (c + 0.5) * cell_w, y0 + (r + 0.5) * cell_h
        xs = np.arange(int(cx - 0.35 * cell_w), int(cx + 0.35 * cell_w) + 1)
        ys = np.arange(int(cy - 0.35 * cell_h), int(cy + 0.35 * cell_h) + 1)
        yy, xx = np.nonzero(ink[np.ix_(ys, xs)])
        dx, dy = (xs[xx] - cx) / cell_w, (ys[yy] - cy) / cell_h  # in cells; y down the rows
        assert len(dx) > 0, f"state {s}: nothing drawn"
        name = names[int(choice[s])]
        if name == "stay":
            assert max(np.abs(dx).max(), np.abs(dy).max()) < 0.1, f"state {s}: not a dot"
            continue
        dr, dc = {"north": (-1, 0), "south": (1, 0), "east": (0, 1), "west": (0, -1)}[name]
        along, across = dx * dc + dy * dr, np.abs(dx * dr + dy * dc)
        assert -0.3 < along.min() < -0.2 and 0.1 < along.max() < 0.2, f"state {s}: {name}"
        head, tail = across[along > 0.02].max(), across[along < -0.1].max()
        assert head > 0.055 and tail < 0.04, f"state {s}: {name} (head {head}, tail {tail})"


def test_random_mdp_in_float32_is_valid_at_scale():
    # float32 uniforms can be exactly 0; one-hot features would need S² memory.
    world = random_mdp(200_000, 5, 5, features="gaussian", dtype=torch.float32)
    assert world.mdp.dtype == torch.float32 and torch.isfinite(world.mdp.prob).all()
    assert world.features.shape == (200_000, 8)
    x = world.features.double()
    fit = x @ torch.linalg.lstsq(x, world.true_reward.double()[:, None]).solution.squeeze(1)
    torch.testing.assert_close(fit, world.true_reward.double(), rtol=0, atol=1e-4)  # linear


@pytest.mark.parametrize(
    "kind, params",
    [
        ("gridworld", {"layout": ["S..", ".#G"], "slip": 0.1}),
        ("objectworld", {"grid_size": 6, "seed": 4}),
        ("drone", {"seed": 2}),
        ("random", {"n_states": 7, "n_actions": 3, "branching": 2, "seed": 5}),
        ("bus_engine", {}),
    ],
)
def test_a_registered_world_is_its_builder(kind, params):
    """The registry's world of some keys is the builder called with them (a generated map's
    generator seeded by ``seed``), and its keys are the builder's keyword arguments."""
    import inspect

    from torch_irl.envs import bus_engine
    from torch_irl.envs.registry import MAP_SEED, WORLDS

    builders = {
        "gridworld": gridworld,
        "objectworld": objectworld,
        "drone": drone_world,
        "random": random_mdp,
        "bus_engine": bus_engine,
    }
    entry = WORLDS[kind]
    keys, defaults = entry.keys()
    arguments = set(inspect.signature(builders[kind]).parameters) - {"dtype", "generator"}
    generated = "generator" in inspect.signature(builders[kind]).parameters
    assert set(keys) - {MAP_SEED} == arguments - {"objects"} and entry.generated == generated
    theirs = dict(params)
    if generated:
        theirs["generator"] = torch.Generator().manual_seed(theirs.pop(MAP_SEED))
    ours = entry.make({**defaults, **params}, seed=99, dtype=torch.float64)
    expected = builders[kind](**theirs)
    assert torch.equal(ours.mdp.next_state, expected.mdp.next_state)
    assert torch.equal(ours.mdp.prob, expected.mdp.prob)
    assert torch.equal(ours.true_reward, expected.true_reward)


def test_world_files_are_not_truncated_or_coerced(tmp_path):
    world = gridworld(layout=["S..", "..G"])
    path = tmp_path / "w.npz"
    save_world(world, path)
    arrays = dict(np.load(path))
    for key, value, match in (
        ("horizon", np.float64(2.7), "horizon must be an integer scalar"),
        ("prob", arrays["prob"].astype(np.complex128), "prob must be real numbers"),
        ("features", np.full_like(arrays["features"], np.nan), "features must be finite"),
        ("features", np.zeros((6, 3, 2)), "A = 5"),
    ):
        np.savez(tmp_path / "bad.npz", **{**arrays, key: value})
        with pytest.raises(ValueError, match=match):
            load_world(tmp_path / "bad.npz")


def test_an_empty_world_file_is_named(tmp_path):
    world = tmp_path / "empty.npz"
    np.savez(world, transitions=np.zeros((0, 2, 0)), initial=np.zeros(0), discount=0.9)
    with pytest.raises(ValueError, match=r"empty\.npz: transitions must be non-empty"):
        load_world(world)


def test_a_drone_world_whose_failure_rounds_below_zero_builds():
    # On map 0 with wind 0.2 one minus the arrival probabilities rounds to -2.2e-16.
    world = drone_world(wind=0.2)
    prob = world.mdp.prob
    assert float(prob.min()) >= 0.0
    sums = prob.sum(-1)[world.mdp.allowed]
    torch.testing.assert_close(sums, torch.ones_like(sums), rtol=0, atol=1e-12)

"""Adapter for Gymnasium toy-text environments that expose their model as ``env.unwrapped.P``.

``P[s][a]`` is a list of ``(probability, next_state, reward, terminated)``: FrozenLake,
CliffWalking, Taxi and any env written the same way.
"""

from __future__ import annotations

from typing import Any

import torch

from torch_irl.envs.world import World
from torch_irl.features import one_hot_features
from torch_irl.mdp import TabularMDP

__all__ = ["from_gymnasium"]


def from_gymnasium(
    env: Any,
    *,
    discount: float = 0.99,
    horizon: int | None = None,
    initial: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> World:
    """Build a :class:`World` from a tabular Gymnasium env.

    The reward is r(s, a) = Σ p·reward over the listed outcomes (collected on the transition,
    so the reward of entering a goal belongs to the step that enters it). A state reached by
    an outcome with ``terminated=True`` is terminal.

    Args:
        env: a Gymnasium env (or its unwrapped core) with ``P``, and discrete observation and
            action spaces.
        discount, horizon: as :class:`TabularMDP`.
        initial: (S,) start distribution; by default the env's ``initial_state_distrib``.
        dtype: float dtype.

    Raises:
        TypeError: the env has no tabular model ``P``.
        ValueError: a state is both terminal and reached without termination, or no start
            distribution is known.
    """
    core = getattr(env, "unwrapped", env)
    model = getattr(core, "P", None)
    if not isinstance(model, dict):
        raise TypeError(f"{type(core).__name__} has no tabular model env.unwrapped.P")
    n_states = int(core.observation_space.n)
    n_actions = int(core.action_space.n)
    width = max(len(model[s][a]) for s in range(n_states) for a in range(n_actions))
    next_state = torch.zeros(n_states, n_actions, width, dtype=torch.int64)
    prob = torch.zeros(n_states, n_actions, width, dtype=dtype)
    reward = torch.zeros(n_states, n_actions, dtype=dtype)
    terminal = torch.zeros(n_states, dtype=torch.bool)
    for s in range(n_states):
        for a in range(n_actions):
            for k, (p, s2, r, done) in enumerate(model[s][a]):
                next_state[s, a, k] = int(s2)
                prob[s, a, k] = float(p)
                reward[s, a] += float(p) * float(r)
                if float(p) > 0 and done:
                    terminal[int(s2)] = True
    if initial is None:
        dist = getattr(core, "initial_state_distrib", None)
        if dist is None:
            raise ValueError("the env has no initial_state_distrib: pass initial=")
        initial = torch.as_tensor(dist, dtype=dtype)
    _check_terminal_consistency(model, terminal, initial, n_actions)
    mdp = TabularMDP(
        next_state,
        prob,
        initial.to(dtype),
        discount=discount,
        horizon=horizon,
        terminal=terminal,
    )
    name = getattr(getattr(env, "spec", None), "id", None) or type(core).__name__
    coords, layout = _grid(core, n_states)
    return World(
        name=str(name),
        mdp=mdp,
        true_reward=reward,
        features=one_hot_features(n_states, dtype=dtype),
        coords=coords,
        layout=layout,
        action_names=_ACTION_NAMES.get(
            type(core).__name__, tuple(str(a) for a in range(n_actions))
        ),
    )


#: Compass names of the toy-text grid envs' actions (Gymnasium's documented encodings).
_ACTION_NAMES = {
    "FrozenLakeEnv": ("west", "south", "east", "north"),
    "CliffWalkingEnv": ("north", "east", "south", "west"),
}


def _grid(core: Any, n_states: int) -> tuple[torch.Tensor | None, list[str] | None]:
    """(row, column) of each state and the map, for envs whose states are the cells of a
    grid in row-major order (FrozenLake's ``nrow``/``ncol``, CliffWalking's ``shape``)."""
    if hasattr(core, "nrow") and hasattr(core, "ncol"):
        n_rows, n_cols = int(core.nrow), int(core.ncol)
    elif isinstance(getattr(core, "shape", None), tuple) and len(core.shape) == 2:
        n_rows, n_cols = (int(x) for x in core.shape)
    else:
        return None, None
    if n_rows * n_cols != n_states:
        return None, None
    cells = torch.arange(n_states)
    coords = torch.stack([cells // n_cols, cells % n_cols], dim=1)
    desc = getattr(core, "desc", None)
    if desc is not None and getattr(desc, "shape", None) == (n_rows, n_cols):
        layout = [
            "".join(c.decode() if isinstance(c, bytes) else str(c) for c in row) for row in desc
        ]
    else:
        cliff = getattr(core, "_cliff", None)
        layout = [
            "".join("C" if cliff is not None and bool(cliff[r][c]) else "." for c in range(n_cols))
            for r in range(n_rows)
        ]
    return coords, layout


def _check_terminal_consistency(
    model: dict, terminal: torch.Tensor, initial: torch.Tensor, n_actions: int
) -> None:
    """A terminal state must end the episode whenever it is entered from a reachable state."""
    frontier = [int(s) for s in (initial > 0).nonzero().flatten() if not terminal[int(s)]]
    seen = set(frontier)
    while frontier:
        s = frontier.pop()
        for a in range(n_actions):
            for p, s2, _, done in model[s][a]:
                s2 = int(s2)
                if float(p) <= 0:
                    continue
                if terminal[s2] and not done:
                    raise ValueError(
                        f"state {s2} ends the episode when entered from some states but not "
                        f"from state {s} (action {a}); it cannot be represented as terminal"
                    )
                if not terminal[s2] and s2 not in seen:
                    seen.add(s2)
                    frontier.append(s2)

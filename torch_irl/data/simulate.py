"""Panels simulated from a policy: the data a model would generate, to test an estimator on."""

from __future__ import annotations

import torch

from torch_irl.data.panel import Panel
from torch_irl.data.rollout import rollout
from torch_irl.mdp import TabularMDP

__all__ = ["simulate_panel"]


def simulate_panel(
    mdp: TabularMDP,
    policy: torch.Tensor,
    *,
    n_units: int,
    n_periods: int,
    generator: torch.Generator,
    start: torch.Tensor | None = None,
) -> Panel:
    """Simulate ``n_units`` units for ``n_periods`` periods: row (i, t) holds unit i's state
    and action at period t = 0, …, n_periods − 1 (fewer if it reaches a terminal state).

    The state after the last period is drawn but not recorded, as in a real panel: the last
    row of a unit is a choice without an observed successor.

    Args:
        mdp: the data-generating MDP.
        policy: (S, A) or time-indexed (H, S, A) policy (H ≥ ``n_periods``).
        n_units, n_periods: the panel's size (each ≥ 1).
        generator: the random source.
        start: optional (n_units,) first states (default: drawn from ``mdp.initial``).

    Returns:
        A :class:`Panel` with units named 0, …, n_units − 1 and ``source`` ``<simulated>``.

    Raises:
        ValueError: as :func:`torch_irl.rollout`, or units that end before their first
            decision (a start in a terminal state).
    """
    if n_units < 1 or n_periods < 1:
        raise ValueError(f"n_units and n_periods must be >= 1, got {n_units} and {n_periods}")
    demos = rollout(mdp, policy, n_units, max_length=n_periods, generator=generator, start=start)
    if bool((demos.lengths == 0).any()):
        raise ValueError("a simulated unit starts in a terminal state and makes no decision")
    mask = demos.mask
    unit = torch.arange(n_units)[:, None].expand_as(mask)[mask]
    time = torch.arange(demos.max_length)[None, :].expand_as(mask)[mask]
    return Panel.from_arrays(
        unit,
        time,
        demos.states[:, :-1][mask],
        demos.actions[mask],
        n_states=mdp.n_states,
        n_actions=mdp.n_actions,
        min_periods=1,
        source="<simulated>",
    )
